//! Calibrated cameras: the OpenCV pinhole model with lens distortion, or a
//! bare 3x4 projection matrix.
//!
//! World to camera: `x_cam = R X + t` (mm). Normalised coordinates
//! `x' = x/z, y' = y/z`, `r^2 = x'^2 + y'^2`, then as `cv::projectPoints`:
//!
//! ```text
//! x'' = x' (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x'y' + p2 (r^2 + 2 x'^2)
//! y'' = y' (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y'^2) + 2 p2 x'y'
//! u = fx x'' + s y'' + cx,   v = fy y'' + cy
//! ```
//!
//! A projection-matrix camera maps `[X; 1]` through `P` and divides by the
//! third coordinate (no distortion). Pixel `(u, v)` covers the square
//! `[round(u) - 0.5, round(u) + 0.5)`: pixel centres are integers, as in OpenCV.

use nalgebra::{Matrix3, Matrix3x4, Rotation3, Vector3};
use serde::Serialize;

/// Intrinsics, distortion and extrinsics of one camera.
#[derive(Debug, Clone, PartialEq)]
pub enum Projection {
    /// OpenCV pinhole with distortion.
    Pinhole {
        /// `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`.
        k: Matrix3<f64>,
        /// `k1, k2, p1, p2, k3`.
        dist: [f64; 5],
        /// World-to-camera rotation.
        r: Matrix3<f64>,
        /// World-to-camera translation (mm).
        t: Vector3<f64>,
    },
    /// A 3x4 projection matrix (world in mm).
    Matrix(Matrix3x4<f64>),
}

/// A named camera with its image size.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Camera name (mask folder name).
    pub name: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The projection.
    pub projection: Projection,
}

/// Where a camera is and where it looks, for `voxkin calib show`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CameraPose {
    /// Camera name.
    pub name: String,
    /// Optical centre in world coordinates (mm): `C = -R^T t`.
    pub centre: [f64; 3],
    /// Unit viewing direction (the optical axis) in world coordinates.
    pub direction: [f64; 3],
    /// Image size.
    pub size: [u32; 2],
}

/// Rotation matrix of a Rodrigues vector (axis times angle, radians).
pub fn rodrigues(v: [f64; 3]) -> Matrix3<f64> {
    Rotation3::new(Vector3::from(v)).into_inner()
}

impl Camera {
    /// Projects a world point (mm) to pixel coordinates, or `None` when the
    /// point is behind the camera (or on its centre plane).
    #[inline]
    pub fn project(&self, x: [f64; 3]) -> Option<[f64; 2]> {
        let x = Vector3::from(x);
        match &self.projection {
            Projection::Pinhole { k, dist, r, t } => {
                let c = r * x + t;
                if c.z <= 1e-9 {
                    return None;
                }
                let (xp, yp) = (c.x / c.z, c.y / c.z);
                let r2 = xp * xp + yp * yp;
                let [k1, k2, p1, p2, k3] = *dist;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let xpp = xp * radial + 2.0 * p1 * xp * yp + p2 * (r2 + 2.0 * xp * xp);
                let ypp = yp * radial + p1 * (r2 + 2.0 * yp * yp) + 2.0 * p2 * xp * yp;
                Some([
                    k[(0, 0)] * xpp + k[(0, 1)] * ypp + k[(0, 2)],
                    k[(1, 1)] * ypp + k[(1, 2)],
                ])
            }
            Projection::Matrix(p) => {
                let h = p * x.push(1.0);
                // Depth sign: in front when w has the sign of det(M).
                let m = p.fixed_view::<3, 3>(0, 0);
                let w = h.z * m.determinant().signum();
                if w <= 1e-12 {
                    return None;
                }
                Some([h.x / h.z, h.y / h.z])
            }
        }
    }

    /// The pixel (column, row) containing `x`, or `None` outside the image
    /// or behind the camera.
    #[inline]
    pub fn pixel_of(&self, x: [f64; 3]) -> Option<(u32, u32)> {
        let [u, v] = self.project(x)?;
        let (cu, cv) = ((u + 0.5).floor(), (v + 0.5).floor());
        if cu < 0.0 || cv < 0.0 || cu >= self.width as f64 || cv >= self.height as f64 {
            return None;
        }
        Some((cu as u32, cv as u32))
    }

    /// Optical centre and viewing direction in world coordinates.
    pub fn pose(&self) -> CameraPose {
        let (centre, direction) = match &self.projection {
            Projection::Pinhole { r, t, .. } => (-r.transpose() * t, r.row(2).transpose()),
            Projection::Matrix(p) => {
                let m: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into();
                let p4 = p.column(3).into_owned();
                let c = -m.try_inverse().unwrap_or_else(Matrix3::zeros) * p4;
                (c, m.row(2).transpose() * m.determinant().signum())
            }
        };
        let d = direction.normalize();
        CameraPose {
            name: self.name.clone(),
            centre: centre.into(),
            direction: d.into(),
            size: [self.width, self.height],
        }
    }

    /// The normalised ray direction through pixel `(u, v)` in world
    /// coordinates, undistorting iteratively (pinhole), and the centre.
    pub fn ray(&self, u: f64, v: f64) -> (Vector3<f64>, Vector3<f64>) {
        match &self.projection {
            Projection::Pinhole { k, dist, r, t } => {
                let (fx, fy, s, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 1)], k[(0, 2)], k[(1, 2)]);
                let yd = (v - cy) / fy;
                let xd = (u - cx - s * yd) / fx;
                let [k1, k2, p1, p2, k3] = *dist;
                let (mut x, mut y) = (xd, yd);
                for _ in 0..20 {
                    let r2 = x * x + y * y;
                    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                    let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                    let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                    x = (xd - dx) / radial;
                    y = (yd - dy) / radial;
                }
                let dir = r.transpose() * Vector3::new(x, y, 1.0);
                (-r.transpose() * t, dir.normalize())
            }
            Projection::Matrix(p) => {
                let m: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into();
                let inv = m.try_inverse().unwrap_or_else(Matrix3::zeros);
                let c = -inv * p.column(3).into_owned();
                let d = inv * Vector3::new(u, v, 1.0) * m.determinant().signum();
                (c, d.normalize())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        Camera {
            name: "c".into(),
            width: 640,
            height: 480,
            projection: Projection::Pinhole {
                k: Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0),
                dist: [-0.2, 0.05, 0.001, -0.002, 0.01],
                r: rodrigues([0.1, -0.2, 0.05]),
                t: Vector3::new(10.0, -20.0, 2000.0),
            },
        }
    }

    #[test]
    fn hand_checked_projection_without_distortion() {
        let c = Camera {
            name: "c".into(),
            width: 640,
            height: 480,
            projection: Projection::Pinhole {
                k: Matrix3::new(500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0),
                dist: [0.0; 5],
                r: Matrix3::identity(),
                t: Vector3::new(0.0, 0.0, 1000.0),
            },
        };
        // (100, -50, 0) mm at depth 1000: x' = 0.1, y' = -0.05.
        assert_eq!(c.project([100.0, -50.0, 0.0]), Some([370.0, 215.0]));
        assert_eq!(c.project([0.0, 0.0, -1000.0]), None, "on the centre plane");
        assert_eq!(c.pixel_of([0.0, 0.0, 0.0]), Some((320, 240)));
        assert_eq!(c.pixel_of([1000.0, 0.0, 0.0]), None, "outside the image");
        let p = c.pose();
        assert_eq!(p.centre, [0.0, 0.0, -1000.0]);
        assert_eq!(p.direction, [0.0, 0.0, 1.0]);
    }

    #[test]
    fn ray_inverts_projection_with_distortion() {
        let c = cam();
        for x in [
            [0.0, 0.0, 0.0],
            [300.0, -200.0, 100.0],
            [-400.0, 250.0, -300.0],
        ] {
            let [u, v] = c.project(x).unwrap();
            let (o, d) = c.ray(u, v);
            let to = Vector3::from(x) - o;
            let miss = (to - d * to.dot(&d)).norm();
            assert!(miss < 1e-6, "{miss}");
        }
    }

    #[test]
    fn projection_matrix_camera_agrees_with_pinhole() {
        let c = Camera {
            name: "p".into(),
            width: 640,
            height: 480,
            projection: Projection::Pinhole {
                k: Matrix3::new(800.0, 0.0, 320.0, 0.0, 790.0, 240.0, 0.0, 0.0, 1.0),
                dist: [0.0; 5],
                r: rodrigues([0.3, 0.1, -0.2]),
                t: Vector3::new(5.0, 7.0, 1500.0),
            },
        };
        let Projection::Pinhole { k, r, t, .. } = &c.projection else {
            unreachable!()
        };
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
        rt.set_column(3, t);
        let pm = Camera {
            projection: Projection::Matrix(k * rt * -2.0),
            ..c.clone()
        };
        for x in [[0.0, 0.0, 0.0], [100.0, 50.0, -30.0]] {
            let a = c.project(x).unwrap();
            let b = pm.project(x).unwrap();
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
        let (pa, pb) = (c.pose(), pm.pose());
        for i in 0..3 {
            assert!((pa.centre[i] - pb.centre[i]).abs() < 1e-9);
            assert!(
                (pa.direction[i] - pb.direction[i]).abs() < 1e-9,
                "scale sign does not flip the view"
            );
        }
    }
}
