//! Virtual camera rigs and exact silhouettes of synthetic subjects, the
//! ground truth for testing the carver.

use super::Subject;
use crate::camera::{Camera, Projection};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// A horizontal ring of cameras looking at a target (world Y-up).
#[derive(Debug, Clone, PartialEq)]
pub struct RingRig {
    /// Number of cameras.
    pub cameras: usize,
    /// Ring radius (mm).
    pub radius: f64,
    /// Height of the cameras (mm).
    pub height: f64,
    /// Point every camera looks at (mm).
    pub target: [f64; 3],
    /// Focal length (pixels).
    pub focal: f64,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub image_height: u32,
    /// Radial distortion k1 (mild: -0.05).
    pub k1: f64,
}

impl Default for RingRig {
    /// Eight 640x480 cameras 3.5 m around a person-sized target.
    fn default() -> Self {
        RingRig {
            cameras: 8,
            radius: 3500.0,
            height: 1200.0,
            target: [0.0, 1000.0, 0.0],
            focal: 700.0,
            width: 640,
            image_height: 480,
            k1: -0.05,
        }
    }
}

impl RingRig {
    /// The cameras, named `cam0`, `cam1`, ...
    pub fn build(&self) -> Vec<Camera> {
        let (w, h) = (self.width, self.image_height);
        let target = Vector3::from(self.target);
        (0..self.cameras)
            .map(|i| {
                let a = 2.0 * std::f64::consts::PI * i as f64 / self.cameras as f64;
                let c = Vector3::new(
                    target.x + self.radius * a.cos(),
                    self.height,
                    target.z + self.radius * a.sin(),
                );
                let z = (target - c).normalize();
                // Image rows grow downwards: the camera y axis is world -Y projected.
                let x = z.cross(&Vector3::y()).normalize();
                let y = z.cross(&x);
                let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
                Camera {
                    name: format!("cam{i}"),
                    width: w,
                    height: h,
                    projection: Projection::Pinhole {
                        k: Matrix3::new(
                            self.focal,
                            0.0,
                            (w as f64 - 1.0) / 2.0,
                            0.0,
                            self.focal,
                            (h as f64 - 1.0) / 2.0,
                            0.0,
                            0.0,
                            1.0,
                        ),
                        dist: [self.k1, 0.0, 0.0, 0.0, 0.0],
                        r,
                        t: -(r * c),
                    },
                }
            })
            .collect()
    }
}

impl Subject {
    /// The exact silhouette of time frame `t` in `camera`: 255 where the
    /// pixel centre's ray meets a body (every body treated as a capsule),
    /// 0 elsewhere; rows of `width` bytes.
    pub fn silhouette(&self, t: usize, camera: &Camera) -> Vec<u8> {
        let segs: Vec<_> = (0..self.bodies.len())
            .map(|b| (self.body_segment(t, b), self.bodies[b].radius))
            .collect();
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut img = vec![0u8; w * h];
        img.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, px) in row.iter_mut().enumerate() {
                let (o, d) = camera.ray(x as f64, y as f64);
                let far = o + d * 1.0e5;
                if segs
                    .iter()
                    .any(|&(s, r)| super::segment_distance((o, far), s) <= r)
                {
                    *px = 255;
                }
            }
        });
        img
    }
}
