//! PNG figures of every stage, in the spirit of the paper's figures 2–5:
//! the volume with its skeleton curve and the posture, the intrinsic-space
//! volume with its concentric shells, each branch's joint clustering, and
//! the sequence's per-frame quality.
//!
//! Everything is drawn with the `image` crate on a plain RGB canvas and
//! labelled in a built-in 5x7 bitmap font: no system fonts, no network.

mod font;

use crate::model::FrameModel;
use crate::sequence::motion::{FrameQuality, Motion};
use crate::sequence::normalise::CommonModel;
use crate::sequence::{to_y_up, ModelAndMotion};
use crate::solver::{FrameSolution, SolveError};
use crate::synth::Up;
use image::{Rgb, RgbImage};

/// Background, text and palette colours.
const BG: Rgb<u8> = Rgb([250, 250, 248]);
const INK: Rgb<u8> = Rgb([40, 40, 48]);
const GRID: Rgb<u8> = Rgb([222, 222, 218]);
const CURVE: Rgb<u8> = Rgb([230, 140, 20]);
const BONE: Rgb<u8> = Rgb([30, 90, 200]);
const JOINT: Rgb<u8> = Rgb([200, 30, 40]);
const PALETTE: [Rgb<u8>; 6] = [
    Rgb([66, 133, 244]),
    Rgb([219, 68, 55]),
    Rgb([244, 180, 0]),
    Rgb([15, 157, 88]),
    Rgb([171, 71, 188]),
    Rgb([0, 172, 193]),
];

/// An RGB canvas with the few drawing primitives the figures need.
pub struct Canvas {
    img: RgbImage,
}

impl Canvas {
    /// A `w` x `h` canvas filled with the background.
    pub fn new(w: u32, h: u32) -> Self {
        Canvas {
            img: RgbImage::from_pixel(w, h, BG),
        }
    }

    /// The finished image.
    pub fn into_image(self) -> RgbImage {
        self.img
    }

    fn put(&mut self, x: i64, y: i64, c: Rgb<u8>) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, c);
        }
    }

    /// Fills the rectangle `[x0, x1) x [y0, y1)`.
    pub fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb<u8>) {
        let (xa, xb) = (x0.min(x1).round() as i64, x0.max(x1).round() as i64);
        let (ya, yb) = (y0.min(y1).round() as i64, y0.max(y1).round() as i64);
        for y in ya..yb.max(ya + 1) {
            for x in xa..xb.max(xa + 1) {
                self.put(x, y, c);
            }
        }
    }

    /// A filled disc.
    pub fn disc(&mut self, cx: f64, cy: f64, r: f64, c: Rgb<u8>) {
        let ri = r.ceil() as i64;
        let (x0, y0) = (cx.round() as i64, cy.round() as i64);
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let (px, py) = ((x0 + dx) as f64 - cx, (y0 + dy) as f64 - cy);
                if px * px + py * py <= r * r + 0.25 {
                    self.put(x0 + dx, y0 + dy, c);
                }
            }
        }
    }

    /// A line of the given width (discs along the segment).
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], width: f64, c: Rgb<u8>) {
        if !(a.iter().chain(&b).all(|v| v.is_finite())) {
            return;
        }
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let steps = (len * 2.0).ceil().clamp(1.0, 1.0e5) as usize;
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let (x, y) = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]));
            if width <= 1.0 {
                self.put(x.round() as i64, y.round() as i64, c);
            } else {
                self.disc(x, y, 0.5 * width, c);
            }
        }
    }

    /// Text with its top-left corner at `(x, y)`, `scale` pixels per font dot.
    pub fn text(&mut self, x: f64, y: f64, s: &str, scale: u32, c: Rgb<u8>) {
        let (x, y, k) = (x.round() as i64, y.round() as i64, scale.max(1) as i64);
        for (i, ch) in s.chars().enumerate() {
            let g = font::glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        for dy in 0..k {
                            for dx in 0..k {
                                self.put(
                                    x + (i as i64 * 6 + col) * k + dx,
                                    y + row as i64 * k + dy,
                                    c,
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Width in pixels of `s` drawn at `scale`.
fn text_width(s: &str, scale: u32) -> f64 {
    (s.chars().count() * 6 * scale as usize) as f64
}

/// A rectangle of the canvas showing data coordinates `[lo, hi]` with equal
/// scale on both axes (`equal`) or filling it.
#[derive(Clone, Copy)]
struct Panel {
    px: [f64; 4],
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Panel {
    fn new(px: [f64; 4], lo: [f64; 2], hi: [f64; 2], equal: bool) -> Self {
        let (mut lo, mut hi) = (lo, hi);
        for a in 0..2 {
            if !(hi[a] - lo[a]).is_finite() || hi[a] - lo[a] < 1e-9 {
                lo[a] -= 0.5;
                hi[a] += 0.5;
            }
        }
        if equal {
            let (w, h) = (px[2] - px[0], px[3] - px[1]);
            let s = ((hi[0] - lo[0]) / w).max((hi[1] - lo[1]) / h);
            let c = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
            lo = [c[0] - 0.5 * s * w, c[1] - 0.5 * s * h];
            hi = [c[0] + 0.5 * s * w, c[1] + 0.5 * s * h];
        }
        Panel { px, lo, hi }
    }

    fn map(&self, p: [f64; 2]) -> [f64; 2] {
        [
            self.px[0]
                + (p[0] - self.lo[0]) / (self.hi[0] - self.lo[0]) * (self.px[2] - self.px[0]),
            self.px[3]
                - (p[1] - self.lo[1]) / (self.hi[1] - self.lo[1]) * (self.px[3] - self.px[1]),
        ]
    }

    /// Pixels per data unit along x.
    fn scale(&self) -> f64 {
        (self.px[2] - self.px[0]) / (self.hi[0] - self.lo[0])
    }

    fn frame(&self, c: &mut Canvas) {
        let [x0, y0, x1, y1] = self.px;
        for (a, b) in [
            ([x0, y0], [x1, y0]),
            ([x1, y0], [x1, y1]),
            ([x1, y1], [x0, y1]),
            ([x0, y1], [x0, y0]),
        ] {
            c.line(a, b, 1.0, GRID);
        }
    }
}

fn bounds2(points: impl Iterator<Item = [f64; 2]>) -> ([f64; 2], [f64; 2]) {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in points {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    if !lo[0].is_finite() {
        return ([0.0; 2], [1.0; 2]);
    }
    (lo, hi)
}

/// A tree drawn as segments from each point to its parent.
pub struct Tree<'a> {
    /// Points (mm, Y-up).
    pub points: &'a [[f64; 3]],
    /// Parent of each point.
    pub parents: &'a [Option<usize>],
}

/// What [`volume_figure`] draws for one frame (all in the same Y-up world, mm).
pub struct FrameView<'a> {
    /// Frame index, for the title.
    pub frame: usize,
    /// Voxel centres.
    pub voxels: &'a [[f64; 3]],
    /// Voxel edge (mm).
    pub voxel_size: f64,
    /// The frame's skeleton curve (pass 1).
    pub curve: Option<Tree<'a>>,
    /// The posture: the output motion's joints and End Sites.
    pub posture: Tree<'a>,
}

/// Size of [`volume_figure`].
pub const VOLUME_SIZE: (u32, u32) = (960, 540);

/// The volume seen from the front (X right, Y up) and the side (Z right,
/// Y up), nearer voxels lighter, with the skeleton curve (orange) and the
/// posture (blue bones, red joints): the paper's figures 2 and 5.
pub fn volume_figure(v: &FrameView) -> RgbImage {
    let (w, h) = VOLUME_SIZE;
    let mut c = Canvas::new(w, h);
    c.text(
        16.0,
        12.0,
        &format!(
            "FRAME {}: {} VOXELS; SKELETON CURVE (ORANGE), POSTURE (BLUE)",
            v.frame,
            v.voxels.len()
        ),
        2,
        INK,
    );
    let views: [(&str, usize, usize); 2] = [("FRONT (X, Y)", 0, 2), ("SIDE (Z, Y)", 2, 0)];
    let all: Vec<[f64; 3]> = v.voxels.iter().chain(v.posture.points).copied().collect();
    for (i, &(label, horiz, depth)) in views.iter().enumerate() {
        let x0 = 16.0 + i as f64 * (w as f64 / 2.0);
        let px = [x0, 60.0, x0 + w as f64 / 2.0 - 32.0, h as f64 - 16.0];
        let (lo, hi) = bounds2(all.iter().map(|p| [p[horiz], p[1]]));
        let pad = 2.0 * v.voxel_size;
        let panel = Panel::new(
            px,
            [lo[0] - pad, lo[1] - pad],
            [hi[0] + pad, hi[1] + pad],
            true,
        );
        panel.frame(&mut c);
        c.text(px[0] + 6.0, px[1] + 6.0, label, 2, INK);
        // Far voxels first; shade by depth.
        let mut order: Vec<usize> = (0..v.voxels.len()).collect();
        let sign = if depth == 2 { 1.0 } else { -1.0 };
        order.sort_by(|&a, &b| (sign * v.voxels[a][depth]).total_cmp(&(sign * v.voxels[b][depth])));
        let (dlo, dhi) = v
            .voxels
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                (l.min(sign * p[depth]), h.max(sign * p[depth]))
            });
        let half = 0.5 * v.voxel_size * panel.scale();
        for &k in &order {
            let p = v.voxels[k];
            let t = if dhi > dlo {
                (sign * p[depth] - dlo) / (dhi - dlo)
            } else {
                1.0
            };
            let g = (150.0 + 80.0 * t) as u8;
            let q = panel.map([p[horiz], p[1]]);
            c.rect(
                q[0] - half,
                q[1] - half,
                q[0] + half,
                q[1] + half,
                Rgb([g, g, (g as f64 * 1.02).min(255.0) as u8]),
            );
        }
        let draw_tree =
            |c: &mut Canvas, t: &Tree, width: f64, col: Rgb<u8>, dots: Option<Rgb<u8>>| {
                for (k, p) in t.points.iter().enumerate() {
                    if let Some(par) = t.parents[k] {
                        let a = panel.map([p[horiz], p[1]]);
                        let b = panel.map([t.points[par][horiz], t.points[par][1]]);
                        c.line(a, b, width, col);
                    }
                }
                if let Some(d) = dots {
                    for p in t.points {
                        let a = panel.map([p[horiz], p[1]]);
                        c.disc(a[0], a[1], width + 1.5, d);
                    }
                }
            };
        if let Some(curve) = &v.curve {
            draw_tree(&mut c, curve, 2.0, CURVE, None);
        }
        draw_tree(&mut c, &v.posture, 3.0, BONE, Some(JOINT));
    }
    c.into_image()
}

/// Size of [`intrinsic_figure`].
pub const INTRINSIC_SIZE: (u32, u32) = (640, 640);

/// The volume in intrinsic (Isomap) space, its first two axes, each voxel
/// coloured by its concentric shell (`floor(S |y - m| / r_max)`), with the
/// shells' outlines and, when given, the principal curves (a tree in
/// intrinsic coordinates, black): the paper's figure 4.
pub fn intrinsic_figure(
    frame: usize,
    intrinsic: &[[f64; 3]],
    shells: usize,
    curves: Option<&Tree>,
) -> RgbImage {
    let (w, h) = INTRINSIC_SIZE;
    let mut c = Canvas::new(w, h);
    let shells = shells.max(1);
    c.text(
        16.0,
        12.0,
        &format!("FRAME {frame}: INTRINSIC SPACE, {shells} SHELLS AND CURVES"),
        2,
        INK,
    );
    let n = intrinsic.len().max(1) as f64;
    let m = [0, 1, 2].map(|a| intrinsic.iter().map(|p| p[a]).sum::<f64>() / n);
    let radius = |p: &[f64; 3]| {
        ((p[0] - m[0]).powi(2) + (p[1] - m[1]).powi(2) + (p[2] - m[2]).powi(2)).sqrt()
    };
    let r_max = intrinsic.iter().map(radius).fold(0.0, f64::max).max(1e-9);
    let px = [16.0, 48.0, w as f64 - 16.0, h as f64 - 16.0];
    let panel = Panel::new(
        px,
        [m[0] - r_max, m[1] - r_max],
        [m[0] + r_max, m[1] + r_max],
        true,
    );
    panel.frame(&mut c);
    // Shell outlines: the spheres' sections through the mean.
    for s in 1..=shells {
        let r = r_max * s as f64 / shells as f64;
        let steps = 180;
        for i in 0..steps {
            let (a0, a1) = (
                std::f64::consts::TAU * i as f64 / steps as f64,
                std::f64::consts::TAU * (i + 1) as f64 / steps as f64,
            );
            let p = panel.map([m[0] + r * a0.cos(), m[1] + r * a0.sin()]);
            let q = panel.map([m[0] + r * a1.cos(), m[1] + r * a1.sin()]);
            c.line(p, q, 1.0, GRID);
        }
    }
    let mut order: Vec<usize> = (0..intrinsic.len()).collect();
    order.sort_by(|&a, &b| intrinsic[a][2].total_cmp(&intrinsic[b][2]));
    for &k in &order {
        let p = intrinsic[k];
        let s = ((shells as f64 * radius(&p) / r_max).floor() as usize).min(shells - 1);
        let q = panel.map([p[0], p[1]]);
        c.disc(q[0], q[1], 1.6, PALETTE[s % PALETTE.len()]);
    }
    if let Some(t) = curves {
        for (k, p) in t.points.iter().enumerate() {
            if let Some(par) = t.parents[k] {
                let q = t.points[par];
                c.line(panel.map([p[0], p[1]]), panel.map([q[0], q[1]]), 2.0, INK);
            }
        }
    }
    c.into_image()
}

/// Size of [`joint_clustering_figure`].
pub const CLUSTERING_SIZE: (u32, u32) = (800, 360);

/// One branch of the common model: the per-frame cut positions along it
/// (fractions of its length) as a histogram with their kernel density
/// (orange), and the joints the normaliser kept (red lines): the paper's
/// figure 3.
pub fn joint_clustering_figure(
    model: &CommonModel,
    frames: &[FrameModel],
    track: usize,
    bandwidth: f64,
) -> RgbImage {
    let (w, h) = CLUSTERING_SIZE;
    let mut c = Canvas::new(w, h);
    let tr = &model.tracks[track];
    let seen: Vec<(usize, usize)> = (0..frames.len())
        .filter_map(|t| {
            model
                .branch_of
                .get(t)
                .and_then(|b| b.get(track).copied().flatten())
                .map(|b| (t, b))
        })
        .collect();
    let cuts = crate::sequence::normalise::track_cuts(&seen, frames, tr.is_leaf, tr.mean_length);
    c.text(
        16.0,
        12.0,
        &format!(
            "BRANCH {track}: {} CUTS IN {} FRAMES, {} JOINTS, {:.0} MM",
            cuts.len(),
            seen.len(),
            tr.joints.len(),
            tr.mean_length
        ),
        2,
        INK,
    );
    let px = [40.0, 48.0, w as f64 - 16.0, h as f64 - 40.0];
    let bins = 50;
    let mut hist = vec![0usize; bins];
    for &u in &cuts {
        hist[((u * bins as f64) as usize).min(bins - 1)] += 1;
    }
    let grid = 200;
    let dens: Vec<f64> = (0..=grid)
        .map(|i| {
            let x = i as f64 / grid as f64;
            cuts.iter()
                .map(|&s| (-0.5 * ((x - s) / bandwidth).powi(2)).exp())
                .sum()
        })
        .collect();
    let hmax = hist.iter().copied().max().unwrap_or(0).max(1) as f64;
    let dmax = dens.iter().copied().fold(0.0, f64::max).max(1e-9);
    let panel = Panel::new(px, [0.0, 0.0], [1.0, 1.05], false);
    panel.frame(&mut c);
    for (b, &n) in hist.iter().enumerate() {
        let a = panel.map([b as f64 / bins as f64, n as f64 / hmax]);
        let z = panel.map([(b + 1) as f64 / bins as f64, 0.0]);
        c.rect(a[0] + 1.0, a[1], z[0] - 1.0, z[1], Rgb([160, 185, 225]));
    }
    for i in 0..grid {
        let a = panel.map([i as f64 / grid as f64, dens[i] / dmax]);
        let b = panel.map([(i + 1) as f64 / grid as f64, dens[i + 1] / dmax]);
        c.line(a, b, 2.0, CURVE);
    }
    for &u in &tr.joints {
        c.line(panel.map([u, 0.0]), panel.map([u, 1.05]), 2.0, JOINT);
    }
    for k in 0..=4 {
        let u = k as f64 / 4.0;
        let p = panel.map([u, 0.0]);
        let label = format!("{u:.2}");
        c.text(
            p[0] - text_width(&label, 1) / 2.0,
            p[1] + 8.0,
            &label,
            1,
            INK,
        );
    }
    let label = if tr.is_leaf {
        "FRACTION OF THE BRANCH (0 AT ITS BASE, 1 AT THE LEAF)"
    } else {
        "FRACTION OF THE BRANCH (0 AT ITS BASE)"
    };
    c.text(px[0], h as f64 - 18.0, label, 1, INK);
    c.into_image()
}

/// Per-frame tracking figures for [`quality_figure`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitQuality {
    /// Robust fit cost per data point.
    pub cost: f64,
    /// Share of the model's inner samples that fall on occupied voxels.
    pub coverage: f64,
    /// The tracker restarted here.
    pub restarted: bool,
}

/// Size of [`quality_figure`].
pub const QUALITY_SIZE: (u32, u32) = (960, 320);

/// The sequence's per-frame quality: tracking coverage (blue) and fit cost
/// (orange, scaled to its maximum), frames interpolated or unsolved in
/// pass 3 (red ticks) and frames where the tracker kept the fit seeded
/// from the pass-3 pose (yellow ticks). The vertical axis runs 0 to 1.
pub fn quality_figure(quality: &[FrameQuality], fits: Option<&[FitQuality]>) -> RgbImage {
    let (w, h) = QUALITY_SIZE;
    let mut c = Canvas::new(w, h);
    let n = quality.len().max(1);
    let flagged = quality
        .iter()
        .filter(|q| q.unsolved || !q.missing_tracks.is_empty())
        .count();
    let restarts = fits.map_or(0, |f| f.iter().filter(|x| x.restarted).count());
    c.text(
        16.0,
        12.0,
        &format!("{n} FRAMES: COVERAGE (BLUE), FIT COST (ORANGE), {flagged} FLAGGED IN PASS 3 (RED), {restarts} RE-SEEDED FROM PASS 3 (YELLOW)"),
        1,
        INK,
    );
    let px = [40.0, 36.0, w as f64 - 16.0, h as f64 - 36.0];
    let panel = Panel::new(px, [0.0, 0.0], [(n - 1).max(1) as f64, 1.05], false);
    panel.frame(&mut c);
    for (t, q) in quality.iter().enumerate() {
        if q.unsolved || !q.missing_tracks.is_empty() {
            let a = panel.map([t as f64, 0.0]);
            c.rect(a[0] - 1.0, a[1] - 14.0, a[0] + 2.0, a[1], JOINT);
        }
    }
    if let Some(f) = fits {
        let cmax = f
            .iter()
            .map(|x| x.cost)
            .filter(|x| x.is_finite())
            .fold(0.0, f64::max)
            .max(1e-12);
        for t in 0..f.len() {
            if f[t].restarted {
                let a = panel.map([t as f64, 1.05]);
                c.rect(
                    a[0] - 1.0,
                    a[1],
                    a[0] + 2.0,
                    a[1] + 14.0,
                    Rgb([235, 190, 0]),
                );
            }
            if t + 1 < f.len() {
                let a = panel.map([t as f64, f[t].coverage]);
                let b = panel.map([(t + 1) as f64, f[t + 1].coverage]);
                c.line(a, b, 2.0, PALETTE[0]);
                let a = panel.map([t as f64, f[t].cost / cmax]);
                let b = panel.map([(t + 1) as f64, f[t + 1].cost / cmax]);
                c.line(a, b, 2.0, CURVE);
            }
        }
    }
    for (v, label) in [(0.0, "0"), (0.5, "0.5"), (1.0, "1")] {
        let p = panel.map([0.0, v]);
        c.text(p[0] - text_width(label, 1) - 6.0, p[1] - 3.0, label, 1, INK);
    }
    for k in 0..=4 {
        let t = (n - 1) * k / 4;
        let p = panel.map([t as f64, 0.0]);
        let label = t.to_string();
        c.text(
            p[0] - text_width(&label, 1) / 2.0,
            p[1] + 8.0,
            &label,
            1,
            INK,
        );
    }
    c.into_image()
}

/// The posture of frame `t` of `motion` as a tree (joints, then End Sites).
pub fn posture(motion: &Motion, t: usize) -> (Vec<[f64; 3]>, Vec<Option<usize>>) {
    let (pos, ends) = motion.world_positions(t);
    let mut points = pos.clone();
    let mut parents: Vec<Option<usize>> = motion.joints.iter().map(|j| j.parent).collect();
    for (j, e) in ends.iter().enumerate() {
        if let Some(e) = e {
            points.push(*e);
            parents.push(Some(j));
        }
    }
    (points, parents)
}

/// One written figure.
pub struct Figure {
    /// File name (PNG).
    pub file: String,
    /// What it shows.
    pub what: String,
    /// The picture.
    pub image: RgbImage,
}

/// Frames a sequence's figures show: the model's reference frame and the
/// solved frames nearest a third and two thirds of the sequence.
pub fn chosen_frames(
    results: &[Result<FrameSolution, SolveError>],
    reference: usize,
) -> Vec<usize> {
    let n = results.len();
    let mut out = vec![reference.min(n.saturating_sub(1))];
    for target in [n / 3, 2 * n / 3] {
        let best = (0..n)
            .filter(|&t| results[t].is_ok())
            .min_by_key(|&t| t.abs_diff(target));
        if let Some(t) = best {
            if !out.contains(&t) {
                out.push(t);
            }
        }
    }
    out.retain(|&t| results.get(t).is_some_and(|r| r.is_ok()));
    out
}

/// Every figure of a solved sequence: for the [`chosen_frames`] the volume
/// figure and the intrinsic-space figure, for every branch of the common
/// model its joint clustering, and the per-frame quality. `results` are in
/// the input world (`up`), `frame_models` in the Y-up output world;
/// `bandwidth` is the normaliser's.
pub fn sequence_figures(
    results: &[Result<FrameSolution, SolveError>],
    up: Up,
    out: &ModelAndMotion,
    frame_models: &[Option<FrameModel>],
    bandwidth: f64,
) -> Vec<Figure> {
    let mut figs = Vec::new();
    let y_up = |p: [f64; 3]| to_y_up(up, p);
    for t in chosen_frames(results, out.model.reference_frame) {
        let Ok(sol) = &results[t] else { continue };
        let voxels: Vec<[f64; 3]> = sol.volume.centres().into_iter().map(y_up).collect();
        let curve_points: Vec<[f64; 3]> = sol
            .skeleton
            .nodes
            .iter()
            .map(|n| y_up(n.position))
            .collect();
        let curve_parents: Vec<Option<usize>> =
            sol.skeleton.nodes.iter().map(|n| n.parent).collect();
        let (points, parents) = posture(&out.motion, t);
        let img = volume_figure(&FrameView {
            frame: t,
            voxels: &voxels,
            voxel_size: sol.volume.voxel_size(),
            curve: Some(Tree {
                points: &curve_points,
                parents: &curve_parents,
            }),
            posture: Tree {
                points: &points,
                parents: &parents,
            },
        });
        figs.push(Figure {
            file: format!("frame_{t:04}_volume.png"),
            what: format!("frame {t}: the volume from the front and the side, its skeleton curve and the posture"),
            image: img,
        });
        // The principal curves in intrinsic space: each skeleton-curve node
        // at the intrinsic coordinates of its nearest voxel.
        let centres = sol.volume.centres();
        let in_intrinsic: Vec<[f64; 3]> = sol
            .skeleton
            .nodes
            .iter()
            .map(|n| {
                let d2 = |c: &[f64; 3]| (0..3).map(|a| (c[a] - n.position[a]).powi(2)).sum::<f64>();
                (0..centres.len())
                    .min_by(|&a, &b| d2(&centres[a]).total_cmp(&d2(&centres[b])))
                    .map_or([0.0; 3], |k| sol.intrinsic[k])
            })
            .collect();
        let curves = Tree {
            points: &in_intrinsic,
            parents: &curve_parents,
        };
        figs.push(Figure {
            file: format!("frame_{t:04}_intrinsic.png"),
            what: format!(
                "frame {t}: the volume in intrinsic (Isomap) space, coloured by shell, with its principal curves"
            ),
            image: intrinsic_figure(t, &sol.intrinsic, sol.shells, Some(&curves)),
        });
    }
    let frames: Vec<FrameModel> = frame_models
        .iter()
        .map(|m| m.clone().unwrap_or_default())
        .collect();
    for k in 0..out.model.tracks.len() {
        figs.push(Figure {
            file: format!("branch_{k}_joints.png"),
            what: format!(
                "branch {k}: per-frame cuts along the branch, their density and the joints kept"
            ),
            image: joint_clustering_figure(&out.model, &frames, k, bandwidth),
        });
    }
    let fits: Option<Vec<FitQuality>> = out.tracked.as_ref().map(|tr| {
        tr.fits
            .iter()
            .map(|f| FitQuality {
                cost: f.cost,
                coverage: f.coverage,
                restarted: f.restarted,
            })
            .collect()
    });
    figs.push(Figure {
        file: "quality.png".into(),
        what: "per-frame tracking coverage and fit cost, flagged frames and restarts".into(),
        image: quality_figure(&out.motion.quality, fits.as_deref()),
    });
    figs
}

/// Writes `figures` as PNGs into `dir` and returns their index (file,
/// width, height, what) as JSON.
pub fn write_figures(
    dir: &std::path::Path,
    figures: &[Figure],
) -> Result<serde_json::Value, String> {
    let mut index = Vec::new();
    for f in figures {
        let path = dir.join(&f.file);
        f.image
            .save_with_format(&path, image::ImageFormat::Png)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        index.push(serde_json::json!({
            "file": f.file, "width": f.image.width(), "height": f.image.height(), "what": f.what,
        }));
    }
    Ok(serde_json::Value::Array(index))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_and_lines_land_where_asked() {
        let mut c = Canvas::new(40, 20);
        c.text(1.0, 1.0, "I", 1, INK);
        let img = c.into_image();
        // 'I' is 0x0E on its first row: columns 1..=3 of the glyph.
        assert_eq!(img.get_pixel(2, 1), &INK);
        assert_eq!(img.get_pixel(1, 1), &BG);
        let mut c = Canvas::new(10, 10);
        c.line([0.0, 5.0], [9.0, 5.0], 1.0, BONE);
        let img = c.into_image();
        assert!((0..10).all(|x| img.get_pixel(x, 5) == &BONE));
        assert_eq!(img.get_pixel(5, 4), &BG);
    }

    #[test]
    fn equal_panels_keep_the_aspect_ratio() {
        let p = Panel::new([0.0, 0.0, 200.0, 100.0], [0.0, 0.0], [1.0, 1.0], true);
        let a = p.map([0.0, 0.0]);
        let b = p.map([1.0, 1.0]);
        assert!(
            ((b[0] - a[0]) - (a[1] - b[1])).abs() < 1e-9,
            "one unit is as wide as tall"
        );
        assert!((0.5 * (a[0] + b[0]) - 100.0).abs() < 1e-9, "centred");
    }

    #[test]
    fn shells_colour_the_intrinsic_figure() {
        // A line of points: the outer shell's colour appears at its ends.
        let pts: Vec<[f64; 3]> = (0..101).map(|i| [i as f64 - 50.0, 0.0, 0.0]).collect();
        let img = intrinsic_figure(0, &pts, 3, None);
        assert_eq!(img.dimensions(), INTRINSIC_SIZE);
        let colours: std::collections::HashSet<[u8; 3]> = img.pixels().map(|p| p.0).collect();
        for (s, colour) in PALETTE.iter().take(3).enumerate() {
            assert!(colours.contains(&colour.0), "shell {s} drawn");
        }
        assert!(!colours.contains(&PALETTE[3].0), "no fourth shell");
    }
}
