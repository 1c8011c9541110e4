//! Concentric spherical shells in intrinsic space, clustering inside each
//! shell, and the tree of clusters (paper section 3, figure 4).
//!
//! Voxel `i` with intrinsic coordinates `y_i` lies in shell
//! `floor(S * |y_i - m| / r_max)` (clamped to `S - 1`), where `m` is the
//! intrinsic mean, `r_max` the largest radius and `S` the shell count. Each
//! shell's voxels are clustered, either as connected components of the
//! voxel graph restricted to the shell (default: no threshold needed), or by
//! sweep-and-prune (Cohen et al., I-COLLIDE): sort along an axis, split where
//! consecutive coordinates are further apart than the separating distance,
//! and repeat on the other axes until no group splits.
//!
//! Clusters are linked into a tree by contact: two clusters touch when an
//! edge of the voxel graph joins them. A cluster's parent is the touching
//! cluster of the *nearest* inner shell, the one with most contacts among
//! those (taking the lowest touching shell instead splits one limb into two
//! interleaved chains). A cluster with no inner contact above the innermost
//! shell is a local minimum of the radius (jagged shell boundaries); it is
//! merged into the cluster it touches most.

use crate::graph::VoxelGraph;

/// How voxels of one shell are grouped into clusters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum ClusterMethod {
    /// Connected components of the voxel graph restricted to the shell.
    VoxelComponents,
    /// Sweep-and-prune in intrinsic space with this separating distance
    /// (in voxels) on every axis.
    SweepAndPrune {
        /// Separating distance per axis, in voxel sizes.
        gap_voxels: f64,
    },
}

/// One cluster of one shell: a principal-curve point.
#[derive(Debug, Clone)]
pub struct Cluster {
    /// Shell index (0 innermost).
    pub shell: usize,
    /// Voxel indices of the cluster.
    pub voxels: Vec<u32>,
    /// Mean intrinsic coordinates of the voxels (the principal-curve point).
    pub intrinsic_mean: [f64; 3],
    /// Parent cluster in the tree; `None` for clusters of the innermost level.
    pub parent: Option<usize>,
}

/// Shell partition and cluster tree of one volume.
#[derive(Debug, Clone)]
pub struct ShellTree {
    /// Shell index of every voxel.
    pub shell_index: Vec<u16>,
    /// Cluster of every voxel.
    pub cluster_of: Vec<u32>,
    /// Clusters, ordered by shell.
    pub clusters: Vec<Cluster>,
    /// Intrinsic mean `m`.
    pub mean: [f64; 3],
    /// Largest intrinsic radius.
    pub r_max: f64,
    /// Number of shells used.
    pub shells: usize,
    /// Clusters touching two or more clusters of the next inner shell: where
    /// two paths from the centre meet, a loop (genus > 0) in the volume.
    pub loops: usize,
}

/// Partitions `intrinsic` into `shells` shells (fewer when they would be
/// thinner than `min_width_voxels` voxels), clusters them and links the
/// clusters into a tree.
///
/// Complexity: O(N log N + E).
pub fn shell_tree(
    graph: &VoxelGraph,
    intrinsic: &[[f64; 3]],
    shells: usize,
    min_width_voxels: f64,
    method: ClusterMethod,
) -> ShellTree {
    let n = intrinsic.len();
    assert_eq!(n, graph.len());
    assert!(shells >= 1 && shells <= u16::MAX as usize);
    let mut mean = [0.0; 3];
    for y in intrinsic {
        for a in 0..3 {
            mean[a] += y[a] / n as f64;
        }
    }
    let radius: Vec<f64> = intrinsic
        .iter()
        .map(|y| (0..3).map(|a| (y[a] - mean[a]).powi(2)).sum::<f64>().sqrt())
        .collect();
    let r_max = radius.iter().cloned().fold(0.0, f64::max);
    // Shells no thinner than `min_width_voxels` voxels: thinner bands
    // fragment thin limbs into spurious clusters.
    let widest = (r_max / (min_width_voxels * graph.voxel_size())).floor() as usize;
    let shells = shells.min(widest.max(2));
    let shell_index: Vec<u16> = radius
        .iter()
        .map(|&r| {
            if r_max > 0.0 {
                ((r / r_max * shells as f64) as usize).min(shells - 1) as u16
            } else {
                0
            }
        })
        .collect();
    let mut cluster_of = vec![u32::MAX; n];
    let mut count = 0u32;
    match method {
        ClusterMethod::VoxelComponents => {
            let mut stack = Vec::new();
            for s in 0..n {
                if cluster_of[s] != u32::MAX {
                    continue;
                }
                cluster_of[s] = count;
                stack.push(s);
                while let Some(u) = stack.pop() {
                    for (t, _) in graph.neighbours(u) {
                        if cluster_of[t] == u32::MAX && shell_index[t] == shell_index[u] {
                            cluster_of[t] = count;
                            stack.push(t);
                        }
                    }
                }
                count += 1;
            }
        }
        ClusterMethod::SweepAndPrune { gap_voxels } => {
            let gap = gap_voxels * graph.voxel_size();
            let mut by_shell: Vec<Vec<u32>> = vec![Vec::new(); shells];
            for (i, &s) in shell_index.iter().enumerate() {
                by_shell[s as usize].push(i as u32);
            }
            for group in by_shell {
                for c in sweep_and_prune(group, intrinsic, gap) {
                    for v in c {
                        cluster_of[v as usize] = count;
                    }
                    count += 1;
                }
            }
        }
    }
    let mut tree = ShellTree {
        shell_index,
        cluster_of,
        clusters: Vec::new(),
        mean,
        r_max,
        shells,
        loops: 0,
    };
    let mut contacts = tree.rebuild(graph, intrinsic, count as usize);
    // Merge local minima of the radius into the cluster they touch most.
    for _ in 0..64 {
        let min_shell = tree.clusters.iter().map(|c| c.shell).min().unwrap_or(0);
        let mut merged = false;
        let mut target: Vec<u32> = (0..tree.clusters.len() as u32).collect();
        for (c, cl) in tree.clusters.iter().enumerate() {
            if cl.parent.is_some() || cl.shell == min_shell {
                continue;
            }
            if let Some(&(d, _)) = contacts[c]
                .iter()
                .max_by_key(|&&(d, k)| (k, std::cmp::Reverse(d)))
            {
                if target[d as usize] == d {
                    target[c] = d;
                    merged = true;
                }
            }
        }
        if !merged {
            break;
        }
        for v in tree.cluster_of.iter_mut() {
            *v = target[*v as usize];
        }
        let k = tree.clusters.len();
        contacts = tree.rebuild(graph, intrinsic, k);
    }
    tree.loops = tree.count_loops(&contacts, LOOP_MIN_SHELLS);
    tree
}

/// Two inner neighbours of a cluster whose tree paths meet at least this
/// many shells further in (or only at the innermost level) close a loop.
pub const LOOP_MIN_SHELLS: usize = 3;

/// Recursive sweep-and-prune: split along x, then y, then z wherever sorted
/// coordinates leave a gap larger than `gap`; repeat until stable.
fn sweep_and_prune(group: Vec<u32>, y: &[[f64; 3]], gap: f64) -> Vec<Vec<u32>> {
    let mut done = Vec::new();
    let mut work = vec![(group, 0usize, 0usize)]; // (members, axis, axes tried without a split)
    while let Some((mut g, axis, idle)) = work.pop() {
        if g.is_empty() {
            continue;
        }
        if idle == 3 {
            done.push(g);
            continue;
        }
        g.sort_by(|&a, &b| y[a as usize][axis].total_cmp(&y[b as usize][axis]));
        let mut parts = Vec::new();
        let mut start = 0;
        for i in 1..g.len() {
            if y[g[i] as usize][axis] - y[g[i - 1] as usize][axis] > gap {
                parts.push(g[start..i].to_vec());
                start = i;
            }
        }
        parts.push(g[start..].to_vec());
        let next = (axis + 1) % 3;
        if parts.len() == 1 {
            work.push((parts.pop().unwrap(), next, idle + 1));
        } else {
            for p in parts {
                work.push((p, next, 1));
            }
        }
    }
    done
}

impl ShellTree {
    /// Contact counts between clusters: `contacts[c]` lists `(d, edges)` for
    /// every cluster `d` that graph edges join to `c`. Clusters touch few
    /// others, so a short list scanned linearly beats a hash map.
    pub fn contacts(&self, graph: &VoxelGraph) -> Vec<Vec<(u32, u32)>> {
        let mut out: Vec<Vec<(u32, u32)>> = vec![Vec::new(); self.clusters.len()];
        let (offsets, targets, _) = graph.csr();
        for u in 0..graph.len() {
            let cu = self.cluster_of[u];
            for &t in &targets[offsets[u] as usize..offsets[u + 1] as usize] {
                let ct = self.cluster_of[t as usize];
                if ct != cu {
                    let list = &mut out[cu as usize];
                    match list.iter_mut().find(|(d, _)| *d == ct) {
                        Some((_, k)) => *k += 1,
                        None => list.push((ct, 1)),
                    }
                }
            }
        }
        out
    }

    /// Counts loops: clusters touching two clusters of the next inner shell
    /// whose tree paths join only `min_shells` or more shells further in, or
    /// never (two roots). Jagged shell boundaries split one limb's band into
    /// fragments whose paths rejoin at once; a handle in the volume makes
    /// two branches from the centre meet again.
    fn count_loops(&self, contacts: &[Vec<(u32, u32)>], min_shells: usize) -> usize {
        let ancestors = |mut c: usize| {
            let mut v = vec![c];
            while let Some(p) = self.clusters[c].parent {
                v.push(p);
                c = p;
            }
            v
        };
        let mut loops = 0;
        for (c, touching) in contacts.iter().enumerate() {
            let shell = self.clusters[c].shell;
            let inner: Vec<usize> = touching
                .iter()
                .map(|&(d, _)| d as usize)
                .filter(|&d| self.clusters[d].shell + 1 == shell)
                .collect();
            let closes = inner.iter().enumerate().any(|(i, &a)| {
                let pa = ancestors(a);
                inner[i + 1..].iter().any(|&b| {
                    let pb = ancestors(b);
                    match pa.iter().find(|x| pb.contains(x)) {
                        None => true,
                        Some(&m) => self.clusters[a].shell >= self.clusters[m].shell + min_shells,
                    }
                })
            });
            if closes {
                loops += 1;
            }
        }
        loops
    }

    /// Renumbers clusters densely (ordered by shell), recomputes their
    /// members, means and parents; returns the new contact lists.
    fn rebuild(
        &mut self,
        graph: &VoxelGraph,
        intrinsic: &[[f64; 3]],
        count: usize,
    ) -> Vec<Vec<(u32, u32)>> {
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); count];
        for (i, &c) in self.cluster_of.iter().enumerate() {
            members[c as usize].push(i as u32);
        }
        let mut order: Vec<usize> = (0..count).filter(|&c| !members[c].is_empty()).collect();
        let shell_of = |c: usize, m: &Vec<Vec<u32>>| {
            m[c].iter()
                .map(|&v| self.shell_index[v as usize])
                .min()
                .unwrap() as usize
        };
        order.sort_by_key(|&c| (shell_of(c, &members), members[c][0]));
        let mut remap = vec![u32::MAX; count];
        for (new, &old) in order.iter().enumerate() {
            remap[old] = new as u32;
        }
        for c in self.cluster_of.iter_mut() {
            *c = remap[*c as usize];
        }
        self.clusters = order
            .iter()
            .map(|&old| {
                let voxels = std::mem::take(&mut members[old]);
                let mut m = [0.0; 3];
                for &v in &voxels {
                    for a in 0..3 {
                        m[a] += intrinsic[v as usize][a];
                    }
                }
                let k = voxels.len() as f64;
                Cluster {
                    shell: voxels
                        .iter()
                        .map(|&v| self.shell_index[v as usize])
                        .min()
                        .unwrap() as usize,
                    voxels,
                    intrinsic_mean: m.map(|x| x / k),
                    parent: None,
                }
            })
            .collect();
        let contacts = self.contacts(graph);
        for (c, touching) in contacts.iter().enumerate() {
            let shell = self.clusters[c].shell;
            let inner = touching
                .iter()
                .filter(|&&(d, _)| self.clusters[d as usize].shell < shell)
                .map(|&(d, k)| (self.clusters[d as usize].shell, k, d));
            let best = inner.max_by_key(|&(s, k, d)| (s, k, std::cmp::Reverse(d)));
            if let Some((_, _, d)) = best {
                self.clusters[c].parent = Some(d as usize);
            }
        }
        contacts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_and_prune_separates_two_blobs() {
        let mut y = Vec::new();
        for i in 0..50 {
            let t = i as f64 * 0.1;
            y.push([t, 0.0, 0.0]);
            y.push([t + 20.0, 1.0, 0.0]);
        }
        let g: Vec<u32> = (0..y.len() as u32).collect();
        let mut parts = sweep_and_prune(g, &y, 1.0);
        parts.sort_by_key(|p| p.len());
        assert_eq!(parts.len(), 2);
        assert!(parts.iter().all(|p| p.len() == 50));
        // Two blobs separated only along z.
        let y2: Vec<[f64; 3]> = (0..40)
            .map(|i| [0.1 * (i % 20) as f64, 0.0, if i < 20 { 0.0 } else { 5.0 }])
            .collect();
        assert_eq!(sweep_and_prune((0..40).collect(), &y2, 1.0).len(), 2);
    }
}
