//! The calibrated carver (paper section 2): silhouettes from calibrated
//! cameras carve a voxel grid.
//!
//! For every camera a voxel-to-pixel look-up table is computed once per rig
//! (the pixel containing the projected voxel centre, or "not seen" when the
//! projection falls outside the image or behind the camera). Per frame a
//! voxel is occupied when it lies inside the silhouette (mask value above
//! the threshold) in at least `k` of the cameras that see it, `k` being
//! `min_views` or, by default, every camera that sees it; a voxel seen by
//! fewer than `min_seen` cameras (default 2, capped at the rig's size)
//! stays empty. A camera whose image does not contain the voxel does
//! not carve it.
//!
//! Coarse-to-fine (default, exact): per frame, each mask is reduced to a
//! summed-area table of 8 x 8-pixel tiles holding "any foreground" (every
//! mask byte read once). Blocks of 8 x 8 x 8 voxels, then cells of 2 x 2 x 2
//! inside the surviving blocks, are skipped when enough cameras see all of
//! them (the projected footprint, bounded by sampled points plus a 1 px
//! margin, lies inside the image) and find no foreground tile under that
//! footprint (four table reads): then none of their voxels can be occupied.
//! Only the voxels of the remaining cells are tested one by one, so the
//! result equals the exhaustive carve (tested), about 4x faster on a person
//! in a 2 m cube. The footprint bound assumes mild lens distortion (edges
//! curving by well under a pixel between samples).
//!
//! Table memory: `4 * cameras * voxels` bytes for the voxel look-up tables
//! (8 cameras at 20 mm in a 2 m cube: 32 MB) plus `cameras * voxels` bytes of
//! cell footprints with coarse-to-fine (8 MB more).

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

impl<'a> MaskView<'a> {
    /// A mask whose rows follow each other with no padding (stride = width).
    pub fn packed(data: &'a [u8], width: usize, height: usize) -> Self {
        MaskView {
            data,
            width,
            height,
            stride: width,
        }
    }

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
    /// A voxel seen by fewer cameras than this (capped at the rig's camera
    /// count) stays empty; default 2. One camera cannot locate anything in
    /// depth: with four cameras, regions at the edge of the bounds that only
    /// one sees otherwise carve into ghosts that can outweigh the subject.
    pub min_seen: usize,
    /// A mask pixel is foreground when above this value; default 127
    /// (OpenCV's MOG2 marks shadows 127).
    pub threshold: u8,
    /// Skip blocks and cells that cameras prove empty (exact); default on.
    pub coarse_to_fine: bool,
    /// Largest look-up table memory accepted (bytes); default 4 GiB.
    pub max_table_bytes: u64,
}

impl Default for CarveParams {
    fn default() -> Self {
        CarveParams {
            min_views: None,
            min_seen: 2,
            threshold: 127,
            coarse_to_fine: true,
            max_table_bytes: 4 << 30,
        }
    }
}

impl crate::options::Options for CarveParams {
    const TABLE: &'static str = "carver";

    fn table() -> &'static [crate::options::OptionSpec<Self>] {
        use crate::options::{on_off, switch, whole, OptionSpec};
        const T: &[OptionSpec<CarveParams>] = &[
            OptionSpec {
                key: "threshold",
                values: "a whole number in 0..=255",
                help: "a mask pixel is foreground when above this (OpenCV's MOG2 marks shadows 127)",
                cli: true,
                get: |p| p.threshold.to_string(),
                set: |p, v| {
                    let t = whole(v, 0)?;
                    p.threshold = u8::try_from(t).map_err(|_| format!("{t} is above 255"))?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "min_views",
                values: "all | a whole number in 1..=cameras",
                help: "silhouette votes a voxel needs (all: every camera that sees it)",
                cli: true,
                get: |p| p.min_views.map_or("all".into(), |k| k.to_string()),
                set: |p, v| {
                    // 0 also means all: the C ABI's convention before this table.
                    p.min_views = match v {
                        "all" => None,
                        k => Some(whole(k, 0)?).filter(|&k| k > 0),
                    };
                    Ok(())
                },
            },
            OptionSpec {
                key: "min_seen",
                values: "a whole number >= 1",
                help: "a voxel fewer cameras see stays empty (capped at the camera count): one camera cannot locate anything in depth",
                cli: true,
                get: |p| p.min_seen.to_string(),
                set: |p, v| {
                    p.min_seen = whole(v, 1)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "exhaustive",
                values: "on | off",
                help: "test every voxel instead of skipping the cells the cameras prove empty (slower, same result)",
                cli: true,
                get: |p| on_off(!p.coarse_to_fine),
                set: |p, v| {
                    p.coarse_to_fine = !switch(v)?;
                    Ok(())
                },
            },
        ];
        T
    }

    /// The rules that need no rig (`min_views` against the camera count is
    /// checked by [`Carver::set_params`]).
    fn check(&self) -> Result<(), String> {
        if self.min_seen == 0 {
            return Err("min_seen must be >= 1".into());
        }
        Ok(())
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
    fn occupied(
        &self,
        l: usize,
        masks: &[MaskView],
        need: Option<usize>,
        thr: u8,
        min_seen: usize,
    ) -> bool {
        let n = self.grid.len();
        match need {
            // Every camera that sees the voxel must agree: one pass, out at
            // the first miss.
            None => {
                let mut seen = 0;
                for (c, m) in masks.iter().enumerate() {
                    let p = self.lut[c * n + l];
                    if p == NOT_SEEN {
                        continue;
                    }
                    if !Self::inside(p, m, thr) {
                        return false;
                    }
                    seen += 1;
                }
                seen >= min_seen.max(1)
            }
            Some(k) => {
                let seen = (0..self.cams)
                    .filter(|&c| self.lut[c * n + l] != NOT_SEEN)
                    .count();
                if seen < k.max(min_seen) {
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

/// Voxels per side of the two cell levels of coarse-to-fine: blocks of
/// 8 x 8 x 8 voxels, each split into cells of 2 x 2 x 2.
const BLOCK: usize = 8;
const CELL: usize = 2;

/// Per cell of a coarse grid and per camera, the tiles its projected
/// footprint covers, packed `tx0 | ty0 << 16 | tx1 << 32 | ty1 << 48`, or
/// `u64::MAX` when the camera cannot vouch for the whole cell (a sample
/// behind the camera, or the footprint not wholly inside the image).
struct Footprints {
    grid: VoxelGrid,
    rects: Vec<u64>,
}

impl Footprints {
    /// Footprints of the cells of `grid`, bounded by `samples^3` points
    /// spread evenly over each cell (corners included) plus a 1 px margin:
    /// 0.5 px for the pixel rounding of a voxel centre, 0.5 px to spare for
    /// projected edges curving between samples under mild distortion.
    fn build(cameras: &[Camera], grid: VoxelGrid, samples: usize) -> Footprints {
        let n = grid.len();
        let s = grid.voxel_size();
        let offsets: Vec<f64> = (0..samples)
            .map(|i| i as f64 / (samples - 1) as f64 - 0.5)
            .collect();
        let mut rects = vec![u64::MAX; n * cameras.len()];
        rects
            .par_chunks_mut(n)
            .zip(cameras)
            .for_each(|(table, cam)| {
                table
                    .par_chunks_mut(1024)
                    .enumerate()
                    .for_each(|(chunk, out)| {
                        for (i, slot) in out.iter_mut().enumerate() {
                            let c = grid.centre(grid.unlinear(chunk * 1024 + i));
                            if let Some(r) = Self::rect(cam, c, s, &offsets) {
                                *slot = r;
                            }
                        }
                    });
            });
        Footprints { grid, rects }
    }

    fn rect(cam: &Camera, c: [f64; 3], s: f64, offsets: &[f64]) -> Option<u64> {
        let (mut u0, mut v0, mut u1, mut v1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for &dz in offsets {
            for &dy in offsets {
                for &dx in offsets {
                    let [u, v] = cam.project([c[0] + dx * s, c[1] + dy * s, c[2] + dz * s])?;
                    u0 = u0.min(u);
                    v0 = v0.min(v);
                    u1 = u1.max(u);
                    v1 = v1.max(v);
                }
            }
        }
        let (u0, v0, u1, v1) = (u0 - 1.0, v0 - 1.0, u1 + 1.0, v1 + 1.0);
        if u0 < 0.0 || v0 < 0.0 || u1 > cam.width as f64 - 1.0 || v1 > cam.height as f64 - 1.0 {
            return None;
        }
        let t = |x: f64| (x as usize / TILE) as u64;
        Some(t(u0) | t(v0) << 16 | t(u1) << 32 | t(v1) << 48)
    }

    /// True when at least `needed` cameras see all of cell `l` and find no
    /// foreground tile under its footprint.
    #[inline]
    fn rejected(&self, l: usize, sats: &[TileSums], needed: usize) -> bool {
        let n = self.grid.len();
        let mut rejecting = 0;
        for (c, sat) in sats.iter().enumerate() {
            let r = self.rects[c * n + l];
            if r != u64::MAX && sat.empty(r) {
                rejecting += 1;
                if rejecting >= needed {
                    return true;
                }
            }
        }
        false
    }
}

/// One camera's per-frame summed-area table of foreground tiles: entry
/// `(x, y)` counts the tiles with a foreground pixel in `[0, x) x [0, y)`,
/// so whether a footprint rectangle holds any foreground is four reads.
struct TileSums {
    stride: usize,
    sums: Vec<u32>,
}

impl TileSums {
    /// Tiles of `TILE x TILE` pixels; a tile is foreground when any pixel is
    /// above `thr`. Each band of `TILE` rows is first reduced to its
    /// column-wise maximum (a byte-wise max the compiler vectorises), so
    /// every mask byte is read once.
    fn build(m: &MaskView, thr: u8) -> TileSums {
        let tw = m.width.div_ceil(TILE);
        let th = m.height.div_ceil(TILE);
        let stride = tw + 1;
        let mut sums = vec![0u32; stride * (th + 1)];
        let mut band = vec![0u8; tw * TILE];
        for ty in 0..th {
            band.fill(0);
            let cols = &mut band[..m.width];
            for y in ty * TILE..((ty + 1) * TILE).min(m.height) {
                let row = &m.data[y * m.stride..y * m.stride + m.width];
                for (b, &v) in cols.iter_mut().zip(row) {
                    *b = (*b).max(v);
                }
            }
            let mut run = 0u32;
            for tx in 0..tw {
                let any = band[tx * TILE..(tx + 1) * TILE].iter().any(|&v| v > thr);
                run += any as u32;
                sums[(ty + 1) * stride + tx + 1] = sums[ty * stride + tx + 1] + run;
            }
        }
        TileSums { stride, sums }
    }

    /// True when no tile of the packed inclusive rectangle is foreground.
    #[inline]
    fn empty(&self, r: u64) -> bool {
        let (x0, y0, x1, y1) = (
            (r & 0xFFFF) as usize,
            (r >> 16 & 0xFFFF) as usize,
            (r >> 32 & 0xFFFF) as usize + 1,
            (r >> 48) as usize + 1,
        );
        let w = self.stride;
        let s = &self.sums;
        s[y1 * w + x1] + s[y0 * w + x0] == s[y0 * w + x1] + s[y1 * w + x0]
    }
}

/// Footprints of the two coarse levels.
struct Coarse {
    blocks: Footprints,
    cells: Footprints,
}

impl Coarse {
    fn build(cameras: &[Camera], grid: VoxelGrid) -> Result<Coarse, CarveError> {
        let level = |k: usize, samples: usize| {
            let d = grid.dims();
            let cd = [d[0].div_ceil(k), d[1].div_ceil(k), d[2].div_ceil(k)];
            VoxelGrid::new(grid.origin(), k as f64 * grid.voxel_size(), cd)
                .map(|g| Footprints::build(cameras, g, samples))
                .map_err(|e| CarveError::BadParameter(e.to_string()))
        };
        Ok(Coarse {
            // Denser samples on the larger cells, whose edges curve more.
            blocks: level(BLOCK, 5)?,
            cells: level(CELL, 3)?,
        })
    }

    fn bytes(&self) -> usize {
        8 * (self.blocks.rects.len() + self.cells.rects.len())
    }
}

/// A carver for one rig and grid (tables built once). Immutable after
/// construction and `Sync`: frames may be carved from several threads.
pub struct Carver {
    cameras: Vec<Camera>,
    fine: Tables,
    coarse: Option<Coarse>,
    params: CarveParams,
}

impl Carver {
    /// Share of the grid's voxels that fewer than `k` cameras see (those
    /// the default `min_seen = 2` leaves empty when `k = 2`).
    pub fn share_seen_by_fewer_than(&self, k: usize) -> f64 {
        let n = self.fine.grid.len();
        if n == 0 {
            return 0.0;
        }
        let few = (0..n)
            .filter(|&l| {
                (0..self.fine.cams)
                    .filter(|&c| self.fine.lut[c * n + l] != NOT_SEEN)
                    .count()
                    < k
            })
            .count();
        few as f64 / n as f64
    }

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
        // 4 bytes a voxel and camera, plus 8 per 2x2x2 cell with coarse-to-fine.
        let per_voxel = if params.coarse_to_fine { 5 } else { 4 };
        let needed = grid.len() as u128 * cameras.len() as u128 * per_voxel;
        let limit = params.max_table_bytes.min(crate::limits::memory_limit());
        if needed > limit as u128 {
            return Err(CarveError::TooLarge {
                voxels: grid.len(),
                cameras: cameras.len(),
                needed,
                limit,
            });
        }
        let fine = Tables::build(cameras, grid);
        let coarse = if params.coarse_to_fine {
            Some(Coarse::build(cameras, grid)?)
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

    /// The carve-time parameters.
    pub fn params(&self) -> &CarveParams {
        &self.params
    }

    /// Changes the carve-time parameters (votes, `min_seen`, threshold,
    /// coarse-to-fine) without rebuilding the look-up tables; the coarse
    /// tables are built when coarse-to-fine is first turned on.
    /// `max_table_bytes` is kept as it was.
    pub fn set_params(&mut self, params: CarveParams) -> Result<(), CarveError> {
        if let Some(k) = params.min_views {
            if k == 0 || k > self.cameras.len() {
                return Err(CarveError::BadParameter(format!(
                    "min_views must be in 1..={}, got {k}",
                    self.cameras.len()
                )));
            }
        }
        if params.min_seen == 0 {
            return Err(CarveError::BadParameter("min_seen must be >= 1".into()));
        }
        if params.coarse_to_fine && self.coarse.is_none() {
            self.coarse = Some(Coarse::build(&self.cameras, self.fine.grid)?);
        }
        self.params = CarveParams {
            max_table_bytes: self.params.max_table_bytes,
            ..params
        };
        Ok(())
    }

    /// Bytes held by the look-up tables.
    pub fn table_bytes(&self) -> usize {
        4 * self.fine.lut.len() + self.coarse.as_ref().map_or(0, Coarse::bytes)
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
    /// Complexity: O(voxels * cameras) in the worst case. With coarse-to-fine
    /// the cost is one read of every mask byte plus work proportional to the
    /// cells near the visual hull.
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
        let min_seen = self.params.min_seen.clamp(1, self.cameras.len());
        let thr = self.params.threshold;
        let volume = match &self.coarse {
            None => {
                let mut occ = vec![0u8; g.len()];
                occ.par_chunks_mut(nx * ny)
                    .enumerate()
                    .for_each(|(z, slab)| {
                        let base = z * nx * ny;
                        for (i, o) in slab.iter_mut().enumerate() {
                            *o = self.fine.occupied(base + i, masks, need, thr, min_seen) as u8;
                        }
                    });
                PointVolume::from_dense(&g, &occ).expect("buffer matches grid")
            }
            Some(coarse) => self.carve_coarse_to_fine(coarse, masks),
        };
        Ok(volume
            .with_viewpoints(self.viewpoints())
            .expect("camera centres are finite"))
    }

    /// The cameras' optical centres (mm, world frame), recorded on every
    /// carved volume ([`PointVolume::viewpoints`]).
    pub fn viewpoints(&self) -> Vec<[f64; 3]> {
        // A camera whose centre is undefined (a degenerate projection
        // matrix) is left out: fewer viewpoints only keep more limbs.
        self.cameras
            .iter()
            .map(|c| c.pose().centre)
            .filter(|c| c.iter().all(|v| v.is_finite()))
            .collect()
    }

    /// Blocks, then cells, that enough cameras prove empty are skipped: one
    /// camera suffices by default (every seeing camera must agree), `n - k +
    /// 1` with `min_views = k`. The voxels of the remaining cells are tested
    /// one by one, so the result equals the exhaustive carve.
    fn carve_coarse_to_fine(&self, coarse: &Coarse, masks: &[MaskView]) -> PointVolume {
        let g = self.fine.grid;
        let [nx, ny, nz] = g.dims();
        let need = self.params.min_views;
        let min_seen = self.params.min_seen.clamp(1, self.cameras.len());
        let thr = self.params.threshold;
        let needed = match need {
            None => 1,
            Some(k) => self.cameras.len() - k + 1,
        };
        let sats: Vec<TileSums> = masks.par_iter().map(|m| TileSums::build(m, thr)).collect();
        let bg = coarse.blocks.grid;
        let cg = coarse.cells.grid;
        let [cx, cy, cz] = cg.dims();
        let per = BLOCK / CELL;
        let found: Vec<usize> = (0..bg.len())
            .into_par_iter()
            .with_min_len(8)
            .filter(|&b| !coarse.blocks.rejected(b, &sats, needed))
            .flat_map_iter(|b| {
                let [bx, by, bz] = bg.unlinear(b);
                let mut out = Vec::new();
                for kz in bz * per..((bz + 1) * per).min(cz) {
                    for ky in by * per..((by + 1) * per).min(cy) {
                        for kx in bx * per..((bx + 1) * per).min(cx) {
                            if coarse
                                .cells
                                .rejected(kx + cx * (ky + cy * kz), &sats, needed)
                            {
                                continue;
                            }
                            for z in kz * CELL..((kz + 1) * CELL).min(nz) {
                                for y in ky * CELL..((ky + 1) * CELL).min(ny) {
                                    for x in kx * CELL..((kx + 1) * CELL).min(nx) {
                                        let l = x + nx * (y + ny * z);
                                        if self.fine.occupied(l, masks, need, thr, min_seen) {
                                            out.push(l);
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
                out
            })
            .collect();
        // Blocks come out of order; `from_indices` sorts the voxels.
        let voxels = found
            .into_iter()
            .map(|l| {
                let [x, y, z] = g.unlinear(l);
                [x as i32, y as i32, z as i32]
            })
            .collect();
        PointVolume::from_indices(g.origin(), g.voxel_size(), voxels).expect("grid is valid")
    }
}
