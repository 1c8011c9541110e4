//! Rotations: the best fit of point pairs and the mean of several.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Rotation `R` minimising `sum |R a_i - b_i|^2`, biased towards `prior`
/// (which settles the twist when the `a_i` are collinear).
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>], prior: &Matrix3<f64>) -> Matrix3<f64> {
    let mut h = Matrix3::zeros();
    let mut scale = 0.0;
    for (p, q) in a.iter().zip(b) {
        h += q * p.transpose();
        scale += p.norm() * q.norm();
    }
    h += prior * (1e-3 * scale.max(1e-9));
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * vt
}

/// The chordal mean of unit quaternions (sign-aligned to the first).
pub fn mean_rotation(qs: impl Iterator<Item = UnitQuaternion<f64>>) -> UnitQuaternion<f64> {
    let mut sum = nalgebra::Vector4::zeros();
    let mut first: Option<nalgebra::Vector4<f64>> = None;
    for q in qs {
        let v = q.coords;
        let f = *first.get_or_insert(v);
        sum += if f.dot(&v) < 0.0 { -v } else { v };
    }
    match sum.try_normalize(1e-12) {
        Some(v) => UnitQuaternion::new_normalize(nalgebra::Quaternion::from(v)),
        None => UnitQuaternion::identity(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn kabsch_recovers_a_rotation() {
        let r = Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        let a = vec![
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 2.0, 0.0),
            Vector3::new(0.5, 0.5, 3.0),
        ];
        let b: Vec<_> = a.iter().map(|p| r * p).collect();
        // The prior only nudges (weight 1e-3): a well-posed fit is near exact.
        let k = kabsch(&a, &b, &Matrix3::identity());
        assert!((k - r).norm() < 1e-2, "{}", (k - r).norm());
        assert!((kabsch(&a, &b, &r) - r).norm() < 1e-9);
        // Collinear features leave the twist to the prior.
        let line = vec![Vector3::new(0.0, 1.0, 0.0), Vector3::new(0.0, 2.0, 0.0)];
        let k = kabsch(&line, &line, &r);
        assert!((k * Vector3::y() - Vector3::y()).norm() < 1e-2);
    }

    #[test]
    fn mean_rotation_of_a_symmetric_spread_is_its_centre() {
        let c = UnitQuaternion::from_euler_angles(0.2, 0.4, -0.3);
        let spread = [-0.3, 0.3].map(|a| c * UnitQuaternion::from_euler_angles(0.0, 0.0, a));
        // The sign of a quaternion does not matter.
        let qs = [
            spread[0],
            UnitQuaternion::new_unchecked(-spread[1].into_inner()),
        ];
        assert!(mean_rotation(qs.into_iter()).angle_to(&c) < 1e-12);
        assert_eq!(
            mean_rotation(std::iter::empty::<UnitQuaternion<f64>>()),
            UnitQuaternion::identity()
        );
    }
}
