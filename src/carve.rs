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
//! Coarse-to-fine (default, exact): per frame, each mask is reduced to a map
//! of 8 x 8-pixel tiles holding "any foreground". A cell of 2 x 2 x 2 voxels
//! is skipped when enough cameras see all of it (its projected footprint,
//! bounded by 27 sampled points plus a 1 px margin, lies inside the image)
//! and find no foreground tile under that footprint: then none of its
//! voxels can be occupied. Every other cell's voxels are tested one by one,
//! so the result equals the exhaustive carve (tested), at about half the
//! cost on a person in a 2 m cube. The footprint bound assumes mild lens
//! distortion (edges curving by well under a pixel across a cell).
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
    /// Skip 2x coarser cells that cameras prove empty (exact); default on.
    pub coarse_to_fine: bool,
    /// Largest look-up table memory accepted (bytes); default 4 GiB.
    pub max_table_bytes: u64,
}

impl Default for CarveParams {
    fn default() -> Self {
        CarveParams {
            min_views: None,
            threshold: 127,
            coarse_to_fine: true,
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

/// Pixel size of the tiles of the per-frame "any foreground" maps.
const TILE: usize = 8;

/// Per coarse cell (2 x 2 x 2 voxels) and camera, the tiles its projected
/// footprint covers, packed `tx0 | ty0 << 16 | tx1 << 32 | ty1 << 48`, or
/// `u64::MAX` when the camera cannot vouch for the whole cell (a corner
/// behind the camera, or the footprint not wholly inside the image).
struct Footprints {
    grid: VoxelGrid,
    rects: Vec<u64>,
}

impl Footprints {
    fn build(cameras: &[Camera], grid: VoxelGrid) -> Footprints {
        let n = grid.len();
        let s = grid.voxel_size();
        let mut rects = vec![u64::MAX; n * cameras.len()];
        rects
            .par_chunks_mut(n)
            .zip(cameras)
            .for_each(|(table, cam)| {
                for (l, slot) in table.iter_mut().enumerate() {
                    let c = grid.centre(grid.unlinear(l));
                    let (mut u0, mut v0, mut u1, mut v1) = (
                        f64::INFINITY,
                        f64::INFINITY,
                        f64::NEG_INFINITY,
                        f64::NEG_INFINITY,
                    );
                    let mut ok = true;
                    // Corners, edge midpoints, face centres and the centre bound
                    // the projected cell under mild distortion; 1 px margin (0.5
                    // for the pixel rounding of a voxel centre, 0.5 to spare).
                    'corners: for dz in [-0.5, 0.0, 0.5] {
                        for dy in [-0.5, 0.0, 0.5] {
                            for dx in [-0.5, 0.0, 0.5] {
                                match cam.project([c[0] + dx * s, c[1] + dy * s, c[2] + dz * s]) {
                                    Some([u, v]) => {
                                        u0 = u0.min(u);
                                        v0 = v0.min(v);
                                        u1 = u1.max(u);
                                        v1 = v1.max(v);
                                    }
                                    None => {
                                        ok = false;
                                        break 'corners;
                                    }
                                }
                            }
                        }
                    }
                    let (u0, v0, u1, v1) = (u0 - 1.0, v0 - 1.0, u1 + 1.0, v1 + 1.0);
                    if !ok
                        || u0 < 0.0
                        || v0 < 0.0
                        || u1 > cam.width as f64 - 1.0
                        || v1 > cam.height as f64 - 1.0
                    {
                        continue;
                    }
                    let t = |x: f64| (x as usize / TILE) as u64;
                    *slot = t(u0) | t(v0) << 16 | t(u1) << 32 | t(v1) << 48;
                }
            });
        Footprints { grid, rects }
    }
}

/// Per camera, one byte per `TILE x TILE` tile: any foreground pixel in it.
fn tile_maps(masks: &[MaskView], thr: u8) -> Vec<(Vec<u8>, usize)> {
    masks
        .par_iter()
        .map(|m| {
            let tw = m.width.div_ceil(TILE);
            let th = m.height.div_ceil(TILE);
            let mut t = vec![0u8; tw * th];
            for y in 0..m.height {
                let row = &m.data[y * m.stride..y * m.stride + m.width];
                let trow = &mut t[(y / TILE) * tw..(y / TILE + 1) * tw];
                for (tx, chunk) in row.chunks(TILE).enumerate() {
                    let hit = if thr == 127 && chunk.len() == 8 {
                        // Above 127 is the high bit: eight pixels at once.
                        u64::from_ne_bytes(chunk.try_into().unwrap()) & 0x8080_8080_8080_8080 != 0
                    } else {
                        chunk.iter().any(|&v| v > thr)
                    };
                    trow[tx] |= hit as u8;
                }
            }
            (t, tw)
        })
        .collect()
}

/// A carver for one rig and grid (tables built once). Immutable after
/// construction and `Sync`: frames may be carved from several threads.
pub struct Carver {
    cameras: Vec<Camera>,
    fine: Tables,
    coarse: Option<Footprints>,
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
            Some(Footprints::build(cameras, cg))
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
        4 * self.fine.lut.len() + 8 * self.coarse.as_ref().map_or(0, |c| c.rects.len())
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
                // A cell is skipped when enough cameras see all of it with
                // no foreground in its footprint: one suffices by default
                // (every seeing camera must agree), more than `n - k` with
                // `min_views = k`. The other cells' voxels are tested one by
                // one, so the result equals the exhaustive carve.
                let tiles = tile_maps(masks, thr);
                let cg = coarse.grid;
                let [cx, cy, _] = cg.dims();
                let ncam = self.cameras.len();
                let cn = cg.len();
                let skip_needed = match need {
                    None => 1,
                    Some(k) => ncam - k + 1,
                };
                let mut live = vec![false; cn];
                live.par_iter_mut().enumerate().for_each(|(l, o)| {
                    let mut rejecting = 0;
                    for (c, (t, tw)) in tiles.iter().enumerate() {
                        let r = coarse.rects[c * cn + l];
                        if r == u64::MAX {
                            continue;
                        }
                        let (x0, y0, x1, y1) = (
                            (r & 0xFFFF) as usize,
                            (r >> 16 & 0xFFFF) as usize,
                            (r >> 32 & 0xFFFF) as usize,
                            (r >> 48) as usize,
                        );
                        let empty = (y0..=y1)
                            .all(|ty| t[ty * tw + x0..=ty * tw + x1].iter().all(|&b| b == 0));
                        if empty {
                            rejecting += 1;
                            if rejecting >= skip_needed {
                                return;
                            }
                        }
                    }
                    *o = true;
                });
                occ.par_chunks_mut(nx * ny)
                    .enumerate()
                    .for_each(|(z, slab)| {
                        let base = z * nx * ny;
                        for y in 0..ny {
                            let crow = cx * (y / 2 + cy * (z / 2));
                            for x in 0..nx {
                                if live[x / 2 + crow] {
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
