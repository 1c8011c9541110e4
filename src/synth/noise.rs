//! Carving artefacts added to clean synthetic volumes.
//!
//! * **Surface flips**: every boundary voxel (occupied, with an empty face
//!   neighbour) is removed with probability `flip`, and every empty voxel
//!   touching the surface is added with the same probability.
//! * **Ghost blobs**: balls of `ghost_radius` voxels placed near the subject
//!   but detached from it (at least two voxels of clearance), as occlusion
//!   ghosting in carving leaves them.
//! * **Holes**: balls of `hole_radius` voxels removed around random surface
//!   voxels (missing silhouette pixels).
//!
//! Everything is seeded: the same spec and volume give the same result.

use crate::volume::PointVolume;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashSet;

/// Which artefacts to add, and how many.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseSpec {
    /// Probability of flipping a surface voxel (0..=1).
    pub flip: f64,
    /// Number of detached ghost blobs.
    pub ghosts: usize,
    /// Ghost radius in voxels.
    pub ghost_radius: f64,
    /// Number of surface holes.
    pub holes: usize,
    /// Hole radius in voxels.
    pub hole_radius: f64,
    /// Random seed.
    pub seed: u64,
}

impl Default for NoiseSpec {
    /// The "noisy variant" used in the tests: 5% flips, two ghosts of radius
    /// 2 voxels, three holes of radius 1.5 voxels.
    fn default() -> Self {
        NoiseSpec {
            flip: 0.05,
            ghosts: 2,
            ghost_radius: 2.0,
            holes: 3,
            hole_radius: 1.5,
            seed: 1,
        }
    }
}

/// Most ghosts or holes per frame a spec may ask for.
pub const MAX_ARTEFACTS: usize = 1000;

/// Most voxels the ghosts and holes of one frame may touch together.
pub const MAX_ARTEFACT_VOXELS: f64 = 2e7;

impl NoiseSpec {
    /// No noise at all.
    pub fn none() -> Self {
        NoiseSpec {
            flip: 0.0,
            ghosts: 0,
            ghost_radius: 2.0,
            holes: 0,
            hole_radius: 1.5,
            seed: 1,
        }
    }

    /// Parses `default`, `none` or comma-separated `key=value` pairs
    /// (`flip`, `ghosts`, `ghost_radius`, `holes`, `hole_radius`, `seed`),
    /// starting from [`NoiseSpec::none`]; e.g. `flip=0.05,ghosts=2,seed=7`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s.trim() {
            "default" => return Ok(Self::default()),
            "none" | "" => return Ok(Self::none()),
            _ => {}
        }
        let mut spec = Self::none();
        for part in s.split(',') {
            let (k, v) = part.split_once('=').ok_or_else(|| {
                format!(
                    "noise item '{}' is not key=value",
                    crate::text::escape(part)
                )
            })?;
            let bad = |what: &str| {
                format!(
                    "noise {}={}: {what}",
                    crate::text::escape(k),
                    crate::text::escape(v)
                )
            };
            match k.trim() {
                "flip" => {
                    spec.flip = v.trim().parse().map_err(|_| bad("not a number"))?;
                    if !(0.0..=1.0).contains(&spec.flip) {
                        return Err(bad("must be between 0 and 1"));
                    }
                }
                "ghosts" | "holes" => {
                    let n: usize = v.trim().parse().map_err(|_| bad("not a whole number"))?;
                    if n > MAX_ARTEFACTS {
                        return Err(bad(&format!("at most {MAX_ARTEFACTS} per frame")));
                    }
                    if k.trim() == "ghosts" {
                        spec.ghosts = n;
                    } else {
                        spec.holes = n;
                    }
                }
                "seed" => spec.seed = v.trim().parse().map_err(|_| bad("not a whole number"))?,
                "ghost_radius" | "hole_radius" => {
                    let r: f64 = v.trim().parse().map_err(|_| bad("not a number"))?;
                    if !(r.is_finite() && r > 0.0 && r <= 50.0) {
                        return Err(bad("must be in (0, 50] voxels"));
                    }
                    if k.trim() == "ghost_radius" {
                        spec.ghost_radius = r;
                    } else {
                        spec.hole_radius = r;
                    }
                }
                other => {
                    return Err(format!(
                        "unknown noise key '{}'; use flip, ghosts, ghost_radius, holes, hole_radius, seed",
                        crate::text::escape(other)
                    ))
                }
            }
        }
        let ball =
            |n: usize, r: f64| n as f64 * 4.0 / 3.0 * std::f64::consts::PI * (r + 1.0).powi(3);
        let touched = ball(spec.ghosts, spec.ghost_radius) + ball(spec.holes, spec.hole_radius);
        if touched > MAX_ARTEFACT_VOXELS {
            return Err(format!(
                "noise of {} ghosts and {} holes touches about {} voxels per frame, more than the limit of {}",
                spec.ghosts,
                spec.holes,
                crate::text::num(touched),
                crate::text::num(MAX_ARTEFACT_VOXELS)
            ));
        }
        Ok(spec)
    }

    /// True when the spec changes nothing.
    pub fn is_none(&self) -> bool {
        self.flip == 0.0 && self.ghosts == 0 && self.holes == 0
    }

    /// Applies the artefacts to `volume`; `frame` varies the seed per frame.
    pub fn apply(&self, volume: &PointVolume, frame: u64) -> PointVolume {
        if self.is_none() || volume.is_empty() {
            return volume.clone();
        }
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.seed ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut set: HashSet<[i32; 3]> = volume.voxels().iter().copied().collect();
        const FACES: [[i32; 3]; 6] = [
            [1, 0, 0],
            [-1, 0, 0],
            [0, 1, 0],
            [0, -1, 0],
            [0, 0, 1],
            [0, 0, -1],
        ];
        let add = |v: [i32; 3], d: [i32; 3]| [v[0] + d[0], v[1] + d[1], v[2] + d[2]];
        let surface: Vec<[i32; 3]> = volume
            .voxels()
            .iter()
            .copied()
            .filter(|&v| FACES.iter().any(|&d| !set.contains(&add(v, d))))
            .collect();
        // Holes first, around surface voxels of the clean volume.
        for _ in 0..self.holes {
            let c = surface[rng.random_range(0..surface.len())];
            for v in ball(c, self.hole_radius) {
                set.remove(&v);
            }
        }
        if self.flip > 0.0 {
            let mut outside: Vec<[i32; 3]> = Vec::new();
            for &v in &surface {
                for d in FACES {
                    let w = add(v, d);
                    if volume.find(w).is_none() {
                        outside.push(w);
                    }
                }
            }
            outside.sort_unstable();
            outside.dedup();
            for v in &surface {
                if rng.random::<f64>() < self.flip {
                    set.remove(v);
                }
            }
            for v in outside {
                if rng.random::<f64>() < self.flip {
                    set.insert(v);
                }
            }
        }
        if self.ghosts > 0 {
            let (lo, hi) = volume.index_bounds().expect("non-empty");
            let pad = (self.ghost_radius.ceil() as i32) + 4;
            let mut placed = 0;
            for _attempt in 0..2000 {
                if placed == self.ghosts {
                    break;
                }
                let c: [i32; 3] =
                    std::array::from_fn(|a| rng.random_range(lo[a] - pad..=hi[a] + pad));
                let clear = ball(c, self.ghost_radius + 2.5)
                    .iter()
                    .all(|v| !set.contains(v));
                if clear {
                    for v in ball(c, self.ghost_radius) {
                        set.insert(v);
                    }
                    placed += 1;
                }
            }
        }
        PointVolume::from_indices(
            volume.origin(),
            volume.voxel_size(),
            set.into_iter().collect(),
        )
        .expect("same lattice as a valid volume")
    }
}

fn ball(c: [i32; 3], r: f64) -> Vec<[i32; 3]> {
    let n = r.ceil() as i32;
    let mut out = Vec::new();
    for dz in -n..=n {
        for dy in -n..=n {
            for dx in -n..=n {
                if ((dx * dx + dy * dy + dz * dz) as f64) <= r * r {
                    out.push([c[0] + dx, c[1] + dy, c[2] + dz]);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Connectivity, VoxelGraph};

    fn slab() -> PointVolume {
        let mut v = Vec::new();
        for z in 0..8 {
            for y in 0..30 {
                for x in 0..12 {
                    v.push([x, y, z]);
                }
            }
        }
        PointVolume::from_indices([0.0; 3], 20.0, v).unwrap()
    }

    #[test]
    fn parse_specs() {
        assert_eq!(NoiseSpec::parse("default").unwrap(), NoiseSpec::default());
        let s = NoiseSpec::parse("flip=0.1,ghosts=3,seed=9").unwrap();
        assert_eq!((s.flip, s.ghosts, s.seed, s.holes), (0.1, 3, 9, 0));
        assert!(NoiseSpec::parse("flip=2").is_err());
        assert!(NoiseSpec::parse("wobble=1").is_err());
        assert!(NoiseSpec::parse("flip").is_err());
    }

    #[test]
    fn ghosts_are_detached_and_counted() {
        let v = slab();
        let spec = NoiseSpec {
            ghosts: 2,
            ..NoiseSpec::none()
        };
        let noisy = spec.apply(&v, 0);
        let (_, sizes) = VoxelGraph::new(&noisy, Connectivity::TwentySix).components();
        assert_eq!(sizes.len(), 3, "body plus two detached ghosts");
        assert_eq!(spec.apply(&v, 0), noisy, "seeded");
        assert_ne!(spec.apply(&v, 1), noisy, "frame varies the seed");
    }

    #[test]
    fn flips_and_holes_change_only_the_surface_region() {
        let v = slab();
        let spec = NoiseSpec {
            flip: 0.2,
            holes: 2,
            ..NoiseSpec::none()
        };
        let noisy = spec.apply(&v, 3);
        assert_ne!(noisy, v);
        // Deep interior voxels (3 or more from every face) are untouched.
        for x in 3..9 {
            for y in 3..27 {
                for z in 3..5 {
                    assert!(noisy.find([x, y, z]).is_some());
                }
            }
        }
        let ratio = noisy.len() as f64 / v.len() as f64;
        assert!((0.85..1.15).contains(&ratio), "{ratio}");
    }
}
