//! The sidecar JSON that accompanies a BVH: the derived skeleton, branch
//! identities, per-frame skeleton curves, flags, tracking quality and the
//! BVH's own forward kinematics (world joint positions in mm), so a user
//! can check the motion against the voxels without a BVH parser. The CLI
//! (`solve`, `capture`, `demo`) and the C ABI (`voxkin_sequence_sidecar`)
//! write the same document.

use crate::sequence::motion::RestPose;
use crate::sequence::ModelAndMotion;
use crate::solver::FrameSolution;
use crate::synth::Up;
use serde_json::{json, Value};

/// What the sidecar keeps of one solved frame (pass 1).
#[derive(Debug, Clone)]
pub struct FrameSummary {
    /// Occupied voxels.
    pub voxels: usize,
    /// Voxels dropped as outside the main component.
    pub dropped_voxels: usize,
    /// Leaves of the skeleton curve.
    pub leaves: usize,
    /// Loops the solver cut.
    pub loops: usize,
    /// The skeleton curve: `{"points", "parents", "kinds"}`.
    pub skeleton_curve: Value,
    /// Per-stage seconds of the solve.
    pub timings: Value,
}

impl FrameSummary {
    /// The summary of a solved frame.
    pub fn of(sol: &FrameSolution) -> FrameSummary {
        FrameSummary {
            voxels: sol.volume.len(),
            dropped_voxels: sol.dropped_voxels,
            leaves: sol.skeleton.leaves().len(),
            loops: sol.loops,
            skeleton_curve: json!({
                "points": sol.skeleton.nodes.iter().map(|n| n.position).collect::<Vec<_>>(),
                "parents": sol.skeleton.nodes.iter().map(|n| n.parent).collect::<Vec<_>>(),
                "kinds": sol.skeleton.nodes.iter().map(|n| n.kind).collect::<Vec<_>>(),
            }),
            timings: json!(sol.timings),
        }
    }
}

/// One frame of the sidecar: its name (file stem) and its pass-1 result,
/// or why it was not solved.
#[derive(Debug, Clone)]
pub struct FrameRecord {
    /// Frame name, e.g. `frame_0007`.
    pub name: String,
    /// The solved frame, or the error that left it unsolved.
    pub result: Result<FrameSummary, String>,
}

/// What the sidecar records besides the frames and the model.
#[derive(Debug, Clone)]
pub struct SidecarMeta {
    /// Frames per second.
    pub fps: f64,
    /// Millimetres per BVH length unit (1 mm, 10 cm, 1000 m).
    pub bvh_mm_per_unit: f64,
    /// Up axis of the input world.
    pub up: Up,
    /// Low-pass cut-off (`None`: unfiltered).
    pub cutoff_hz: Option<f64>,
    /// The BVH's rest pose.
    pub rest_pose: RestPose,
    /// Per-stage wall-clock seconds.
    pub timings: Value,
}

fn units_name(mm_per_unit: f64) -> Value {
    if mm_per_unit == 1.0 {
        json!("mm")
    } else if mm_per_unit == 10.0 {
        json!("cm")
    } else if mm_per_unit == 1000.0 {
        json!("m")
    } else {
        json!(format!("{} mm", crate::text::num(mm_per_unit)))
    }
}

/// The sidecar of a finished sequence; `frames` has one record per frame
/// of `out`'s motion.
pub fn sidecar(frames: &[FrameRecord], out: &ModelAndMotion, meta: &SidecarMeta) -> Value {
    let (model, motion) = (&out.model, &out.motion);
    let frames_json: Vec<Value> = frames
        .iter()
        .zip(&motion.quality)
        .enumerate()
        .map(|(t, (rec, q))| {
            // The BVH's own forward kinematics, in mm: joints and End Sites by name.
            let (pos, ends) = motion.world_positions(t);
            let mut fk = serde_json::Map::new();
            for (j, mj) in motion.joints.iter().enumerate() {
                fk.insert(mj.name.clone(), json!(pos[j]));
                if let Some(e) = ends[j] {
                    fk.insert(format!("{}_end", mj.name), json!(e));
                }
            }
            let mut v = match &rec.result {
                Ok(s) => json!({
                    "file": rec.name, "voxels": s.voxels, "dropped_voxels": s.dropped_voxels,
                    "leaves": s.leaves, "loops": s.loops,
                    "skeleton_curve": s.skeleton_curve, "missing_branches": q.missing_tracks,
                    "interpolated": !q.missing_tracks.is_empty(), "extra_branches": q.extra_branches,
                    "timings_s": s.timings,
                }),
                Err(e) => json!({"file": rec.name, "error": e, "interpolated": true, "unsolved": true}),
            };
            v["joint_positions_mm"] = Value::Object(fk);
            if let Some(f) = out.tracked.as_ref().and_then(|tr| tr.fits.get(t)) {
                v["tracking"] = json!({
                    "fit_cost": f.cost, "coverage": f.coverage,
                    "restarted": f.restarted, "predicted": f.no_data,
                });
            }
            v
        })
        .collect();
    let rest = match meta.rest_pose {
        RestPose::Reference => "reference frame posture",
        RestPose::Mean => "every segment at its mean orientation over the sequence",
    };
    json!({
        "units": "mm",
        "bvh_units": units_name(meta.bvh_mm_per_unit),
        "input_up": match meta.up { Up::Y => "y", Up::Z => "z" },
        "output_up": "y",
        "fps": meta.fps,
        "filter": match meta.cutoff_hz { None => json!(null), Some(c) => json!({"type": "butterworth zero-phase", "order": 4, "cutoff_hz": c}) },
        "rotation_channels": format!("Zrotation Yrotation Xrotation: intrinsic R = Rz*Ry*Rx, degrees, relative to the parent joint frame; rest pose = {rest}"),
        "skeleton": {
            "joints": motion.joints.iter().map(|j| json!({
                "name": j.name, "parent": j.parent, "offset_mm": j.offset, "end_site_mm": j.end_site,
                "branch": j.track_link.map(|t| t.0), "link": j.track_link.map(|t| t.1),
            })).collect::<Vec<_>>(),
            "branches": model.tracks.iter().enumerate().map(|(k, t)| json!({
                "id": k, "parent": t.parent, "leaf": t.is_leaf, "length_mm": t.mean_length,
                "joints_at": t.joints, "seen_in_frames": t.support, "root_body": t.root_body,
            })).collect::<Vec<_>>(),
            "reference_frame": model.reference_frame,
        },
        "tracking": out.tracked.as_ref().map(|tr| json!({
            "capsules": tr.model.capsules.iter().map(|c| json!({
                "joint": tr.model.joints[c.joint].name, "a_mm": c.a, "b_mm": c.b,
                "radius_a_mm": c.ra, "radius_b_mm": c.rb,
            })).collect::<Vec<_>>(),
            "restarted_frames": tr.fits.iter().filter(|f| f.restarted).count(),
            "mean_coverage": tr.fits.iter().map(|f| f.coverage).sum::<f64>() / tr.fits.len().max(1) as f64,
        })),
        "frames": frames_json,
        "timings_s": meta.timings,
    })
}
