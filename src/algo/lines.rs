//! Bundles of lines: the point they pass nearest to.

use nalgebra::{Matrix3, Vector3};

/// The point nearest to a set of lines `(point, unit direction)` in the
/// least-squares sense, `argmin_c sum_t |(I - d_t d_t^T)(c - m_t)|^2 +
/// lambda n |c - prior|^2`: where a link's axis passes through in every
/// frame, i.e. the centre it turns about. The small pull to `prior` settles
/// directions the lines leave open (along the axis when it barely turns).
/// Returns the point and the RMS distance of the lines from it.
pub fn pivot_of_lines(
    lines: &[(Vector3<f64>, Vector3<f64>)],
    prior: Vector3<f64>,
    lambda: f64,
) -> Option<(Vector3<f64>, f64)> {
    if lines.is_empty() {
        return None;
    }
    let n = lines.len() as f64;
    let mut a = Matrix3::identity() * (lambda * n);
    let mut b = prior * (lambda * n);
    for (m, d) in lines {
        let p = Matrix3::identity() - d * d.transpose();
        a += p;
        b += p * m;
    }
    let c = a.cholesky()?.solve(&b);
    let ms = lines
        .iter()
        .map(|(m, d)| {
            let r = c - m;
            (r - d * r.dot(d)).norm_squared()
        })
        .sum::<f64>()
        / n;
    Some((c, ms.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small pull, as the motion pass uses.
    const PIVOT_PRIOR: f64 = 0.01;

    /// A line `(point, unit direction)`.
    type Line = (Vector3<f64>, Vector3<f64>);

    #[test]
    fn pivot_of_lines_finds_the_centre_the_axes_turn_about() {
        // A limb swinging 90 degrees in the x-y plane about (200, 1300, 0);
        // each frame's axis is sampled 100-300 mm out, i.e. it never
        // reaches the pivot.
        let c = Vector3::new(200.0, 1300.0, 0.0);
        let lines: Vec<Line> = (0..10)
            .map(|i| {
                let a = (i as f64 * 10.0 - 90.0).to_radians();
                let d = Vector3::new(a.cos(), a.sin(), 0.0);
                (c + d * 200.0, d)
            })
            .collect();
        let prior = Vector3::new(0.0, 1400.0, 0.0);
        let (p, rms) = pivot_of_lines(&lines, prior, 0.0).unwrap();
        assert!((p - c).norm() < 1e-9 && rms < 1e-9, "{p:?} {rms}");
        // The small pull moves it little: by lambda / (lambda + 0.18) of the
        // way to a prior 224 mm off (0.18: the smallest eigenvalue of the
        // mean projector of axes spread over 90 degrees), about 11 mm.
        let (p, _) = pivot_of_lines(&lines, prior, PIVOT_PRIOR).unwrap();
        assert!((p - c).norm() < 12.0, "{p:?}");
        // Parallel axes leave the position along them to the prior.
        let d = Vector3::new(0.0, -1.0, 0.0);
        let par = vec![(Vector3::new(100.0, 500.0, 0.0), d); 5];
        let (p, rms) = pivot_of_lines(&par, Vector3::new(0.0, 800.0, 30.0), PIVOT_PRIOR).unwrap();
        assert!((p - Vector3::new(100.0, 800.0, 0.0)).norm() < 3.0, "{p:?}");
        assert!(rms < 3.0);
        // Axes that meet nowhere: the RMS distance says so.
        let skew = vec![
            (Vector3::new(0.0, 0.0, 0.0), Vector3::x()),
            (Vector3::new(0.0, 0.0, 100.0), Vector3::y()),
        ];
        let (p, rms) = pivot_of_lines(&skew, Vector3::zeros(), 0.0).unwrap();
        assert!((p - Vector3::new(0.0, 0.0, 50.0)).norm() < 1e-9 && (rms - 50.0).abs() < 1e-9);
        assert!(pivot_of_lines(&[], prior, PIVOT_PRIOR).is_none());
    }
}
