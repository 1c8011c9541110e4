//! The neighbourhood graph over the occupied voxels of a volume.
//!
//! Two occupied voxels are adjacent when their lattice offset is in the
//! chosen stencil: 6-connectivity (faces, offset length 1), 18 (faces and
//! edges, up to sqrt 2) or 26 (faces, edges and corners, up to sqrt 3). The
//! edge length is the Euclidean distance between the voxel centres,
//! `voxel_size * sqrt(class)` with `class = |offset|^2` in {1, 2, 3}; the
//! graph stores `class` so shortest-path code can use three exact weights.
//!
//! The paper's epsilon-ball neighbourhood of radius about sqrt(2) voxels is
//! 18-connectivity. `Nearest(k)` is Isomap's other neighbourhood: each voxel
//! is joined to its `k` nearest occupied voxels within sqrt(15) voxel sizes
//! (all voxels tied at the k-th distance included, so the result does not
//! depend on scan order), and the relation is made symmetric.
//!
//! Storage is compressed sparse rows: the neighbours of voxel `u` are
//! `targets[offsets[u]..offsets[u + 1]]`.

use crate::volume::PointVolume;
use std::collections::HashMap;

/// Which lattice offsets count as neighbours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Connectivity {
    /// Face neighbours only (6).
    Six,
    /// Face and edge neighbours (18): the epsilon ball of radius sqrt(2) voxels.
    Eighteen,
    /// Face, edge and corner neighbours (26).
    TwentySix,
    /// The `k` nearest occupied voxels (ties included) within sqrt(15)
    /// voxel sizes, symmetrised; `k` in 1..=64.
    Nearest(u8),
}

impl Connectivity {
    /// Largest squared offset length admitted.
    pub fn max_class(self) -> i32 {
        match self {
            Connectivity::Six => 1,
            Connectivity::Eighteen => 2,
            Connectivity::TwentySix => 3,
            Connectivity::Nearest(_) => MAX_EDGE_CLASS as i32,
        }
    }

    /// The lattice offsets that may be neighbours, with their squared
    /// length, nearest first.
    pub fn stencil(self) -> Vec<([i32; 3], u8)> {
        let r = (self.max_class() as f64).sqrt().floor() as i32;
        let mut out = Vec::new();
        for dz in -r..=r {
            for dy in -r..=r {
                for dx in -r..=r {
                    let c = dx * dx + dy * dy + dz * dz;
                    if c > 0 && c <= self.max_class() {
                        out.push(([dx, dy, dz], c as u8));
                    }
                }
            }
        }
        out.sort_by_key(|o| o.1);
        out
    }

    /// Parses `6`, `18` or `26`, or `knn:K` (`K` nearest voxels, 1..=64).
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim() {
            "6" => Some(Self::Six),
            "18" => Some(Self::Eighteen),
            "26" => Some(Self::TwentySix),
            other => {
                let k: u8 = other.strip_prefix("knn:")?.trim().parse().ok()?;
                (1..=64).contains(&k).then_some(Self::Nearest(k))
            }
        }
    }
}

impl std::str::FromStr for Connectivity {
    type Err = String;
    /// As [`Connectivity::parse`].
    fn from_str(s: &str) -> Result<Self, String> {
        Connectivity::parse(s)
            .ok_or_else(|| format!("'{}' is not 6, 18, 26 or knn:K (K in 1..=64)", s.trim()))
    }
}

impl std::fmt::Display for Connectivity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Connectivity::Six => f.write_str("6"),
            Connectivity::Eighteen => f.write_str("18"),
            Connectivity::TwentySix => f.write_str("26"),
            Connectivity::Nearest(k) => write!(f, "knn:{k}"),
        }
    }
}

/// Lookup from lattice index to voxel number: a dense array over the bounding
/// box when it is small enough, a hash map otherwise.
pub(crate) enum VoxelLookup {
    Dense {
        lo: [i32; 3],
        dims: [usize; 3],
        slots: Vec<u32>,
    },
    Sparse(HashMap<[i32; 3], u32>),
}

/// Bounding boxes above this many cells use the hash map.
const DENSE_LOOKUP_LIMIT: usize = 64 << 20;

impl VoxelLookup {
    pub(crate) fn new(volume: &PointVolume) -> Self {
        let Some((lo, hi)) = volume.index_bounds() else {
            return VoxelLookup::Sparse(HashMap::new());
        };
        // Pad by one on every side so stencil look-ups need no bounds test.
        let lo = [lo[0] - 1, lo[1] - 1, lo[2] - 1];
        let dims: [usize; 3] = std::array::from_fn(|a| (hi[a] as i64 - lo[a] as i64 + 2) as usize);
        let cells = dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
        match cells {
            Some(cells) if cells <= DENSE_LOOKUP_LIMIT => {
                let mut slots = vec![u32::MAX; cells];
                for (n, v) in volume.voxels().iter().enumerate() {
                    let l = Self::dense_index(lo, dims, *v);
                    slots[l] = n as u32;
                }
                VoxelLookup::Dense { lo, dims, slots }
            }
            _ => VoxelLookup::Sparse(
                volume
                    .voxels()
                    .iter()
                    .enumerate()
                    .map(|(n, v)| (*v, n as u32))
                    .collect(),
            ),
        }
    }

    #[inline]
    fn dense_index(lo: [i32; 3], dims: [usize; 3], v: [i32; 3]) -> usize {
        let x = (v[0] - lo[0]) as usize;
        let y = (v[1] - lo[1]) as usize;
        let z = (v[2] - lo[2]) as usize;
        x + dims[0] * (y + dims[1] * z)
    }

    /// Voxel number at lattice index `v`, if occupied.
    #[inline]
    pub(crate) fn get(&self, v: [i32; 3]) -> Option<u32> {
        match self {
            VoxelLookup::Dense { lo, dims, slots } => {
                for a in 0..3 {
                    if v[a] < lo[a] || (v[a] - lo[a]) as usize >= dims[a] {
                        return None;
                    }
                }
                let s = slots[Self::dense_index(*lo, *dims, v)];
                (s != u32::MAX).then_some(s)
            }
            VoxelLookup::Sparse(map) => map.get(&v).copied(),
        }
    }
}

/// The neighbourhood graph of a volume (compressed sparse rows).
#[derive(Debug, Clone)]
pub struct VoxelGraph {
    connectivity: Connectivity,
    voxel_size: f64,
    offsets: Vec<u32>,
    targets: Vec<u32>,
    classes: Vec<u8>,
    /// `target | class << 28` per edge: one load per edge in the sweeps.
    packed: Vec<u32>,
    /// Largest edge class present (3 for plain stencils, up to
    /// [`MAX_EDGE_CLASS`] with bridges).
    max_class: u8,
}

/// Bits of a packed edge holding the target.
pub const PACKED_TARGET_BITS: u32 = 28;

/// Largest edge class (squared lattice length) a graph can hold: the four
/// bits above the packed target, i.e. bridges up to sqrt(15) = 3.87 voxels.
pub const MAX_EDGE_CLASS: u8 = 15;

impl VoxelGraph {
    /// Builds the graph of `volume` under `connectivity`.
    ///
    /// Complexity: O(N * s) for N voxels and a stencil of s offsets.
    pub fn new(volume: &PointVolume, connectivity: Connectivity) -> Self {
        if let Connectivity::Nearest(k) = connectivity {
            return Self::nearest(volume, k);
        }
        let lookup = VoxelLookup::new(volume);
        let stencil = connectivity.stencil();
        let n = volume.len();
        let mut offsets = Vec::with_capacity(n + 1);
        let mut targets = Vec::with_capacity(n * stencil.len() / 2);
        let mut classes = Vec::with_capacity(n * stencil.len() / 2);
        offsets.push(0u32);
        match &lookup {
            VoxelLookup::Dense { lo, dims, slots } => {
                // The dense box is padded by one cell, so every stencil
                // offset of an occupied voxel stays inside it: precompute
                // the offsets as linear steps.
                let steps: Vec<(isize, u8)> = stencil
                    .iter()
                    .map(|(d, c)| {
                        let l = d[0] as isize
                            + dims[0] as isize * (d[1] as isize + dims[1] as isize * d[2] as isize);
                        (l, *c)
                    })
                    .collect();
                for v in volume.voxels() {
                    let base = VoxelLookup::dense_index(*lo, *dims, *v) as isize;
                    for &(step, c) in &steps {
                        let t = slots[(base + step) as usize];
                        if t != u32::MAX {
                            targets.push(t);
                            classes.push(c);
                        }
                    }
                    offsets.push(targets.len() as u32);
                }
            }
            VoxelLookup::Sparse(_) => {
                for v in volume.voxels() {
                    for (d, c) in &stencil {
                        if let Some(t) = lookup.get([v[0] + d[0], v[1] + d[1], v[2] + d[2]]) {
                            targets.push(t);
                            classes.push(*c);
                        }
                    }
                    offsets.push(targets.len() as u32);
                }
            }
        }
        Self::from_parts(connectivity, volume.voxel_size(), offsets, targets, classes)
    }

    /// The symmetrised `k`-nearest-voxel graph (see [`Connectivity::Nearest`]).
    fn nearest(volume: &PointVolume, k: u8) -> Self {
        let lookup = VoxelLookup::new(volume);
        let stencil = Connectivity::Nearest(k).stencil();
        let n = volume.len();
        let mut rows: Vec<Vec<(u32, u8)>> = vec![Vec::new(); n];
        for (u, v) in volume.voxels().iter().enumerate() {
            let mut found = 0usize;
            let mut last = 0u8;
            for (d, c) in &stencil {
                if found >= k as usize && *c > last {
                    break;
                }
                if let Some(t) = lookup.get([v[0] + d[0], v[1] + d[1], v[2] + d[2]]) {
                    rows[u].push((t, *c));
                    found += 1;
                    last = *c;
                }
            }
        }
        // Symmetrise: t is u's neighbour or u is t's.
        let own: Vec<usize> = rows.iter().map(Vec::len).collect();
        for u in 0..n {
            for i in 0..own[u] {
                let (t, c) = rows[u][i];
                rows[t as usize].push((u as u32, c));
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        let mut targets = Vec::new();
        let mut classes = Vec::new();
        offsets.push(0u32);
        for row in &mut rows {
            row.sort_unstable();
            row.dedup();
            for &(t, c) in row.iter() {
                targets.push(t);
                classes.push(c);
            }
            offsets.push(targets.len() as u32);
        }
        Self::from_parts(
            Connectivity::Nearest(k),
            volume.voxel_size(),
            offsets,
            targets,
            classes,
        )
    }

    fn from_parts(
        connectivity: Connectivity,
        voxel_size: f64,
        offsets: Vec<u32>,
        targets: Vec<u32>,
        classes: Vec<u8>,
    ) -> Self {
        assert!(
            offsets.len() < (1 << PACKED_TARGET_BITS),
            "volume too large for packed edges"
        );
        let packed = targets
            .iter()
            .zip(&classes)
            .map(|(&t, &c)| t | (c as u32) << PACKED_TARGET_BITS)
            .collect();
        let max_class = classes.iter().copied().max().unwrap_or(1);
        Self {
            connectivity,
            voxel_size,
            offsets,
            targets,
            classes,
            packed,
            max_class,
        }
    }

    /// Edges packed as `target | class << 28`, indexed like the CSR targets.
    pub fn packed_edges(&self) -> &[u32] {
        &self.packed
    }

    /// Largest squared lattice length of any edge.
    pub fn max_class(&self) -> u8 {
        self.max_class
    }

    /// A copy of the graph with extra undirected edges `(u, v, class)`
    /// (class = squared lattice length, at most [`MAX_EDGE_CLASS`]).
    pub fn with_extra_edges(&self, extra: &[(u32, u32, u8)]) -> Self {
        let n = self.len();
        let mut add: Vec<Vec<(u32, u8)>> = vec![Vec::new(); n];
        for &(u, v, c) in extra {
            assert!(
                (1..=MAX_EDGE_CLASS).contains(&c),
                "edge class must be 1..={MAX_EDGE_CLASS}"
            );
            add[u as usize].push((v, c));
            add[v as usize].push((u, c));
        }
        let mut offsets = Vec::with_capacity(n + 1);
        let mut targets = Vec::with_capacity(self.targets.len() + 2 * extra.len());
        let mut classes = Vec::with_capacity(targets.capacity());
        offsets.push(0u32);
        for (u, extra_u) in add.iter().enumerate() {
            for (t, c) in self.neighbours(u) {
                targets.push(t as u32);
                classes.push(c);
            }
            for &(t, c) in extra_u {
                targets.push(t);
                classes.push(c);
            }
            offsets.push(targets.len() as u32);
        }
        Self::from_parts(
            self.connectivity,
            self.voxel_size,
            offsets,
            targets,
            classes,
        )
    }

    /// Number of vertices (voxels).
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// True when the graph has no vertex.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of directed edges (each undirected edge counts twice).
    pub fn directed_edge_count(&self) -> usize {
        self.targets.len()
    }

    /// The stencil this graph was built with.
    pub fn connectivity(&self) -> Connectivity {
        self.connectivity
    }

    /// Voxel edge length of the underlying volume (mm).
    pub fn voxel_size(&self) -> f64 {
        self.voxel_size
    }

    /// Neighbours of `u` with the squared lattice length of each edge.
    #[inline]
    pub fn neighbours(&self, u: usize) -> impl Iterator<Item = (usize, u8)> + '_ {
        let (a, b) = (self.offsets[u] as usize, self.offsets[u + 1] as usize);
        self.targets[a..b]
            .iter()
            .zip(&self.classes[a..b])
            .map(|(&t, &c)| (t as usize, c))
    }

    /// Raw CSR arrays `(offsets, targets, classes)`.
    pub fn csr(&self) -> (&[u32], &[u32], &[u8]) {
        (&self.offsets, &self.targets, &self.classes)
    }

    /// Length (mm) of an edge of squared lattice length `class`.
    pub fn edge_length(&self, class: u8) -> f64 {
        self.voxel_size * (class as f64).sqrt()
    }

    /// Connected components: a label per voxel (0-based, ordered by first
    /// voxel) and the size of each component.
    ///
    /// Complexity: O(N + E).
    pub fn components(&self) -> (Vec<u32>, Vec<usize>) {
        let n = self.len();
        let mut label = vec![u32::MAX; n];
        let mut sizes = Vec::new();
        let mut stack = Vec::new();
        for s in 0..n {
            if label[s] != u32::MAX {
                continue;
            }
            let id = sizes.len() as u32;
            label[s] = id;
            stack.push(s);
            let mut size = 0usize;
            while let Some(u) = stack.pop() {
                size += 1;
                for (t, _) in self.neighbours(u) {
                    if label[t] == u32::MAX {
                        label[t] = id;
                        stack.push(t);
                    }
                }
            }
            sizes.push(size);
        }
        (label, sizes)
    }
}

/// Bridging edges that reattach pieces cut off the main body by small gaps.
///
/// Given the graph's [`VoxelGraph::components`], the main (largest)
/// component grows by attaching every other component with a voxel whose
/// lattice offset to an attached voxel has squared length at most
/// `max_gap_class` (e.g. 8: gaps of up to two empty voxels between
/// centres 2.83 voxel sizes apart); the shortest such pair becomes an edge.
/// *Limb pieces* — components of at least `limb.min_voxels` voxels whose
/// spread along their principal axis is at least [`LIMB_ELONGATION`] times
/// the spread across it — also attach across gaps up to `limb.max_gap_class`,
/// but only to a body voxel that lies along that axis as seen from the
/// piece's centroid (within 30 degrees), as a hole
/// through a limb leaves them: an elongated piece pointing at its stump.
/// Round ghost blobs get no such allowance. Repeats while pieces attach, so
/// chains of pieces reattach too. Returns `(u, v, class)` edges.
///
/// Carving drops voxels (missing silhouette pixels), which can cut a thin
/// limb off the body; ghost blobs lie further away and stay separate.
pub fn gap_bridges(
    volume: &PointVolume,
    graph: &VoxelGraph,
    components: &(Vec<u32>, Vec<usize>),
    max_gap_class: u8,
    limb: LimbBridge,
) -> Vec<(u32, u32, u8)> {
    let (labels, sizes) = components;
    let stencil_class = graph.connectivity().max_class();
    let limb_class = if limb.max_gap_class > max_gap_class {
        limb.max_gap_class.min(MAX_EDGE_CLASS)
    } else {
        0
    };
    let reach = max_gap_class.min(MAX_EDGE_CLASS).max(limb_class);
    if sizes.len() < 2 || reach as i32 <= stencil_class {
        return Vec::new();
    }
    let main = sizes
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
        .unwrap()
        .0 as u32;
    // Principal axis of each candidate limb piece.
    let axes: Vec<Option<([f64; 3], [f64; 3])>> = if limb_class > 0 {
        limb_axes(volume, labels, sizes, limb.min_voxels)
    } else {
        vec![None; sizes.len()]
    };
    let lookup = VoxelLookup::new(volume);
    let r = (reach as f64).sqrt().floor() as i32;
    let mut offsets = Vec::new();
    for dz in -r..=r {
        for dy in -r..=r {
            for dx in -r..=r {
                let c = dx * dx + dy * dy + dz * dz;
                if c > stencil_class && c <= reach as i32 {
                    offsets.push(([dx, dy, dz], c as u8));
                }
            }
        }
    }
    // cos 30 degrees, squared.
    const ALIGN_COS2: f64 = 0.75;
    let allowed = |comp: usize, target: [i32; 3], c: u8| -> bool {
        if c <= max_gap_class {
            return true;
        }
        match axes[comp] {
            Some((m, a)) if c <= limb_class => {
                let d = [0, 1, 2].map(|k| target[k] as f64 - m[k]);
                let dot = a[0] * d[0] + a[1] * d[1] + a[2] * d[2];
                dot * dot >= ALIGN_COS2 * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            }
            _ => false,
        }
    };
    let mut attached = vec![false; sizes.len()];
    attached[main as usize] = true;
    let mut bridges = Vec::new();
    loop {
        // Best bridge per unattached component: (class, u, v).
        let mut best: Vec<Option<(u8, u32, u32)>> = vec![None; sizes.len()];
        for (u, v) in volume.voxels().iter().enumerate() {
            let lu = labels[u] as usize;
            if attached[lu] {
                continue;
            }
            for (d, c) in &offsets {
                if best[lu].is_some_and(|b| *c >= b.0) {
                    continue;
                }
                let target = [v[0] + d[0], v[1] + d[1], v[2] + d[2]];
                if let Some(t) = lookup.get(target) {
                    if attached[labels[t as usize] as usize] && allowed(lu, target, *c) {
                        best[lu] = Some((*c, u as u32, t));
                    }
                }
            }
        }
        let mut any = false;
        for (comp, b) in best.into_iter().enumerate() {
            if let Some((c, u, v)) = b {
                bridges.push((u, v, c));
                attached[comp] = true;
                any = true;
            }
        }
        if !any {
            break;
        }
    }
    bridges
}

/// Elongation (principal spread over the second) a piece needs to bridge
/// as a limb piece.
pub const LIMB_ELONGATION: f64 = 2.0;

/// The longer bridges allowed to elongated limb pieces (see [`gap_bridges`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimbBridge {
    /// Largest squared lattice length of a limb bridge (at most
    /// [`MAX_EDGE_CLASS`]); not above the plain gap class disables it.
    pub max_gap_class: u8,
    /// Fewest voxels of a limb piece.
    pub min_voxels: usize,
}

impl LimbBridge {
    /// No limb bridges.
    pub const NONE: LimbBridge = LimbBridge {
        max_gap_class: 0,
        min_voxels: usize::MAX,
    };
}

/// Centroid and unit principal axis of every component of at least
/// `min_voxels` voxels that is elongated by [`LIMB_ELONGATION`] (square root
/// of the ratio of the two largest eigenvalues of its covariance), else
/// `None`.
fn limb_axes(
    volume: &PointVolume,
    labels: &[u32],
    sizes: &[usize],
    min_voxels: usize,
) -> Vec<Option<([f64; 3], [f64; 3])>> {
    let k = sizes.len();
    let mut sum = vec![[0.0f64; 3]; k];
    let mut sq = vec![[0.0f64; 6]; k];
    for (v, &l) in volume.voxels().iter().zip(labels) {
        let l = l as usize;
        if sizes[l] < min_voxels {
            continue;
        }
        let p = [v[0] as f64, v[1] as f64, v[2] as f64];
        for a in 0..3 {
            sum[l][a] += p[a];
        }
        let q = &mut sq[l];
        q[0] += p[0] * p[0];
        q[1] += p[1] * p[1];
        q[2] += p[2] * p[2];
        q[3] += p[0] * p[1];
        q[4] += p[0] * p[2];
        q[5] += p[1] * p[2];
    }
    (0..k)
        .map(|l| {
            if sizes[l] < min_voxels {
                return None;
            }
            let n = sizes[l] as f64;
            let m = sum[l].map(|x| x / n);
            let q = sq[l];
            let c = nalgebra::Matrix3::new(
                q[0] / n - m[0] * m[0],
                q[3] / n - m[0] * m[1],
                q[4] / n - m[0] * m[2],
                q[3] / n - m[0] * m[1],
                q[1] / n - m[1] * m[1],
                q[5] / n - m[1] * m[2],
                q[4] / n - m[0] * m[2],
                q[5] / n - m[1] * m[2],
                q[2] / n - m[2] * m[2],
            );
            let e = c.symmetric_eigen();
            let mut order = [0usize, 1, 2];
            order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
            let (l0, l1) = (e.eigenvalues[order[0]], e.eigenvalues[order[1]].max(0.0));
            if l0.is_nan() || l0 <= 0.0 || l0 < LIMB_ELONGATION * LIMB_ELONGATION * l1 {
                return None;
            }
            let a = e.eigenvectors.column(order[0]);
            Some((m, [a[0], a[1], a[2]]))
        })
        .collect()
}

/// The largest connected component of `volume` under `connectivity` and the
/// number of voxels left out (in other components). Ties go to the component
/// whose first voxel comes first.
pub fn largest_component(volume: &PointVolume, connectivity: Connectivity) -> (PointVolume, usize) {
    if volume.is_empty() {
        return (volume.clone(), 0);
    }
    let graph = VoxelGraph::new(volume, connectivity);
    let (label, sizes) = graph.components();
    let best = sizes
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
        .map(|(i, _)| i as u32)
        .unwrap_or(0);
    let keep: Vec<bool> = label.iter().map(|&l| l == best).collect();
    let kept = volume.select(&keep);
    let dropped = volume.len() - kept.len();
    (kept, dropped)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(n: i32) -> PointVolume {
        let mut v = Vec::new();
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    v.push([x, y, z]);
                }
            }
        }
        PointVolume::from_indices([0.0; 3], 10.0, v).unwrap()
    }

    #[test]
    fn stencil_sizes() {
        assert_eq!(Connectivity::Six.stencil().len(), 6);
        assert_eq!(Connectivity::Eighteen.stencil().len(), 18);
        assert_eq!(Connectivity::TwentySix.stencil().len(), 26);
    }

    #[test]
    fn cube_edge_counts_are_exact() {
        // In an n^3 cube: face edges 3 n^2 (n-1); edge-diagonals 6 n (n-1)^2;
        // body diagonals 4 (n-1)^3. Each counted twice as directed edges.
        let n = 4usize;
        let face = 3 * n * n * (n - 1);
        let diag = 6 * n * (n - 1) * (n - 1);
        let body = 4 * (n - 1).pow(3);
        let v = cube(n as i32);
        assert_eq!(
            VoxelGraph::new(&v, Connectivity::Six).directed_edge_count(),
            2 * face
        );
        assert_eq!(
            VoxelGraph::new(&v, Connectivity::Eighteen).directed_edge_count(),
            2 * (face + diag)
        );
        let g = VoxelGraph::new(&v, Connectivity::TwentySix);
        assert_eq!(g.directed_edge_count(), 2 * (face + diag + body));
        // Edge lengths are Euclidean.
        assert!((g.edge_length(3) - 10.0 * 3f64.sqrt()).abs() < 1e-12);
        // Symmetric adjacency.
        for u in 0..g.len() {
            for (t, c) in g.neighbours(u) {
                assert!(g.neighbours(t).any(|(b, cb)| b == u && cb == c));
            }
        }
    }

    #[test]
    fn components_depend_on_connectivity() {
        // Two voxels touching only at a corner, plus a separate bar of three.
        let v = PointVolume::from_indices(
            [0.0; 3],
            1.0,
            vec![[0, 0, 0], [1, 1, 1], [5, 0, 0], [6, 0, 0], [7, 0, 0]],
        )
        .unwrap();
        let (_, s6) = VoxelGraph::new(&v, Connectivity::Six).components();
        let (_, s26) = VoxelGraph::new(&v, Connectivity::TwentySix).components();
        assert_eq!(s6.len(), 3);
        assert_eq!(s26.len(), 2);
        let (big, dropped) = largest_component(&v, Connectivity::TwentySix);
        assert_eq!(big.len(), 3);
        assert_eq!(dropped, 2);
        assert!(big.find([6, 0, 0]).is_some());
    }

    #[test]
    fn gap_bridges_reattach_near_pieces_only() {
        // A bar, a piece one empty voxel away, and a ghost four voxels away.
        let mut v: Vec<[i32; 3]> = (0..10).map(|x| [x, 0, 0]).collect();
        v.extend((11..15).map(|x| [x, 0, 0]));
        v.extend((19..21).map(|x| [x, 0, 0]));
        let vol = PointVolume::from_indices([0.0; 3], 1.0, v).unwrap();
        let g = VoxelGraph::new(&vol, Connectivity::Eighteen);
        let b = gap_bridges(&vol, &g, &g.components(), 4, LimbBridge::NONE);
        assert_eq!(b.len(), 1);
        assert_eq!(b[0].2, 4);
        let g2 = g.with_extra_edges(&b);
        let (_, sizes) = g2.components();
        assert_eq!(sizes.len(), 2, "piece attached, ghost not");
        assert_eq!(g2.max_class(), 4);
        let d = crate::geodesic::geodesic_distances(&g2, 0);
        assert!((d[13] - 14.0).abs() < 1e-5, "{}", d[13]);
    }

    #[test]
    fn limb_bridges_reattach_elongated_pieces_along_their_axis_only() {
        // A thick bar along x (body), then three pieces 3 voxels beyond it:
        // a rod continuing the bar (a limb cut by a hole), a round blob
        // (ghost) and a rod lying across the bar's direction.
        let rod = |x0: i32, y0: i32, along_x: bool, len: i32| -> Vec<[i32; 3]> {
            let mut v = Vec::new();
            for t in 0..len {
                for a in -1..=1 {
                    for b in -1..=1 {
                        v.push(if along_x {
                            [x0 + t, y0 + a, b]
                        } else {
                            [x0 + a, y0 + t, b]
                        });
                    }
                }
            }
            v
        };
        let body = rod(-10, 0, true, 20); // x -10..=9, the largest piece
        let cases: [(&str, Vec<[i32; 3]>, bool); 3] = [
            ("limb along the axis", rod(12, 0, true, 10), true),
            (
                "round ghost",
                {
                    let mut g = Vec::new();
                    for x in -1..=1 {
                        for y in -1..=1 {
                            for z in -1..=1 {
                                g.push([13 + x, y, z]);
                            }
                        }
                    }
                    g
                },
                false,
            ),
            ("rod lying across", rod(13, -5, false, 10), false),
        ];
        let limb_rule = LimbBridge {
            max_gap_class: 15,
            min_voxels: 6,
        };
        for (what, piece, attaches) in cases {
            let mut v = body.clone();
            v.extend(piece);
            let vol = PointVolume::from_indices([0.0; 3], 1.0, v).unwrap();
            let g = VoxelGraph::new(&vol, Connectivity::Eighteen);
            let comps = g.components();
            assert_eq!(comps.1.len(), 2, "{what}: two pieces");
            assert!(
                gap_bridges(&vol, &g, &comps, 8, LimbBridge::NONE).is_empty(),
                "{what}: beyond the plain gap"
            );
            let b = gap_bridges(&vol, &g, &comps, 8, limb_rule);
            assert_eq!(!b.is_empty(), attaches, "{what}: {b:?}");
            if attaches {
                assert_eq!(b[0].2, 9, "{what}: the shortest bridge, 3 voxels");
                let g2 = g.with_extra_edges(&b);
                assert_eq!(g2.components().1.len(), 1);
                assert_eq!(g2.max_class(), 9);
            }
        }
    }

    #[test]
    fn nearest_neighbour_graphs_take_ties_and_are_symmetric() {
        // Interior voxel of a 3x3x3 cube: k = 1 ties six face neighbours.
        let g = VoxelGraph::new(&cube(3), Connectivity::Nearest(1));
        let centre = 13;
        let mut n: Vec<(usize, u8)> = g.neighbours(centre).collect();
        n.sort();
        assert_eq!(n.len(), 6);
        assert!(n.iter().all(|&(_, c)| c == 1));
        // k = 7 reaches the centre's 12 edge neighbours (class 2, tied):
        // 18 of its own; each corner's 7th nearest is the centre (3 faces,
        // 3 edges, then the class-3 diagonal), so symmetry adds 8 more.
        let g = VoxelGraph::new(&cube(3), Connectivity::Nearest(7));
        assert_eq!(g.neighbours(centre).count(), 26);
        assert_eq!(g.neighbours(0).count(), 7, "a corner: its own 7");
        // Symmetric: every edge appears both ways with one class.
        for u in 0..g.len() {
            for (t, c) in g.neighbours(u) {
                assert!(g.neighbours(t).any(|(b, cb)| b == u && cb == c));
            }
        }
        // Far pieces: two voxels 3 apart join (class 9), 4 apart do not.
        let v = PointVolume::from_indices([0.0; 3], 1.0, vec![[0, 0, 0], [3, 0, 0], [7, 0, 0]])
            .unwrap();
        let g = VoxelGraph::new(&v, Connectivity::Nearest(1));
        assert_eq!(g.neighbours(0).collect::<Vec<_>>(), vec![(1, 9)]);
        assert_eq!(
            g.neighbours(2).count(),
            0,
            "sqrt 16 is beyond the search radius"
        );
        assert_eq!(g.max_class(), 9);
        assert_eq!(Connectivity::parse("knn:8"), Some(Connectivity::Nearest(8)));
        assert_eq!(Connectivity::parse("18"), Some(Connectivity::Eighteen));
        assert_eq!(Connectivity::parse("knn:0"), None);
        assert_eq!(Connectivity::parse("knn:x"), None);
        assert_eq!(Connectivity::parse("12"), None);
    }

    #[test]
    fn sparse_lookup_matches_dense() {
        // Two voxels far apart force the hash-map lookup.
        let v = PointVolume::from_indices(
            [0.0; 3],
            1.0,
            vec![[0, 0, 0], [1, 0, 0], [100000, 100000, 100000]],
        )
        .unwrap();
        let lk = VoxelLookup::new(&v);
        assert!(matches!(lk, VoxelLookup::Sparse(_)));
        let g = VoxelGraph::new(&v, Connectivity::Six);
        assert_eq!(g.directed_edge_count(), 2);
        assert_eq!(lk.get([100000, 100000, 100000]), Some(2));
    }
}
