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
    ///
    /// Only pixels inside a body's projected bounding box are ray-tested
    /// against it: the box is the pixel bounds of points densely sampled on
    /// the edges of the body's world bounding box (lens distortion bends
    /// those edges only slightly between samples), grown by two pixels.
    pub fn silhouette(&self, t: usize, camera: &Camera) -> Vec<u8> {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let full = [0, w as i64 - 1, 0, h as i64 - 1];
        let bodies: Vec<_> = (0..self.bodies.len())
            .map(|b| {
                let seg = self.body_segment(t, b);
                let r = self.bodies[b].radius;
                let rect = pixel_box(camera, seg, r)
                    .map(|[x0, x1, y0, y1]| {
                        [
                            x0.max(0),
                            x1.min(w as i64 - 1),
                            y0.max(0),
                            y1.min(h as i64 - 1),
                        ]
                    })
                    .unwrap_or(full);
                (seg, r, rect)
            })
            .filter(|(_, _, [x0, x1, y0, y1])| x0 <= x1 && y0 <= y1)
            .collect();
        let mut img = vec![0u8; w * h];
        img.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let y = y as i64;
            let here: Vec<_> = bodies
                .iter()
                .filter(|(_, _, [_, _, y0, y1])| (*y0..=*y1).contains(&y))
                .collect();
            let Some(lo) = here.iter().map(|b| b.2[0]).min() else {
                return;
            };
            let hi = here.iter().map(|b| b.2[1]).max().unwrap_or(lo);
            for x in lo..=hi {
                let mut ray = None;
                for &&(seg, r, [x0, x1, _, _]) in &here {
                    if x < x0 || x > x1 {
                        continue;
                    }
                    let (o, d) = *ray.get_or_insert_with(|| camera.ray(x as f64, y as f64));
                    if super::segment_distance((o, o + d * 1.0e5), seg) <= r {
                        row[x as usize] = 255;
                        break;
                    }
                }
            }
        });
        img
    }
}

/// Pixel bounds `[x0, x1, y0, y1]` (inclusive, unclamped) of a capsule, or
/// `None` when part of its bounding box is behind the camera.
fn pixel_box(camera: &Camera, seg: (Vector3<f64>, Vector3<f64>), r: f64) -> Option<[i64; 4]> {
    let lo = seg.0.inf(&seg.1).add_scalar(-r);
    let hi = seg.0.sup(&seg.1).add_scalar(r);
    let corner = |i: usize| {
        Vector3::new(
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        )
    };
    const SAMPLES: usize = 16;
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for i in 0..8 {
        for bit in [1, 2, 4] {
            if i & bit != 0 {
                continue;
            }
            let (a, b) = (corner(i), corner(i | bit));
            for k in 0..=SAMPLES {
                let p = a + (b - a) * (k as f64 / SAMPLES as f64);
                let [u, v] = camera.project(p.into())?;
                x0 = x0.min(u);
                x1 = x1.max(u);
                y0 = y0.min(v);
                y1 = y1.max(v);
            }
        }
    }
    let grow = 2.0;
    let clamp = |v: f64| v.clamp(-1.0e6, 1.0e6) as i64;
    Some([
        clamp((x0 - grow).floor()),
        clamp((x1 + grow).ceil()),
        clamp((y0 - grow).floor()),
        clamp((y1 + grow).ceil()),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every pixel tested against every body: the reference.
    fn brute_force(s: &Subject, t: usize, camera: &Camera) -> Vec<u8> {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (o, d) = camera.ray(x as f64, y as f64);
                if (0..s.bodies.len()).any(|b| {
                    crate::synth::segment_distance((o, o + d * 1.0e5), s.body_segment(t, b))
                        <= s.bodies[b].radius
                }) {
                    img[y * w + x] = 255;
                }
            }
        }
        img
    }

    #[test]
    fn culled_silhouette_equals_testing_every_pixel() {
        let s = crate::synth::presets::preset("human_jumping_jacks", 12).unwrap();
        for k1 in [0.0, -0.05, -0.2] {
            let cams = RingRig {
                cameras: 3,
                width: 160,
                image_height: 120,
                focal: 175.0,
                k1,
                ..RingRig::default()
            }
            .build();
            for t in [0, 7] {
                for c in &cams {
                    let a = s.silhouette(t, c);
                    let b = brute_force(&s, t, c);
                    let on = b.iter().filter(|&&v| v > 0).count();
                    assert!(on > 200, "the body is in view ({on} pixels)");
                    assert_eq!(a, b, "k1 {k1}, frame {t}, {}", c.name);
                }
            }
        }
    }
}
