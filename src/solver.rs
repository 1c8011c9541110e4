//! The per-frame NSS solver: volume in, skeleton curve and frame kinematic
//! model out (paper sections 3, 3.1 and the first pass of section 4).
//!
//! Pipeline per frame: neighbourhood graph -> (largest component) ->
//! landmark Isomap -> spherical shells and cluster tree -> Shepard
//! skeleton curve -> refinement -> frame model.
//!
//! [`NssParams`] holds every parameter with a documented default; it is
//! checked once by [`NssParams::validate`] into an [`NssSolver`], which then
//! never re-checks. A solver is immutable and `Sync`: share one across
//! threads, or solve frames in parallel with [`NssSolver::solve_many`].

use crate::embedding::{self, EmbeddingError};
use crate::graph::{gap_bridges, Connectivity, LimbBridge, VoxelGraph, MAX_EDGE_CLASS};
use crate::model::FrameModel;
use crate::shells::{shell_tree, ClusterMethod};
use crate::skeleton::SkeletonCurve;
use crate::volume::PointVolume;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use thiserror::Error;

/// Errors of the per-frame solver.
#[derive(Debug, Error, PartialEq, Clone)]
pub enum SolveError {
    /// A parameter broke its rule.
    #[error("invalid solver parameter: {0}")]
    BadParameter(String),
    /// The volume has no voxels.
    #[error("the volume is empty")]
    EmptyVolume,
    /// Too few voxels for a 3-D embedding.
    #[error("the volume has {0} voxels; at least 4 connected voxels are needed")]
    TooFewVoxels(usize),
    /// The volume is in several pieces and the policy says fail.
    #[error("the volume has {components} connected components ({dropped} voxels outside the largest); set components=largest to solve the largest")]
    Disconnected {
        /// Number of components.
        components: usize,
        /// Voxels outside the largest.
        dropped: usize,
    },
    /// The embedding failed.
    #[error(transparent)]
    Embedding(#[from] EmbeddingError),
}

/// Which Isomap to run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum IsomapMethod {
    /// All-pairs Isomap (O(N^2) memory; small volumes and tests).
    Exact,
    /// Landmark Isomap with this many landmarks.
    Landmark(usize),
    /// Landmark Isomap with 32 landmarks below [`AUTO_LANDMARK_SWITCH`]
    /// voxels and 16 above (default). Measured on every preset at 10 and
    /// 20 mm, clean and noisy, 16 landmarks give the same topology as 32 on
    /// large volumes at half the sweeps; small volumes need the 32.
    Auto,
}

impl std::str::FromStr for IsomapMethod {
    type Err = String;
    /// `auto`, `exact` or a landmark count.
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "auto" => Ok(IsomapMethod::Auto),
            "exact" => Ok(IsomapMethod::Exact),
            n => n
                .parse()
                .map(IsomapMethod::Landmark)
                .map_err(|_| format!("'{n}' is not auto, exact or a landmark count")),
        }
    }
}

impl std::fmt::Display for IsomapMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IsomapMethod::Auto => f.write_str("auto"),
            IsomapMethod::Exact => f.write_str("exact"),
            IsomapMethod::Landmark(n) => write!(f, "{n}"),
        }
    }
}

/// Volume size (voxels) at which [`IsomapMethod::Auto`] drops to 16 landmarks.
pub const AUTO_LANDMARK_SWITCH: usize = 4000;

/// What to do with a volume in several pieces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ComponentPolicy {
    /// Solve the largest component and report the rest (default).
    Largest,
    /// Fail with [`SolveError::Disconnected`].
    Fail,
}

/// Parameters of the per-frame solver. `Default` gives the values that work
/// on every preset without tuning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NssParams {
    /// Neighbourhood of the Isomap graph; default 18 (the paper's epsilon
    /// ball of about sqrt 2 voxels).
    pub connectivity: Connectivity,
    /// Isomap variant; default `Auto` (landmark Isomap, 32 or 16 landmarks).
    pub isomap: IsomapMethod,
    /// Number of concentric shells; default 25 (the paper's).
    pub shells: usize,
    /// Shells are never thinner than this many voxels (fewer shells are used
    /// on small subjects); default 2.
    pub min_shell_width_voxels: f64,
    /// Clustering inside a shell; default voxel components.
    pub cluster: ClusterMethod,
    /// Leaf branches spanning fewer shells are noise; default 3.
    pub min_branch_shells: usize,
    /// Leaf branches of fewer voxels are noise; default 6.
    pub min_branch_voxels: usize,
    /// Straightness threshold of the link-cutting test; default 0.35.
    pub skew_threshold: f64,
    /// Volumes in several pieces; default `Largest`.
    pub components: ComponentPolicy,
    /// Pieces whose voxel centres come within this many voxel sizes of the
    /// main body are reattached by a bridging edge before the largest
    /// component is taken (carving dropouts can cut a thin limb off);
    /// default 2.83 (the 5x5x5 neighbourhood: gaps of up to two empty
    /// voxels), 0 disables. Ghosts further away are still dropped.
    pub bridge_gap_voxels: f64,
    /// Elongated pieces (a limb cut through by a hole: at least
    /// `min_branch_voxels` voxels, twice as long as wide) reattach across
    /// gaps up to this many voxel sizes, along their long axis; default
    /// 3.87 (sqrt 15, the longest edge a graph holds), 0 disables. Round
    /// ghost blobs only get `bridge_gap_voxels`.
    pub limb_bridge_gap_voxels: f64,
}

impl Default for NssParams {
    fn default() -> Self {
        NssParams {
            connectivity: Connectivity::Eighteen,
            isomap: IsomapMethod::Auto,
            shells: 25,
            min_shell_width_voxels: 2.0,
            cluster: ClusterMethod::VoxelComponents,
            min_branch_shells: 3,
            min_branch_voxels: 6,
            skew_threshold: 0.35,
            components: ComponentPolicy::Largest,
            bridge_gap_voxels: 2.83,
            limb_bridge_gap_voxels: 3.87,
        }
    }
}

impl crate::options::Options for NssParams {
    const TABLE: &'static str = "solver";

    fn table() -> &'static [crate::options::OptionSpec<Self>] {
        use crate::options::{number, parsed, show, whole, OptionSpec};
        const T: &[OptionSpec<NssParams>] = &[
            OptionSpec {
                key: "shells",
                values: "a whole number in 2..=1000",
                help: "concentric shells of the intrinsic space (the paper's 25)",
                cli: true,
                get: |p| p.shells.to_string(),
                set: |p, v| {
                    p.shells = whole(v, 1)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "landmarks",
                values: "auto | exact | a count in 4..=4096",
                help: "Isomap: landmark (auto: 32 below 4000 voxels, 16 above) or all-pairs (exact, small volumes only)",
                cli: true,
                get: |p| p.isomap.to_string(),
                set: |p, v| {
                    p.isomap = parsed(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "neighbours",
                values: "6 | 18 | 26 | knn:K",
                help: "neighbourhood graph: 18 is the paper's sqrt 2 epsilon ball; knn:K the K nearest voxels, symmetrised",
                cli: true,
                get: |p| p.connectivity.to_string(),
                set: |p, v| {
                    p.connectivity = parsed(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "min_branch_shells",
                values: "a whole number",
                help: "leaf branches spanning fewer shells are noise",
                cli: true,
                get: |p| p.min_branch_shells.to_string(),
                set: |p, v| {
                    p.min_branch_shells = whole(v, 0)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "min_branch_voxels",
                values: "a whole number",
                help: "leaf branches of fewer voxels are noise",
                cli: true,
                get: |p| p.min_branch_voxels.to_string(),
                set: |p, v| {
                    p.min_branch_voxels = whole(v, 0)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "skew_threshold",
                values: "a number > 0",
                help: "straightness threshold of the link-cutting (skewness) test",
                cli: true,
                get: |p| show(p.skew_threshold),
                set: |p, v| {
                    p.skew_threshold = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "bridge_gap_voxels",
                values: "a number in [0, 2.83]",
                help: "pieces this close (voxel sizes) to the body are reattached; 0 disables",
                cli: true,
                get: |p| show(p.bridge_gap_voxels),
                set: |p, v| {
                    p.bridge_gap_voxels = number(v)?;
                    Ok(())
                },
            },
            OptionSpec {
                key: "limb_bridge_gap_voxels",
                values: "a number in [0, 3.87]",
                help: "elongated pieces (a limb cut by a hole) reattach across gaps this long, along their axis; 0 disables",
                cli: true,
                get: |p| show(p.limb_bridge_gap_voxels),
                set: |p, v| {
                    p.limb_bridge_gap_voxels = number(v)?;
                    Ok(())
                },
            },
        ];
        T
    }

    fn check(&self) -> Result<(), String> {
        self.clone().validate().map(drop).map_err(|e| e.to_string())
    }
}

impl NssParams {
    /// Checks every rule once and returns a solver.
    pub fn validate(self) -> Result<NssSolver, SolveError> {
        let bad = |m: String| Err(SolveError::BadParameter(m));
        if !(2..=1000).contains(&self.shells) {
            return bad(format!("shells must be in 2..=1000, got {}", self.shells));
        }
        if let IsomapMethod::Landmark(l) = self.isomap {
            if !(4..=4096).contains(&l) {
                return bad(format!("landmarks must be in 4..=4096, got {l}"));
            }
        }
        if !(self.min_shell_width_voxels.is_finite() && self.min_shell_width_voxels > 0.0) {
            return bad(format!(
                "min_shell_width_voxels must be finite and > 0, got {}",
                crate::text::num(self.min_shell_width_voxels)
            ));
        }
        if let ClusterMethod::SweepAndPrune { gap_voxels } = self.cluster {
            if !(gap_voxels.is_finite() && gap_voxels > 0.0) {
                return bad(format!(
                    "sweep-and-prune gap must be finite and > 0 voxels, got {}",
                    crate::text::num(gap_voxels)
                ));
            }
        }
        if !(self.bridge_gap_voxels.is_finite() && (0.0..=2.83).contains(&self.bridge_gap_voxels)) {
            return bad(format!(
                "bridge_gap_voxels must be in [0, 2.83], got {}",
                crate::text::num(self.bridge_gap_voxels)
            ));
        }
        if let Connectivity::Nearest(k) = self.connectivity {
            if !(1..=64).contains(&k) {
                return bad(format!(
                    "nearest-neighbour count must be in 1..=64, got {k}"
                ));
            }
        }
        let longest = (MAX_EDGE_CLASS as f64).sqrt();
        if !(self.limb_bridge_gap_voxels.is_finite()
            && (0.0..=longest + 1e-3).contains(&self.limb_bridge_gap_voxels))
        {
            return bad(format!(
                "limb_bridge_gap_voxels must be in [0, {longest:.2}], got {}",
                crate::text::num(self.limb_bridge_gap_voxels)
            ));
        }
        if self.min_branch_shells >= self.shells {
            return bad(format!(
                "min_branch_shells must be below shells ({}), got {}",
                self.shells, self.min_branch_shells
            ));
        }
        if !(self.skew_threshold.is_finite() && self.skew_threshold > 0.0) {
            return bad(format!(
                "skew_threshold must be finite and > 0, got {}",
                crate::text::num(self.skew_threshold)
            ));
        }
        Ok(NssSolver { params: self })
    }
}

/// A validated per-frame solver.
#[derive(Debug, Clone)]
pub struct NssSolver {
    params: NssParams,
}

/// Wall-clock time of each stage of one frame (seconds).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct StageTimings {
    /// Graph and components.
    pub graph: f64,
    /// Isomap.
    pub isomap: f64,
    /// Shells, clusters and tree.
    pub shells: f64,
    /// Skeleton curve, refinement and frame model.
    pub skeleton: f64,
}

/// Everything the solver returns for one frame.
#[derive(Debug, Clone)]
pub struct FrameSolution {
    /// The solved voxels (the largest component), in the input's lattice.
    pub volume: PointVolume,
    /// Voxels dropped as outside the largest component.
    pub dropped_voxels: usize,
    /// Intrinsic-space coordinates of every solved voxel.
    pub intrinsic: Vec<[f64; 3]>,
    /// The refined skeleton curve.
    pub skeleton: SkeletonCurve,
    /// The frame kinematic model.
    pub model: FrameModel,
    /// Loops detected in the shell tree (genus > 0; the paper assumes 0).
    pub loops: usize,
    /// Concentric shells used (fewer than asked on small subjects).
    pub shells: usize,
    /// Stage timings.
    pub timings: StageTimings,
}

impl NssSolver {
    /// The validated parameters.
    pub fn params(&self) -> &NssParams {
        &self.params
    }

    /// Solves one frame.
    pub fn solve(&self, volume: &PointVolume) -> Result<FrameSolution, SolveError> {
        let p = &self.params;
        if volume.is_empty() {
            return Err(SolveError::EmptyVolume);
        }
        let t0 = Instant::now();
        let class_of = |g: f64| ((g * g + 0.05).floor() as u8).min(MAX_EDGE_CLASS);
        let gap_class = class_of(p.bridge_gap_voxels);
        let limb = LimbBridge {
            max_gap_class: class_of(p.limb_bridge_gap_voxels),
            min_voxels: p.min_branch_voxels.max(2),
        };
        // Graph, its components, and bridges across small gaps.
        let bridged = |v: &PointVolume| {
            let g = VoxelGraph::new(v, p.connectivity);
            let comps = g.components();
            if comps.1.len() < 2 {
                return (g, comps);
            }
            let b = gap_bridges(v, &g, &comps, gap_class, limb);
            if b.is_empty() {
                (g, comps)
            } else {
                let g = g.with_extra_edges(&b);
                let comps = g.components();
                (g, comps)
            }
        };
        let (mut graph, (labels, sizes)) = bridged(volume);
        let mut solved = volume.clone();
        let mut dropped = 0;
        if sizes.len() > 1 {
            let best = sizes
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
                .unwrap()
                .0 as u32;
            dropped = volume.len() - sizes[best as usize];
            if p.components == ComponentPolicy::Fail {
                return Err(SolveError::Disconnected {
                    components: sizes.len(),
                    dropped,
                });
            }
            let keep: Vec<bool> = labels.iter().map(|&l| l == best).collect();
            solved = volume.select(&keep);
            graph = bridged(&solved).0;
        }
        if solved.len() < 4 {
            return Err(SolveError::TooFewVoxels(solved.len()));
        }
        let centres = solved.centres();
        let t1 = Instant::now();
        let emb = match p.isomap {
            IsomapMethod::Exact => embedding::exact_isomap(&graph)?,
            IsomapMethod::Landmark(_) | IsomapMethod::Auto => {
                let l = match p.isomap {
                    IsomapMethod::Landmark(l) => l,
                    _ if solved.len() < AUTO_LANDMARK_SWITCH => 32,
                    _ => 16,
                };
                let lm = embedding::farthest_point_landmarks(&centres, l);
                embedding::landmark_isomap(&graph, &lm)?
            }
        };
        let t2 = Instant::now();
        let tree = shell_tree(
            &graph,
            &emb.coords,
            p.shells,
            p.min_shell_width_voxels,
            p.cluster,
        );
        let t3 = Instant::now();
        let mut skeleton =
            SkeletonCurve::from_shell_tree(&tree, &emb.coords, &centres, solved.voxel_size());
        skeleton.refine(p.min_branch_shells, p.min_branch_voxels);
        let mut model = FrameModel::from_skeleton(&skeleton, &centres, p.skew_threshold);
        model.loops = tree.loops;
        let t4 = Instant::now();
        Ok(FrameSolution {
            volume: solved,
            dropped_voxels: dropped,
            intrinsic: emb.coords,
            skeleton,
            model,
            loops: tree.loops,
            shells: tree.shells,
            timings: StageTimings {
                graph: (t1 - t0).as_secs_f64(),
                isomap: (t2 - t1).as_secs_f64(),
                shells: (t3 - t2).as_secs_f64(),
                skeleton: (t4 - t3).as_secs_f64(),
            },
        })
    }

    /// Solves frames in parallel on the current rayon pool (install a pool
    /// of the wanted size to bound the threads).
    pub fn solve_many(&self, volumes: &[PointVolume]) -> Vec<Result<FrameSolution, SolveError>> {
        volumes.par_iter().map(|v| self.solve(v)).collect()
    }
}
