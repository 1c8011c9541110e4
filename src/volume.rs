//! Point volumes: the occupied voxels of one frame.
//!
//! A [`PointVolume`] stores integer lattice coordinates of occupied voxels on
//! a cubic lattice with a world `origin` (minimum corner of lattice cell
//! `(0, 0, 0)`, mm) and a `voxel_size` (mm). Voxel centres are
//! `origin + (index + 0.5) * voxel_size`. Voxels are kept sorted (z, then y,
//! then x) and unique, so two volumes with the same voxels compare equal.

use crate::grid::VoxelGrid;
use thiserror::Error;

/// Errors raised while building a volume.
#[derive(Debug, Error, PartialEq)]
pub enum VolumeError {
    /// The voxel size was zero, negative or not finite.
    #[error("voxel_size must be finite and > 0, got {}", crate::text::num(*.0))]
    BadVoxelSize(f64),
    /// A point had a NaN or infinite coordinate.
    #[error("point {index} has a non-finite coordinate {point:?}")]
    NonFinitePoint {
        /// Index of the point in the input.
        index: usize,
        /// Its coordinates.
        point: [f64; 3],
    },
    /// A dense occupancy buffer did not match its grid.
    #[error("occupancy buffer has {got} cells but the grid has {expected}")]
    WrongBufferSize {
        /// Cells in the grid.
        expected: usize,
        /// Cells supplied.
        got: usize,
    },
    /// Points spread over more lattice cells than an `i32` index can hold.
    #[error("points span {extent:.0} voxels on one axis, more than the lattice index range")]
    ExtentTooLarge {
        /// Extent in voxels.
        extent: f64,
    },
}

/// The occupied voxels of one frame on a cubic lattice.
#[derive(Debug, Clone, PartialEq)]
pub struct PointVolume {
    origin: [f64; 3],
    voxel_size: f64,
    voxels: Vec<[i32; 3]>,
    /// Optical centres (mm, the volume's frame) of the cameras that carved
    /// it; empty for a volume scanned or read without them.
    viewpoints: Vec<[f64; 3]>,
}

/// [`PointVolume::surface_mask`] uses a dense bitmap of the bounding box up
/// to this many cells per voxel (a body fills a tenth of its box or more).
pub const SURFACE_BITMAP_CELLS_PER_VOXEL: i64 = 512;

fn sort_key(v: &[i32; 3]) -> (i32, i32, i32) {
    (v[2], v[1], v[0])
}

impl PointVolume {
    /// A volume from lattice indices; duplicates are merged and the order is
    /// normalised.
    pub fn from_indices(
        origin: [f64; 3],
        voxel_size: f64,
        mut voxels: Vec<[i32; 3]>,
    ) -> Result<Self, VolumeError> {
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(VolumeError::BadVoxelSize(voxel_size));
        }
        if let Some(bad) = origin.iter().position(|v| !v.is_finite()) {
            let _ = bad;
            return Err(VolumeError::NonFinitePoint {
                index: 0,
                point: origin,
            });
        }
        voxels.sort_unstable_by_key(sort_key);
        voxels.dedup();
        Ok(Self {
            origin,
            voxel_size,
            voxels,
            viewpoints: Vec::new(),
        })
    }

    /// A volume from a dense occupancy buffer over `grid` (x fastest, one byte
    /// a cell, non-zero = occupied).
    pub fn from_dense(grid: &VoxelGrid, occupancy: &[u8]) -> Result<Self, VolumeError> {
        if occupancy.len() != grid.len() {
            return Err(VolumeError::WrongBufferSize {
                expected: grid.len(),
                got: occupancy.len(),
            });
        }
        // Skip empty words: most of a carved grid is empty.
        let mut voxels = Vec::new();
        for (w, chunk) in occupancy.chunks(8).enumerate() {
            if chunk.len() == 8 && u64::from_ne_bytes(chunk.try_into().unwrap()) == 0 {
                continue;
            }
            for (k, &o) in chunk.iter().enumerate() {
                if o != 0 {
                    let [i, j, kk] = grid.unlinear(w * 8 + k);
                    voxels.push([i as i32, j as i32, kk as i32]);
                }
            }
        }
        // Linear order is already (z, y, x) sorted and unique.
        Ok(Self {
            origin: grid.origin(),
            voxel_size: grid.voxel_size(),
            voxels,
            viewpoints: Vec::new(),
        })
    }

    /// A volume from world points (mm), each snapped to the voxel of the
    /// lattice `origin + n * voxel_size` that contains it; duplicates merge.
    ///
    /// With `origin = None` the lattice is placed so that the first point is
    /// a voxel centre, which makes voxel-centre point clouds (as written by
    /// [`crate::ply`]) round-trip exactly.
    pub fn from_world_points(
        points: &[[f64; 3]],
        voxel_size: f64,
        origin: Option<[f64; 3]>,
    ) -> Result<Self, VolumeError> {
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(VolumeError::BadVoxelSize(voxel_size));
        }
        for (index, p) in points.iter().enumerate() {
            if p.iter().any(|v| !v.is_finite()) {
                return Err(VolumeError::NonFinitePoint { index, point: *p });
            }
        }
        let Some(first) = points.first() else {
            let origin = origin.unwrap_or([0.0; 3]);
            return Self::from_indices(origin, voxel_size, Vec::new());
        };
        let mut min = *first;
        for p in points {
            for a in 0..3 {
                min[a] = min[a].min(p[a]);
            }
        }
        let origin = origin.unwrap_or_else(|| {
            // Lattice phase from the first point, shifted so indices start near 0.
            std::array::from_fn(|a| {
                let phase = first[a] - 0.5 * voxel_size;
                phase - ((phase - min[a]) / voxel_size).ceil() * voxel_size
            })
        });
        let mut voxels = Vec::with_capacity(points.len());
        for p in points {
            let mut idx = [0i32; 3];
            for a in 0..3 {
                let f = ((p[a] - origin[a]) / voxel_size).floor();
                // Points on a voxel centre may sit a hair below an integer + 0.5;
                // floor of the exact centre offset is what we want.
                if !(f > i32::MIN as f64 && f < i32::MAX as f64) {
                    return Err(VolumeError::ExtentTooLarge { extent: f.abs() });
                }
                idx[a] = f as i32;
            }
            voxels.push(idx);
        }
        Self::from_indices(origin, voxel_size, voxels)
    }

    /// Number of occupied voxels.
    pub fn len(&self) -> usize {
        self.voxels.len()
    }

    /// True when no voxel is occupied.
    pub fn is_empty(&self) -> bool {
        self.voxels.is_empty()
    }

    /// Edge length of a voxel (mm).
    pub fn voxel_size(&self) -> f64 {
        self.voxel_size
    }

    /// World position (mm) of the minimum corner of lattice cell `(0, 0, 0)`.
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }

    /// Occupied lattice indices, sorted (z, y, x) and unique.
    pub fn voxels(&self) -> &[[i32; 3]] {
        &self.voxels
    }

    /// World centre (mm) of lattice index `v`.
    pub fn centre_of(&self, v: [i32; 3]) -> [f64; 3] {
        std::array::from_fn(|a| self.origin[a] + (v[a] as f64 + 0.5) * self.voxel_size)
    }

    /// World centres (mm) of all occupied voxels, in voxel order.
    pub fn centres(&self) -> Vec<[f64; 3]> {
        self.voxels.iter().map(|&v| self.centre_of(v)).collect()
    }

    /// Occupied volume in mm^3.
    pub fn occupied_volume(&self) -> f64 {
        self.len() as f64 * self.voxel_size.powi(3)
    }

    /// Inclusive lattice bounding box `(min, max)`, or `None` when empty.
    pub fn index_bounds(&self) -> Option<([i32; 3], [i32; 3])> {
        let first = *self.voxels.first()?;
        let (mut lo, mut hi) = (first, first);
        for v in &self.voxels {
            for a in 0..3 {
                lo[a] = lo[a].min(v[a]);
                hi[a] = hi[a].max(v[a]);
            }
        }
        Some((lo, hi))
    }

    /// Mean of the voxel centres (mm), or `None` when empty.
    pub fn centroid(&self) -> Option<[f64; 3]> {
        if self.is_empty() {
            return None;
        }
        let mut s = [0.0f64; 3];
        for v in &self.voxels {
            for a in 0..3 {
                s[a] += v[a] as f64;
            }
        }
        let n = self.len() as f64;
        Some(std::array::from_fn(|a| {
            self.origin[a] + (s[a] / n + 0.5) * self.voxel_size
        }))
    }

    /// The sub-volume of the voxels whose `keep` flag is set (same lattice).
    pub fn select(&self, keep: &[bool]) -> PointVolume {
        assert_eq!(keep.len(), self.len(), "select mask must match the volume");
        let voxels = self
            .voxels
            .iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(v, _)| *v)
            .collect();
        PointVolume {
            origin: self.origin,
            voxel_size: self.voxel_size,
            voxels,
            viewpoints: self.viewpoints.clone(),
        }
    }

    /// The volume, recording the optical centres (mm, this volume's frame)
    /// of the cameras that carved it. The sequence stage uses them to tell
    /// a limb from a visual-hull wedge: a wedge is the volume every
    /// camera sees only behind or in front of other parts of the body.
    /// Non-finite centres are refused.
    pub fn with_viewpoints(mut self, viewpoints: Vec<[f64; 3]>) -> Result<Self, VolumeError> {
        self.set_viewpoints(viewpoints)?;
        Ok(self)
    }

    /// [`PointVolume::with_viewpoints`] in place; on error the volume is
    /// unchanged.
    pub fn set_viewpoints(&mut self, viewpoints: Vec<[f64; 3]>) -> Result<(), VolumeError> {
        if let Some(index) = viewpoints
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(VolumeError::NonFinitePoint {
                index,
                point: viewpoints[index],
            });
        }
        self.viewpoints = viewpoints;
        Ok(())
    }

    /// Optical centres of the cameras that carved the volume (may be empty).
    pub fn viewpoints(&self) -> &[[f64; 3]] {
        &self.viewpoints
    }

    /// Per voxel (in [`PointVolume::voxels`] order): whether one of its six
    /// face neighbours is empty, i.e. it lies on the surface.
    ///
    /// Looks neighbours up in a dense occupancy bitmap of the bounding box
    /// (padded by one cell) when that box holds at most
    /// [`SURFACE_BITMAP_CELLS_PER_VOXEL`] cells per voxel, O(1) each;
    /// otherwise (a few voxels far apart) by binary search.
    pub fn surface_mask(&self) -> Vec<bool> {
        const N6: [[i32; 3]; 6] = [
            [1, 0, 0],
            [-1, 0, 0],
            [0, 1, 0],
            [0, -1, 0],
            [0, 0, 1],
            [0, 0, -1],
        ];
        let Some((lo, hi)) = self.index_bounds() else {
            return Vec::new();
        };
        // Padded extents; i64 so that a box spanning the whole i32 lattice
        // neither overflows nor allocates.
        let ext: [i64; 3] = std::array::from_fn(|a| hi[a] as i64 - lo[a] as i64 + 3);
        let cells = ext.iter().try_fold(1i64, |acc, &e| acc.checked_mul(e));
        let limit = (self.len() as i64).saturating_mul(SURFACE_BITMAP_CELLS_PER_VOXEL);
        match cells {
            Some(cells) if cells <= limit => {
                let (ex, exy) = (ext[0], ext[0] * ext[1]);
                let cell = |v: &[i32; 3]| -> usize {
                    let x = v[0] as i64 - lo[0] as i64 + 1;
                    let y = v[1] as i64 - lo[1] as i64 + 1;
                    let z = v[2] as i64 - lo[2] as i64 + 1;
                    (x + ex * y + exy * z) as usize
                };
                let mut occupied = vec![0u64; (cells as usize).div_ceil(64)];
                for v in &self.voxels {
                    let c = cell(v);
                    occupied[c / 64] |= 1 << (c % 64);
                }
                let strides = [1i64, ex, exy];
                self.voxels
                    .iter()
                    .map(|v| {
                        let c = cell(v) as i64;
                        N6.iter().any(|d| {
                            let n = (c
                                + d[0] as i64 * strides[0]
                                + d[1] as i64 * strides[1]
                                + d[2] as i64 * strides[2])
                                as usize;
                            occupied[n / 64] & (1 << (n % 64)) == 0
                        })
                    })
                    .collect()
            }
            _ => self
                .voxels
                .iter()
                .map(|v| {
                    N6.iter().any(|d| {
                        let n = std::array::from_fn(|a| v[a].checked_add(d[a]));
                        match n {
                            [Some(x), Some(y), Some(z)] => self.find([x, y, z]).is_none(),
                            _ => true,
                        }
                    })
                })
                .collect(),
        }
    }

    /// Index of voxel `v` in [`PointVolume::voxels`], if occupied (binary search).
    pub fn find(&self, v: [i32; 3]) -> Option<usize> {
        self.voxels
            .binary_search_by_key(&sort_key(&v), sort_key)
            .ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_points_snap_and_merge() {
        let pts = [
            [10.0, 10.0, 10.0],
            [12.0, 9.0, 11.0], // same voxel as the first
            [30.0, 10.0, 10.0],
            [10.0, -10.0, 10.0],
        ];
        let v = PointVolume::from_world_points(&pts, 20.0, None).unwrap();
        assert_eq!(v.len(), 3);
        let c = v.centres();
        assert!(c.contains(&[10.0, 10.0, 10.0]));
        assert!(c.contains(&[30.0, 10.0, 10.0]));
        assert!(c.contains(&[10.0, -10.0, 10.0]));
    }

    /// Brute force: a voxel with an empty 6-neighbour, by binary search.
    fn surface_by_search(v: &PointVolume) -> Vec<bool> {
        v.voxels()
            .iter()
            .map(|p| {
                [
                    [1, 0, 0],
                    [-1, 0, 0],
                    [0, 1, 0],
                    [0, -1, 0],
                    [0, 0, 1],
                    [0, 0, -1],
                ]
                .iter()
                .any(|d: &[i32; 3]| {
                    let n: [Option<i32>; 3] = std::array::from_fn(|a| p[a].checked_add(d[a]));
                    match n {
                        [Some(x), Some(y), Some(z)] => v.find([x, y, z]).is_none(),
                        _ => true,
                    }
                })
            })
            .collect()
    }

    #[test]
    fn the_surface_of_a_solid_cube_is_its_shell() {
        let cube = |hollow: bool| -> PointVolume {
            let vox: Vec<[i32; 3]> = (0..125)
                .map(|i| [i % 5 - 2, (i / 5) % 5 + 7, i / 25 - 9])
                .filter(|v| !(hollow && *v == [0, 9, -7]))
                .collect();
            PointVolume::from_indices([0.0; 3], 10.0, vox).unwrap()
        };
        // Solid 5^3: the 3^3 core is interior.
        let v = cube(false);
        let mask = v.surface_mask();
        assert_eq!(mask, surface_by_search(&v));
        assert_eq!(mask.iter().filter(|&&m| !m).count(), 27);
        assert!(mask[v.find([-2, 8, -8]).unwrap()]);
        assert!(!mask[v.find([-1, 8, -8]).unwrap()]);
        // A cavity at the centre puts its six neighbours on the surface.
        let v = cube(true);
        let mask = v.surface_mask();
        assert_eq!(mask, surface_by_search(&v));
        assert_eq!(mask.iter().filter(|&&m| !m).count(), 26 - 6);
        assert!(mask[v.find([1, 9, -7]).unwrap()]);
    }

    #[test]
    fn the_surface_of_sparse_and_extreme_volumes_is_found_without_a_bitmap() {
        // Voxels far apart (the box would be 2^60 cells) and at the lattice's
        // limits: the binary-search path, no overflow.
        let vox = vec![
            [i32::MIN, 0, 0],
            [i32::MIN + 1, 0, 0],
            [i32::MAX, i32::MAX, i32::MAX],
            [0, 0, 0],
        ];
        let v = PointVolume::from_indices([0.0; 3], 10.0, vox).unwrap();
        assert_eq!(v.surface_mask(), vec![true; 4]);
        assert_eq!(v.surface_mask(), surface_by_search(&v));
        assert!(PointVolume::from_indices([0.0; 3], 10.0, vec![])
            .unwrap()
            .surface_mask()
            .is_empty());
    }

    #[test]
    fn dense_and_points_agree() {
        let g = VoxelGrid::new([-50.0, 0.0, 0.0], 10.0, [4, 3, 2]).unwrap();
        let mut occ = vec![0u8; g.len()];
        for l in [0usize, 5, 7, 23] {
            occ[l] = 1;
        }
        let a = PointVolume::from_dense(&g, &occ).unwrap();
        let centres = a.centres();
        let b = PointVolume::from_world_points(&centres, 10.0, Some(g.origin())).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.len(), 4);
        assert!(PointVolume::from_dense(&g, &occ[1..]).is_err());
    }

    #[test]
    fn bad_points_are_named() {
        let e = PointVolume::from_world_points(&[[0.0; 3], [f64::NAN, 0.0, 0.0]], 1.0, None)
            .unwrap_err();
        assert!(e.to_string().contains("point 1"), "{e}");
        assert!(PointVolume::from_world_points(&[[0.0; 3]], 0.0, None).is_err());
    }

    #[test]
    fn centroid_and_find() {
        let v = PointVolume::from_indices([0.0; 3], 2.0, vec![[0, 0, 0], [2, 0, 0]]).unwrap();
        assert_eq!(v.centroid(), Some([3.0, 1.0, 1.0]));
        assert_eq!(v.find([2, 0, 0]), Some(1));
        assert_eq!(v.find([1, 0, 0]), None);
    }
}
