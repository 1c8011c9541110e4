//! A solved frame as text: pass 1 on one machine, passes 2–4 on another.
//!
//! [`encode`] writes what the sequence passes read of a
//! [`FrameSolution`] (the solved voxels, the skeleton curve, the frame
//! model and the per-frame counts and timings) as JSON; [`decode`] reads
//! it back, checking every index and number, so a frame shipped between
//! processes (a Dask worker, a cache on disk) gives the sequence exactly
//! what the frame solved in-process would. Not kept: the per-voxel
//! intrinsic coordinates and the skeleton nodes' voxel lists (pass 1's
//! scratch; the figures of `voxkin solve --figures` need the in-process
//! frame).
//!
//! Numbers round-trip exactly (shortest representation, parsed with
//! `float_roundtrip`).

use crate::model::FrameModel;
use crate::skeleton::SkeletonCurve;
use crate::solver::{FrameSolution, StageTimings};
use crate::volume::PointVolume;
use serde::{Deserialize, Serialize};

/// The `format` field of an encoded frame.
pub const FORMAT: &str = "voxkin-frame";
/// The version written; [`decode`] reads this one.
pub const VERSION: u32 = 1;

/// Why a text is not a frame.
#[derive(Debug, thiserror::Error)]
pub enum FrameDecodeError {
    /// Not JSON of the frame's shape.
    #[error("not a voxkin frame: {0}")]
    Syntax(String),
    /// Another format or version.
    #[error("not a voxkin frame of version {VERSION}: format '{format}', version {version}")]
    Version {
        /// The format found.
        format: String,
        /// The version found.
        version: u32,
    },
    /// Well-formed but inconsistent (an index out of range, a NaN).
    #[error("a corrupt voxkin frame: {0}")]
    Corrupt(String),
}

#[derive(Serialize, Deserialize)]
struct Wire {
    format: String,
    version: u32,
    origin: [f64; 3],
    voxel_size: f64,
    voxels: Vec<[i32; 3]>,
    /// Camera centres of a carved frame (absent in older files and scans).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    viewpoints: Vec<[f64; 3]>,
    dropped_voxels: usize,
    loops: usize,
    shells: usize,
    skeleton: SkeletonCurve,
    model: FrameModel,
    timings: StageTimings,
}

/// The frame as JSON text.
pub fn encode(f: &FrameSolution) -> String {
    let w = Wire {
        format: FORMAT.into(),
        version: VERSION,
        origin: f.volume.origin(),
        voxel_size: f.volume.voxel_size(),
        voxels: f.volume.voxels().to_vec(),
        viewpoints: f.volume.viewpoints().to_vec(),
        dropped_voxels: f.dropped_voxels,
        loops: f.loops,
        shells: f.shells,
        skeleton: f.skeleton.clone(),
        model: f.model.clone(),
        timings: f.timings,
    };
    serde_json::to_string(&w).expect("a frame serialises")
}

/// A frame from [`encode`]'s text, checked.
pub fn decode(text: &str) -> Result<FrameSolution, FrameDecodeError> {
    // The header first, so another format is named as such.
    #[derive(Deserialize)]
    struct Head {
        format: String,
        version: u32,
    }
    let head: Head =
        serde_json::from_str(text).map_err(|e| FrameDecodeError::Syntax(e.to_string()))?;
    if head.format != FORMAT || head.version != VERSION {
        return Err(FrameDecodeError::Version {
            format: head.format,
            version: head.version,
        });
    }
    let w: Wire =
        serde_json::from_str(text).map_err(|e| FrameDecodeError::Syntax(e.to_string()))?;
    let corrupt = |m: String| FrameDecodeError::Corrupt(m);
    if w.voxels.is_empty() {
        return Err(corrupt("no voxels".into()));
    }
    let volume = PointVolume::from_indices(w.origin, w.voxel_size, w.voxels)
        .and_then(|v| v.with_viewpoints(w.viewpoints))
        .map_err(|e| corrupt(e.to_string()))?;
    check_skeleton(&w.skeleton).map_err(corrupt)?;
    check_model(&w.model).map_err(corrupt)?;
    Ok(FrameSolution {
        volume,
        dropped_voxels: w.dropped_voxels,
        intrinsic: Vec::new(),
        skeleton: w.skeleton,
        model: w.model,
        loops: w.loops,
        shells: w.shells,
        timings: w.timings,
    })
}

fn finite(p: &[f64; 3]) -> bool {
    p.iter().all(|x| x.is_finite())
}

fn check_skeleton(s: &SkeletonCurve) -> Result<(), String> {
    if s.nodes.is_empty() {
        return Err("a skeleton curve with no nodes".into());
    }
    for (i, n) in s.nodes.iter().enumerate() {
        if !finite(&n.position) || !finite(&n.intrinsic) {
            return Err(format!("skeleton node {i} is not finite"));
        }
        match n.parent {
            None if i != 0 => return Err(format!("skeleton node {i} has no parent")),
            Some(p) if p >= i => {
                return Err(format!(
                    "skeleton node {i} has parent {p}, not an earlier node"
                ))
            }
            _ => {}
        }
    }
    Ok(())
}

/// The structure pass 2 relies on: joint 0 the root, parents before
/// children, branch indices in range, cuts in `[0, 1]` increasing.
pub(crate) fn check_model(m: &FrameModel) -> Result<(), String> {
    if m.joints.is_empty() {
        return Err("a frame model with no joints".into());
    }
    let nj = m.joints.len();
    let nb = m.branches.len();
    for (i, j) in m.joints.iter().enumerate() {
        if !finite(&j.position) {
            return Err(format!("model joint {i} is not finite"));
        }
        match j.parent {
            None if i != 0 => return Err(format!("model joint {i} has no parent")),
            Some(p) if p >= i => {
                return Err(format!(
                    "model joint {i} has parent {p}, not an earlier joint"
                ))
            }
            _ => {}
        }
        if j.branch.is_some_and(|b| b >= nb) {
            return Err(format!("model joint {i} names a branch out of range"));
        }
    }
    for (i, b) in m.branches.iter().enumerate() {
        if b.start_joint >= nj || b.end_joint >= nj || b.segment_joints.iter().any(|&s| s >= nj) {
            return Err(format!("model branch {i} names a joint out of range"));
        }
        if b.parent_branch.is_some_and(|p| p >= i) {
            return Err(format!(
                "model branch {i} has a parent branch that is not earlier"
            ));
        }
        if b.points.len() < 2 || !b.points.iter().all(finite) {
            return Err(format!("model branch {i} needs two or more finite points"));
        }
        if !(b.length.is_finite() && b.length >= 0.0 && b.exit.is_finite()) {
            return Err(format!("model branch {i} has a bad length"));
        }
        if b.cuts.len() != b.segment_joints.len()
            || b.cuts.iter().any(|c| !(0.0..=1.0).contains(c))
            || b.cuts.windows(2).any(|w| w[0] > w[1])
        {
            return Err(format!("model branch {i} has bad cuts"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::NssParams;
    use crate::synth::presets::preset;

    fn solved() -> FrameSolution {
        let s = preset("human_waving", 4).unwrap();
        let v = s.scan(0, 20.0).unwrap();
        NssParams::default().validate().unwrap().solve(&v).unwrap()
    }

    #[test]
    fn a_frame_round_trips_exactly() {
        let f = solved();
        let g = decode(&encode(&f)).unwrap();
        assert_eq!(g.volume, f.volume);
        assert_eq!(g.model, f.model);
        assert_eq!(g.skeleton.nodes.len(), f.skeleton.nodes.len());
        for (a, b) in g.skeleton.nodes.iter().zip(&f.skeleton.nodes) {
            assert_eq!(
                (a.position, a.parent, a.kind),
                (b.position, b.parent, b.kind)
            );
        }
        assert_eq!(
            (g.loops, g.shells, g.dropped_voxels),
            (f.loops, f.shells, f.dropped_voxels)
        );
        assert_eq!(encode(&g), encode(&f), "re-encoding is stable");
        assert!(!encode(&f).contains("viewpoints"), "a scan has none");
        // A carved frame keeps its cameras' centres.
        let mut carved = f.clone();
        carved.volume = carved
            .volume
            .with_viewpoints(vec![[3500.0, 1200.0, 0.0], [0.0, 1200.0, -3500.0]])
            .unwrap();
        let g = decode(&encode(&carved)).unwrap();
        assert_eq!(g.volume.viewpoints(), carved.volume.viewpoints());
    }

    #[test]
    fn corrupt_and_foreign_texts_are_named() {
        let f = solved();
        let text = encode(&f);
        assert!(matches!(decode("{"), Err(FrameDecodeError::Syntax(_))));
        let other = text.replacen("\"version\":1", "\"version\":9", 1);
        let e = decode(&other).unwrap_err().to_string();
        assert!(e.contains("version 9"), "{e}");
        let mut w: serde_json::Value = serde_json::from_str(&text).unwrap();
        w["model"]["joints"][1]["parent"] = 7.into();
        let e = decode(&w.to_string()).unwrap_err().to_string();
        assert!(e.contains("model joint 1 has parent 7"), "{e}");
        let mut w: serde_json::Value = serde_json::from_str(&text).unwrap();
        w["model"]["branches"][0]["end_joint"] = 999.into();
        assert!(decode(&w.to_string())
            .unwrap_err()
            .to_string()
            .contains("out of range"));
        let mut w: serde_json::Value = serde_json::from_str(&text).unwrap();
        w["voxel_size"] = (-1.0).into();
        assert!(matches!(
            decode(&w.to_string()),
            Err(FrameDecodeError::Corrupt(_))
        ));
        let mut w: serde_json::Value = serde_json::from_str(&text).unwrap();
        w["voxels"] = serde_json::json!([]);
        assert!(decode(&w.to_string())
            .unwrap_err()
            .to_string()
            .contains("no voxels"));
    }
}
