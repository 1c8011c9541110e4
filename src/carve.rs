//! The calibrated carver (paper section 2): silhouettes from calibrated
//! cameras carve a voxel grid.
//!
//! For every camera a voxel-to-pixel look-up table is computed once per rig
//! (the pixel containing the projected voxel centre, or "not seen" when the
//! projection falls outside the image or behind the camera). Per frame a
//! voxel is occupied when it lies inside the silhouette (mask value above
//! the threshold) in at least `k` of the cameras that see it, `k` being
//! `min_views` or, by default, every camera that sees it; a voxel no camera
//! sees stays empty. A camera whose image does not contain the voxel does
//! not carve it.
//!
//! Coarse-to-fine (optional): cells of 2 x 2 x 2 voxels are carved first at
//! their centres; only voxels in occupied cells or cells next to one are
//! tested. This is approximate: a structure thinner than a cell that no
//! cell centre catches is lost.
//!
//! Table memory: `4 * cameras * voxels` bytes (e.g. 8 cameras at 20 mm in a
//! 2 m cube: 32 MB).

use crate::camera::Camera;
use crate::grid::VoxelGrid;
use crate::volume::PointVolume;
use rayon::prelude::*;
use thiserror::Error;

/// Errors of the carver.
#[derive(Debug, Error, PartialEq)]
pub enum CarveError {
    /// No camera.
    #[error("the rig has no camera")]
    NoCameras,
    /// A parameter broke its rule.
    #[error("invalid carving parameter: {0}")]
    BadParameter(String),
    /// The look-up tables would not fit the memory budget.
    #[error("look-up tables for {voxels} voxels x {cameras} cameras need {needed} bytes, more than the limit of {limit} bytes; use larger voxels or smaller bounds")]
    TooLarge {
        /// Grid cells.
        voxels: usize,
        /// Cameras.
        cameras: usize,
        /// Bytes needed.
        needed: u128,
        /// Bytes allowed.
        limit: u64,
    },
    /// The number of masks differs from the cameras.
    #[error("got {got} masks for {expected} cameras")]
    MaskCount {
        /// Cameras.
        expected: usize,
        /// Masks.
        got: usize,
    },
    /// A mask has the wrong size or a bad buffer.
    #[error("mask of camera '{camera}': {problem}")]
    BadMask {
        /// Camera name.
        camera: String,
        /// What is wrong.
        problem: String,
    },
}

/// A borrowed 8-bit mask with any row stride (bytes between row starts), as
/// a padded `cv::Mat` or a NumPy view has.
#[derive(Debug, Clone, Copy)]
pub struct MaskView<'a> {
    /// Pixel bytes; row `y` starts at `y * stride`.
    pub data: &'a [u8],
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Bytes between row starts (>= width).
    pub stride: usize,
}

impl MaskView<'_> {
    fn check(&self, cam: &Camera) -> Result<(), CarveError> {
        let bad = |p: String| {
            Err(CarveError::BadMask {
                camera: cam.name.clone(),
                problem: p,
            })
        };
        if self.width != cam.width as usize || self.height != cam.height as usize {
            return bad(format!(
                "is {}x{} but the camera's image is {}x{}",
                self.width, self.height, cam.width, cam.height
            ));
        }
        if self.stride < self.width {
            return bad(format!(
                "stride {} is less than the width {}",
                self.stride, self.width
            ));
        }
        let need = (self.height - 1)
            .checked_mul(self.stride)
            .and_then(|v| v.checked_add(self.width))
            .unwrap_or(usize::MAX);
        if self.data.len() < need {
            return bad(format!(
                "buffer holds {} bytes, needs {need}",
                self.data.len()
            ));
        }
        Ok(())
    }
}

/// Parameters of the carver.
#[derive(Debug, Clone, PartialEq)]
pub struct CarveParams {
    /// Silhouette votes needed; `None` = every camera that sees the voxel.
    pub min_views: Option<usize>,
    /// A mask pixel is foreground when above this value; default 127
    /// (OpenCV's MOG2 marks shadows 127).
    pub threshold: u8,
    /// Carve 2x coarser cells first and refine only near them.
    pub coarse_to_fine: bool,
    /// Largest look-up table memory accepted (bytes); default 4 GiB.
    pub max_table_bytes: u64,
}

impl Default for CarveParams {
    fn default() -> Self {
        CarveParams {
            min_views: None,
            threshold: 127,
            coarse_to_fine: false,
            max_table_bytes: 4 << 30,
        }
    }
}

const NOT_SEEN: u32 = u32::MAX;

/// Look-up tables of one grid, camera-major (`lut[c * voxels + v]`): the
/// pixel `(x, y)` of voxel `v` in camera `c` packed as `x | y << 16`, or
/// [`NOT_SEEN`]. Camera-major order lets the per-voxel test read the first
/// camera's table as one stream; the other tables are touched only for the
/// few voxels that survive it.
struct Tables {
    grid: VoxelGrid,
    cams: usize,
    lut: Vec<u32>,
}

impl Tables {
    fn build(cameras: &[Camera], grid: VoxelGrid) -> Tables {
        let cams = cameras.len();
        let n = grid.len();
        let mut lut = vec![NOT_SEEN; n * cams];
        lut.par_chunks_mut(n).zip(cameras).for_each(|(table, cam)| {
            table
                .par_chunks_mut(4096)
                .enumerate()
                .for_each(|(chunk, out)| {
                    for (i, slot) in out.iter_mut().enumerate() {
                        let c = grid.centre(grid.unlinear(chunk * 4096 + i));
                        if let Some((x, y)) = cam.pixel_of(c) {
                            *slot = x | (y << 16);
                        }
                    }
                });
        });
        Tables { grid, cams, lut }
    }

    #[inline]
    fn inside(p: u32, m: &MaskView, thr: u8) -> bool {
        let (x, y) = ((p & 0xFFFF) as usize, (p >> 16) as usize);
        m.data[y * m.stride + x] > thr
    }

    /// Occupancy of voxel `l`.
    #[inline]
    fn occupied(&self, l: usize, masks: &[MaskView], need: Option<usize>, thr: u8) -> bool {
        let n = self.grid.len();
        match need {
            // Every camera that sees the voxel must agree: one pass, out at
            // the first miss.
            None => {
                let mut seen = false;
                for (c, m) in masks.iter().enumerate() {
                    let p = self.lut[c * n + l];
                    if p == NOT_SEEN {
                        continue;
                    }
                    if !Self::inside(p, m, thr) {
                        return false;
                    }
                    seen = true;
                }
                seen
            }
            Some(k) => {
                let seen = (0..self.cams)
                    .filter(|&c| self.lut[c * n + l] != NOT_SEEN)
                    .count();
                if seen < k {
                    return false;
                }
                let (mut hits, mut misses) = (0, 0);
                for (c, m) in masks.iter().enumerate() {
                    let p = self.lut[c * n + l];
                    if p == NOT_SEEN {
                        continue;
                    }
                    if Self::inside(p, m, thr) {
                        hits += 1;
                        if hits >= k {
                            return true;
                        }
                    } else {
                        misses += 1;
                        if misses > seen - k {
                            return false;
                        }
                    }
                }
                false
            }
        }
    }
}

/// A carver for one rig and grid (tables built once). Immutable after
/// construction and `Sync`: frames may be carved from several threads.
pub struct Carver {
    cameras: Vec<Camera>,
    fine: Tables,
    coarse: Option<Tables>,
    params: CarveParams,
}

impl Carver {
    /// Builds the look-up tables for `cameras` over `grid`.
    pub fn new(
        cameras: &[Camera],
        grid: VoxelGrid,
        params: CarveParams,
    ) -> Result<Self, CarveError> {
        if cameras.is_empty() {
            return Err(CarveError::NoCameras);
        }
        if let Some(k) = params.min_views {
            if k == 0 || k > cameras.len() {
                return Err(CarveError::BadParameter(format!(
                    "min_views must be in 1..={}, got {k}",
                    cameras.len()
                )));
            }
        }
        if cameras.iter().any(|c| c.width > 65535 || c.height > 65535) {
            return Err(CarveError::BadParameter(
                "images larger than 65535 pixels are not supported".into(),
            ));
        }
        let needed = grid.len() as u128 * cameras.len() as u128 * 4;
        if needed > params.max_table_bytes as u128 {
            return Err(CarveError::TooLarge {
                voxels: grid.len(),
                cameras: cameras.len(),
                needed,
                limit: params.max_table_bytes,
            });
        }
        let fine = Tables::build(cameras, grid);
        let coarse = if params.coarse_to_fine {
            let d = grid.dims();
            let cd = [d[0].div_ceil(2), d[1].div_ceil(2), d[2].div_ceil(2)];
            let cg = VoxelGrid::new(grid.origin(), 2.0 * grid.voxel_size(), cd)
                .map_err(|e| CarveError::BadParameter(e.to_string()))?;
            Some(Tables::build(cameras, cg))
        } else {
            None
        };
        Ok(Carver {
            cameras: cameras.to_vec(),
            fine,
            coarse,
            params,
        })
    }

    /// Bytes held by the look-up tables.
    pub fn table_bytes(&self) -> usize {
        4 * (self.fine.lut.len() + self.coarse.as_ref().map_or(0, |c| c.lut.len()))
    }

    /// The grid carved.
    pub fn grid(&self) -> VoxelGrid {
        self.fine.grid
    }

    /// The cameras, in mask order.
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// Carves one frame; `masks[i]` belongs to camera `i`.
    ///
    /// Complexity: O(voxels * cameras) in the worst case; most empty voxels
    /// are rejected by their first camera.
    pub fn carve(&self, masks: &[MaskView]) -> Result<PointVolume, CarveError> {
        if masks.len() != self.cameras.len() {
            return Err(CarveError::MaskCount {
                expected: self.cameras.len(),
                got: masks.len(),
            });
        }
        for (m, c) in masks.iter().zip(&self.cameras) {
            m.check(c)?;
        }
        let g = self.fine.grid;
        let [nx, ny, _] = g.dims();
        let need = self.params.min_views;
        let thr = self.params.threshold;
        let mut occ = vec![0u8; g.len()];
        match &self.coarse {
            None => {
                occ.par_chunks_mut(nx * ny)
                    .enumerate()
                    .for_each(|(z, slab)| {
                        let base = z * nx * ny;
                        for (i, o) in slab.iter_mut().enumerate() {
                            *o = self.fine.occupied(base + i, masks, need, thr) as u8;
                        }
                    });
            }
            Some(coarse) => {
                let cg = coarse.grid;
                let [cx, cy, cz] = cg.dims();
                let mut cocc = vec![0u8; cg.len()];
                cocc.par_iter_mut()
                    .enumerate()
                    .for_each(|(l, o)| *o = coarse.occupied(l, masks, need, thr) as u8);
                // Cells to refine: occupied or next to an occupied cell.
                let mut refine = vec![false; cg.len()];
                for z in 0..cz {
                    for y in 0..cy {
                        for x in 0..cx {
                            if cocc[x + cx * (y + cy * z)] == 0 {
                                continue;
                            }
                            for dz in z.saturating_sub(1)..=(z + 1).min(cz - 1) {
                                for dy in y.saturating_sub(1)..=(y + 1).min(cy - 1) {
                                    for dx in x.saturating_sub(1)..=(x + 1).min(cx - 1) {
                                        refine[dx + cx * (dy + cy * dz)] = true;
                                    }
                                }
                            }
                        }
                    }
                }
                occ.par_chunks_mut(nx * ny)
                    .enumerate()
                    .for_each(|(z, slab)| {
                        let base = z * nx * ny;
                        for y in 0..ny {
                            for x in 0..nx {
                                if refine[x / 2 + cx * (y / 2 + cy * (z / 2))] {
                                    slab[x + nx * y] =
                                        self.fine.occupied(base + x + nx * y, masks, need, thr)
                                            as u8;
                                }
                            }
                        }
                    });
            }
        }
        Ok(PointVolume::from_dense(&g, &occ).expect("buffer matches grid"))
    }
}
