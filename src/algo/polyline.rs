//! Polylines: points along them by arc length.

/// Point at arc-length fraction `u` of a polyline.
pub fn point_at(points: &[[f64; 3]], u: f64) -> [f64; 3] {
    if points.len() == 1 {
        return points[0];
    }
    let seg: Vec<f64> = points
        .windows(2)
        .map(|w| {
            (0..3)
                .map(|a| (w[1][a] - w[0][a]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let total: f64 = seg.iter().sum();
    if total <= 0.0 {
        return points[0];
    }
    let mut target = u.clamp(0.0, 1.0) * total;
    for (i, &l) in seg.iter().enumerate() {
        if target <= l || i == seg.len() - 1 {
            let f = if l > 0.0 { (target / l).min(1.0) } else { 0.0 };
            return std::array::from_fn(|a| points[i][a] + f * (points[i + 1][a] - points[i][a]));
        }
        target -= l;
    }
    points[points.len() - 1]
}

/// Total arc length of a polyline.
pub fn length(points: &[[f64; 3]]) -> f64 {
    points
        .windows(2)
        .map(|w| {
            (0..3)
                .map(|a| (w[1][a] - w[0][a]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_at_walks_arc_length() {
        let pts = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 30.0, 0.0]];
        assert_eq!(point_at(&pts, 0.25), [10.0, 0.0, 0.0]);
        assert_eq!(point_at(&pts, 1.0), [10.0, 30.0, 0.0]);
        assert_eq!(point_at(&pts, 0.5), [10.0, 10.0, 0.0]);
    }

    #[test]
    fn length_sums_the_segments() {
        let pts = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 30.0, 0.0]];
        assert_eq!(length(&pts), 40.0);
        assert_eq!(length(&pts[..1]), 0.0);
    }
}
