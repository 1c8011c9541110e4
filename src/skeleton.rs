//! Skeleton curves: principal-curve points mapped back to the volume, and
//! their refinement (paper sections 3 and 3.1).
//!
//! Each cluster's intrinsic mean `q` is mapped to Euclidean space by
//! Shepard's inverse-distance interpolation over the cluster's voxels,
//!
//! ```text
//! x(q) = sum_i w_i x_i / sum_i w_i,   w_i = 1 / (|y_i - q|^2 + eps^2),
//! ```
//!
//! with `y_i`, `x_i` a voxel's intrinsic and Euclidean positions. The
//! cluster tree's links are kept. Refinement then
//! 1. merges the innermost nodes into the root until the root has two or
//!    more children (the shells swallowed by the body near the mean);
//! 2. removes noise branches: leaf branches spanning fewer than
//!    `min_branch_shells` shells, whose voxels join their branching node;
//! 3. merges adjacent branching nodes (a branching child on the next shell
//!    of a branching parent).

use crate::shells::ShellTree;
use serde::{Deserialize, Serialize};

/// Role of a skeleton node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NodeKind {
    /// The root, at the volume's centre.
    Root,
    /// A node with two or more children.
    Branching,
    /// A node with exactly one child.
    Interior,
    /// A terminal point.
    Leaf,
}

/// One skeleton-curve point.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SkeletonNode {
    /// Euclidean position (mm).
    pub position: [f64; 3],
    /// Principal-curve point in intrinsic space.
    pub intrinsic: [f64; 3],
    /// Parent node; `None` for the root.
    pub parent: Option<usize>,
    /// Shell index of the node's cluster (0 for the root).
    pub shell: usize,
    /// Outermost shell of the clusters merged into this node (the root and
    /// merged branching nodes span several shells).
    pub outer_shell: usize,
    /// Role in the tree.
    pub kind: NodeKind,
    /// Voxels represented by the node.
    #[serde(skip)]
    pub voxels: Vec<u32>,
}

/// A tree-shaped skeleton curve; node 0 is the root, parents precede
/// children.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct SkeletonCurve {
    /// Nodes, root first.
    pub nodes: Vec<SkeletonNode>,
}

/// Shepard interpolation of intrinsic point `q` over `voxels`.
pub fn shepard(
    q: [f64; 3],
    voxels: &[u32],
    intrinsic: &[[f64; 3]],
    centres: &[[f64; 3]],
    eps: f64,
) -> [f64; 3] {
    let mut acc = [0.0; 3];
    let mut wsum = 0.0;
    for &v in voxels {
        let y = intrinsic[v as usize];
        let d2: f64 = (0..3).map(|a| (y[a] - q[a]).powi(2)).sum();
        let w = 1.0 / (d2 + eps * eps);
        for a in 0..3 {
            acc[a] += w * centres[v as usize][a];
        }
        wsum += w;
    }
    acc.map(|x| x / wsum)
}

impl SkeletonCurve {
    /// Children lists.
    pub fn children(&self) -> Vec<Vec<usize>> {
        let mut c = vec![Vec::new(); self.nodes.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            if let Some(p) = n.parent {
                c[p].push(i);
            }
        }
        c
    }

    /// Indices of leaf nodes.
    pub fn leaves(&self) -> Vec<usize> {
        (0..self.nodes.len())
            .filter(|&i| self.nodes[i].kind == NodeKind::Leaf)
            .collect()
    }

    /// Builds the unrefined skeleton curve of a shell tree: a root at the
    /// intrinsic mean, then one node per cluster.
    pub fn from_shell_tree(
        tree: &ShellTree,
        intrinsic: &[[f64; 3]],
        centres: &[[f64; 3]],
        voxel_size: f64,
    ) -> Self {
        let eps = 0.5 * voxel_size;
        let all: Vec<u32> = (0..intrinsic.len() as u32).collect();
        let mut nodes = vec![SkeletonNode {
            position: shepard(tree.mean, &all, intrinsic, centres, eps),
            intrinsic: tree.mean,
            parent: None,
            shell: 0,
            outer_shell: 0,
            kind: NodeKind::Root,
            voxels: Vec::new(),
        }];
        for c in &tree.clusters {
            nodes.push(SkeletonNode {
                position: shepard(c.intrinsic_mean, &c.voxels, intrinsic, centres, eps),
                intrinsic: c.intrinsic_mean,
                parent: Some(c.parent.map_or(0, |p| p + 1)),
                shell: c.shell,
                outer_shell: c.shell,
                kind: NodeKind::Interior,
                voxels: c.voxels.clone(),
            });
        }
        let mut s = SkeletonCurve { nodes };
        s.relabel();
        s
    }

    /// Recomputes node kinds from the tree.
    fn relabel(&mut self) {
        let ch = self.children();
        for (i, n) in self.nodes.iter_mut().enumerate() {
            n.kind = if n.parent.is_none() {
                NodeKind::Root
            } else if ch[i].is_empty() {
                NodeKind::Leaf
            } else if ch[i].len() >= 2 {
                NodeKind::Branching
            } else {
                NodeKind::Interior
            };
        }
    }

    /// Removes nodes flagged `dead`, re-parenting their children to
    /// `new_parent[node]`, and compacts indices (parents stay first).
    fn compact(&mut self, dead: &[bool], new_parent: &[usize]) {
        let n = self.nodes.len();
        let resolve = |mut p: usize| {
            while dead[p] {
                p = new_parent[p];
            }
            p
        };
        let mut remap = vec![usize::MAX; n];
        let mut out: Vec<SkeletonNode> = Vec::with_capacity(n);
        for i in 0..n {
            if dead[i] {
                continue;
            }
            remap[i] = out.len();
            let mut node = self.nodes[i].clone();
            node.parent = node.parent.map(|p| remap[resolve(p)]);
            out.push(node);
        }
        self.nodes = out;
        self.relabel();
    }

    /// Merges `child` into its parent `into`: voxels move up, grandchildren
    /// re-attach to `into`.
    fn merge_into_parent(&mut self, nodes: &[usize], into: usize) {
        let n = self.nodes.len();
        let mut dead = vec![false; n];
        let mut new_parent: Vec<usize> = (0..n).collect();
        for &c in nodes {
            let v = std::mem::take(&mut self.nodes[c].voxels);
            self.nodes[into].voxels.extend(v);
            dead[c] = true;
            new_parent[c] = into;
        }
        self.compact(&dead, &new_parent);
    }

    /// Paper 3.1 step 1: merge the innermost nodes into the root until it
    /// has two or more children (or nothing is left to merge). The root moves
    /// to the mean of the merged skeleton points.
    pub fn merge_root(&mut self) {
        let mut merged_points: Vec<[f64; 3]> = Vec::new();
        loop {
            let ch = self.children();
            if ch[0].len() != 1 {
                break;
            }
            let c = ch[0][0];
            merged_points.push(self.nodes[c].position);
            self.nodes[0].outer_shell = self.nodes[0].outer_shell.max(self.nodes[c].outer_shell);
            self.merge_into_parent(&[c], 0);
        }
        if !merged_points.is_empty() {
            let k = merged_points.len() as f64;
            let mut m = [0.0; 3];
            for p in &merged_points {
                for a in 0..3 {
                    m[a] += p[a] / k;
                }
            }
            self.nodes[0].position = m;
        }
    }

    /// Leaf branches: for every leaf, the nodes from the leaf up to (not
    /// including) the first branching node or the root, leaf first.
    pub fn leaf_branches(&self) -> Vec<Vec<usize>> {
        let ch = self.children();
        self.leaves()
            .into_iter()
            .map(|l| {
                let mut path = vec![l];
                let mut c = l;
                while let Some(p) = self.nodes[c].parent {
                    if ch[p].len() >= 2 || self.nodes[p].parent.is_none() {
                        break;
                    }
                    path.push(p);
                    c = p;
                }
                path
            })
            .collect()
    }

    /// Paper 3.1 step 2: removes noise branches reaching fewer than
    /// `min_shells` shells beyond their junction's outermost shell, or made
    /// of fewer than `min_voxels` voxels (a surface speck can reach far in
    /// intrinsic space), shortest first, until none is left. The only branch of a junction is never
    /// removed; run [`SkeletonCurve::merge_root`] again afterwards.
    pub fn prune_noise_branches(&mut self, min_shells: usize, min_voxels: usize) {
        loop {
            let ch = self.children();
            let mut candidates: Vec<(usize, Vec<usize>)> = self
                .leaf_branches()
                .into_iter()
                .filter_map(|path| {
                    let top = *path.last().unwrap();
                    let junction = self.nodes[top].parent?;
                    let depth = self.nodes[path[0]]
                        .shell
                        .saturating_sub(self.nodes[junction].outer_shell);
                    let voxels: usize = path.iter().map(|&n| self.nodes[n].voxels.len()).sum();
                    ((depth < min_shells || voxels < min_voxels) && ch[junction].len() >= 2)
                        .then_some((depth, path))
                })
                .collect();
            if candidates.is_empty() {
                break;
            }
            candidates.sort_by_key(|(d, p)| (*d, p.len()));
            let (_, path) = candidates.swap_remove(0);
            let junction = self.nodes[*path.last().unwrap()].parent.unwrap();
            self.merge_into_parent(&path, junction);
        }
    }

    /// Paper 3.1 step 3: merges a branching node into a branching parent on
    /// the same or the next shell.
    pub fn merge_adjacent_branching(&mut self) {
        loop {
            let ch = self.children();
            let pair = (1..self.nodes.len()).find(|&c| {
                let p = self.nodes[c].parent.unwrap();
                p != 0
                    && ch[c].len() >= 2
                    && ch[p].len() >= 2
                    && self.nodes[c].shell <= self.nodes[p].outer_shell + 1
            });
            let Some(c) = pair else { break };
            let p = self.nodes[c].parent.unwrap();
            self.nodes[p].outer_shell = self.nodes[p].outer_shell.max(self.nodes[c].outer_shell);
            self.merge_into_parent(&[c], p);
        }
    }

    /// Merges into the root every branching child that lies within
    /// `min_shells` shells of the root's outermost shell: a junction that
    /// close to the centre (the pelvis between the root and the legs) is
    /// part of the root region, and leaving it as a short branch makes the
    /// tree flip between frames (legs from the root in one frame, from a
    /// stub in the next).
    pub fn merge_root_branching(&mut self, min_shells: usize) {
        loop {
            let ch = self.children();
            let outer = self.nodes[0].outer_shell;
            let Some(c) = ch[0]
                .iter()
                .copied()
                .find(|&c| ch[c].len() >= 2 && self.nodes[c].shell <= outer + min_shells)
            else {
                break;
            };
            self.nodes[0].outer_shell = outer.max(self.nodes[c].outer_shell);
            self.merge_into_parent(&[c], 0);
        }
    }

    /// The whole refinement of paper 3.1: root merge, noise-branch removal
    /// and adjacent-branching merge, repeated until the tree stops changing.
    pub fn refine(&mut self, min_branch_shells: usize, min_branch_voxels: usize) {
        for _ in 0..16 {
            let before = self.nodes.len();
            self.merge_root();
            self.prune_noise_branches(min_branch_shells, min_branch_voxels);
            self.merge_adjacent_branching();
            self.merge_root();
            self.merge_root_branching(min_branch_shells);
            if self.nodes.len() == before {
                break;
            }
        }
    }

    /// Number of branching nodes (root excluded).
    pub fn branching_count(&self) -> usize {
        self.nodes
            .iter()
            .filter(|n| n.kind == NodeKind::Branching)
            .count()
    }
}
