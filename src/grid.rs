//! Regular voxel grids: the lattice every volume lives on.
//!
//! A grid has a world-space `origin` (the minimum corner of voxel `(0, 0, 0)`,
//! in mm), a cubic `voxel_size` (mm) and integer `dims`. The centre of voxel
//! `(i, j, k)` is
//!
//! ```text
//! c(i, j, k) = origin + (i + 0.5, j + 0.5, k + 0.5) * voxel_size
//! ```
//!
//! Linear indices run with `x` fastest: `i + nx * (j + ny * k)`.

use thiserror::Error;

/// Errors raised when a grid is built from invalid parameters.
#[derive(Debug, Error, PartialEq)]
pub enum GridError {
    /// The voxel size was zero, negative or not finite.
    #[error("voxel_size must be finite and > 0, got {}", crate::text::num(*.0))]
    BadVoxelSize(f64),
    /// The origin had a NaN or infinite coordinate.
    #[error("grid origin must be finite, got {}", crate::text::nums(.0))]
    BadOrigin([f64; 3]),
    /// One of the dimensions was zero.
    #[error("grid dimensions must all be >= 1, got {0:?}")]
    EmptyDims([usize; 3]),
    /// The grid has more cells than can be indexed or allocated.
    #[error("grid of {dims:?} voxels has {cells} cells, more than the limit of {limit}")]
    TooLarge {
        /// Requested dimensions.
        dims: [usize; 3],
        /// Their product (saturated).
        cells: u128,
        /// Largest supported cell count.
        limit: u64,
    },
    /// Bounds that need more cells than the limit at this voxel size.
    #[error("bounds span {} x {} x {} voxels of {} mm, more than the limit of {limit} cells; use larger voxels or smaller bounds", crate::text::num(.span[0]), crate::text::num(.span[1]), crate::text::num(.span[2]), crate::text::num(*.voxel_size))]
    BoundsTooLarge {
        /// Voxels along each axis.
        span: [f64; 3],
        /// The voxel size (mm).
        voxel_size: f64,
        /// The most cells allowed.
        limit: u64,
    },
    /// Bounds with min > max or non-finite values.
    #[error("bounds must be finite with min < max on every axis, got min {} max {}", crate::text::nums(.min), crate::text::nums(.max))]
    BadBounds {
        /// Requested minimum corner.
        min: [f64; 3],
        /// Requested maximum corner.
        max: [f64; 3],
    },
}

/// Largest number of cells a grid may have (fits in `u32` linear indices).
pub const MAX_GRID_CELLS: u64 = u32::MAX as u64 - 1;

/// A regular cubic-voxel lattice over an axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelGrid {
    origin: [f64; 3],
    voxel_size: f64,
    dims: [usize; 3],
}

impl VoxelGrid {
    /// A grid with minimum corner `origin` (mm), cubic voxels of `voxel_size`
    /// mm and `dims` voxels along x, y and z.
    pub fn new(origin: [f64; 3], voxel_size: f64, dims: [usize; 3]) -> Result<Self, GridError> {
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(GridError::BadVoxelSize(voxel_size));
        }
        if origin.iter().any(|v| !v.is_finite()) {
            return Err(GridError::BadOrigin(origin));
        }
        if dims.contains(&0) {
            return Err(GridError::EmptyDims(dims));
        }
        let cells = dims.iter().map(|&d| d as u128).product::<u128>();
        if cells > MAX_GRID_CELLS as u128 {
            return Err(GridError::TooLarge {
                dims,
                cells,
                limit: MAX_GRID_CELLS,
            });
        }
        Ok(Self {
            origin,
            voxel_size,
            dims,
        })
    }

    /// The smallest grid of `voxel_size` voxels covering the box `[min, max]`
    /// (mm). Each axis gets `ceil((max - min) / voxel_size)` voxels.
    pub fn from_bounds(min: [f64; 3], max: [f64; 3], voxel_size: f64) -> Result<Self, GridError> {
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(GridError::BadVoxelSize(voxel_size));
        }
        let bad = (0..3).any(|a| !(min[a].is_finite() && max[a].is_finite() && min[a] < max[a]));
        if bad {
            return Err(GridError::BadBounds { min, max });
        }
        let span: [f64; 3] =
            std::array::from_fn(|a| ((max[a] - min[a]) / voxel_size - 1e-9).ceil().max(1.0));
        let cells = span.iter().product::<f64>();
        if cells.is_nan() || cells > MAX_GRID_CELLS as f64 {
            return Err(GridError::BoundsTooLarge {
                span,
                voxel_size,
                limit: MAX_GRID_CELLS,
            });
        }
        let dims = span.map(|n| n as usize);
        Self::new(min, voxel_size, dims)
    }

    /// World position (mm) of the minimum corner of voxel `(0, 0, 0)`.
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }

    /// Edge length of one voxel (mm).
    pub fn voxel_size(&self) -> f64 {
        self.voxel_size
    }

    /// Number of voxels along x, y, z.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Total number of cells.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Always false: a grid has at least one cell.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Maximum world corner of the grid (mm).
    pub fn max_corner(&self) -> [f64; 3] {
        std::array::from_fn(|a| self.origin[a] + self.dims[a] as f64 * self.voxel_size)
    }

    /// World centre (mm) of voxel `index`: `origin + (index + 0.5) * voxel_size`.
    pub fn centre(&self, index: [usize; 3]) -> [f64; 3] {
        std::array::from_fn(|a| self.origin[a] + (index[a] as f64 + 0.5) * self.voxel_size)
    }

    /// The voxel containing world point `p`, or `None` outside the grid.
    pub fn voxel_of(&self, p: [f64; 3]) -> Option<[usize; 3]> {
        let mut out = [0usize; 3];
        for a in 0..3 {
            let f = (p[a] - self.origin[a]) / self.voxel_size;
            if !(f >= 0.0 && f < self.dims[a] as f64) {
                return None;
            }
            out[a] = f as usize;
        }
        Some(out)
    }

    /// Linear index of voxel `index` (x fastest).
    pub fn linear(&self, index: [usize; 3]) -> usize {
        index[0] + self.dims[0] * (index[1] + self.dims[1] * index[2])
    }

    /// Inverse of [`VoxelGrid::linear`].
    pub fn unlinear(&self, linear: usize) -> [usize; 3] {
        let i = linear % self.dims[0];
        let r = linear / self.dims[0];
        [i, r % self.dims[1], r / self.dims[1]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_and_voxel_of_are_inverse() {
        let g = VoxelGrid::new([-100.0, 0.0, 50.0], 20.0, [10, 5, 3]).unwrap();
        assert_eq!(g.centre([0, 0, 0]), [-90.0, 10.0, 60.0]);
        assert_eq!(g.centre([9, 4, 2]), [90.0, 90.0, 100.0]);
        for l in 0..g.len() {
            let idx = g.unlinear(l);
            assert_eq!(g.linear(idx), l);
            assert_eq!(g.voxel_of(g.centre(idx)), Some(idx));
        }
        assert_eq!(g.voxel_of([-100.1, 1.0, 51.0]), None);
        assert_eq!(g.voxel_of([100.0, 1.0, 51.0]), None);
        assert_eq!(g.voxel_of([f64::NAN, 1.0, 51.0]), None);
    }

    #[test]
    fn invalid_parameters_are_rejected_with_the_rule() {
        let e = VoxelGrid::new([0.0; 3], -3.0, [1, 1, 1]).unwrap_err();
        assert_eq!(e.to_string(), "voxel_size must be finite and > 0, got -3");
        assert!(VoxelGrid::new([0.0; 3], 1.0, [0, 1, 1]).is_err());
        assert!(VoxelGrid::new([f64::NAN, 0.0, 0.0], 1.0, [1, 1, 1]).is_err());
        assert!(matches!(
            VoxelGrid::new([0.0; 3], 1.0, [1 << 20, 1 << 20, 1 << 20]),
            Err(GridError::TooLarge { .. })
        ));
        assert!(VoxelGrid::from_bounds([0.0; 3], [1.0, -1.0, 1.0], 0.1).is_err());
    }

    #[test]
    fn from_bounds_covers_the_box() {
        let g = VoxelGrid::from_bounds([-1000.0, 0.0, -1000.0], [1000.0, 2000.0, 1000.0], 20.0)
            .unwrap();
        assert_eq!(g.dims(), [100, 100, 100]);
        assert_eq!(g.max_corner(), [1000.0, 2000.0, 1000.0]);
        let g = VoxelGrid::from_bounds([0.0; 3], [25.0, 10.0, 10.0], 10.0).unwrap();
        assert_eq!(g.dims(), [3, 1, 1]);
    }
}
