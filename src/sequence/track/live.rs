//! Live tracking: a body model in, one frame's voxels per call, the pose
//! out, with no look-ahead (a capture rig's loop).
//!
//! Frame `t` is fitted ([`super::fit::fit_pose`]) from the better of the
//! constant-velocity prediction `2 p(t-1) - p(t-2)` (also the fit's
//! temporal prior) and the previous pose moved with the voxels' centroid;
//! the first frame, and any frame whose fit explains less than half of
//! the surface voxels, is (re-)acquired by [`super::acquire_pose`] and
//! the lower-cost fit kept (`restarted`). A frame with no voxels gets the
//! prediction (`no_data`) and does not move the history.

use super::body::{BodyModel, Pose};
use super::fit::{fit_pose, FrameData};
use super::{acquire_pose, pose_cost, FrameFit, TrackParams};
use nalgebra::{UnitQuaternion, Vector3};

/// The options of a live tracker handle (the C ABI's
/// `voxkin_tracker_set_option`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LiveOptions {
    /// Up axis of the volumes passed in; positions come out Y-up.
    pub up: crate::synth::Up,
}

impl crate::options::Options for LiveOptions {
    const TABLE: &'static str = "tracker";

    fn table() -> &'static [crate::options::OptionSpec<Self>] {
        use crate::options::{parsed, OptionSpec};
        const T: &[OptionSpec<LiveOptions>] = &[OptionSpec {
            key: "up",
            values: "y | z",
            help: "up axis of the volumes tracked (positions come out Y-up)",
            cli: true,
            get: |p| p.up.to_string(),
            set: |p, v| {
                p.up = parsed(v)?;
                Ok(())
            },
        }];
        T
    }

    fn check(&self) -> Result<(), String> {
        Ok(())
    }
}

/// One tracked frame.
#[derive(Debug, Clone)]
pub struct LiveFrame {
    /// The fitted pose (root position, local rotations).
    pub pose: Pose,
    /// Fit quality.
    pub fit: FrameFit,
    /// World joint positions (mm, the model's Y-up world).
    pub positions: Vec<Vector3<f64>>,
}

/// Tracks one model frame by frame (one thread at a time).
#[derive(Debug, Clone)]
pub struct LiveTracker {
    model: BodyModel,
    chains: Vec<Vec<usize>>,
    params: TrackParams,
    /// The last two fitted poses (newest first) and the last centroid.
    history: Vec<Pose>,
    centroid: Option<Vector3<f64>>,
}

fn centroid(d: &FrameData) -> Vector3<f64> {
    d.points.iter().sum::<Vector3<f64>>() / d.points.len().max(1) as f64
}

impl LiveTracker {
    /// A tracker of `model` (checked) with `params`.
    pub fn new(model: BodyModel, params: TrackParams) -> Result<LiveTracker, String> {
        model.validate()?;
        params.validate()?;
        Ok(LiveTracker {
            chains: model.chains(),
            model,
            params,
            history: Vec::new(),
            centroid: None,
        })
    }

    /// The tracked model.
    pub fn model(&self) -> &BodyModel {
        &self.model
    }

    /// Forgets the previous frames: the next one is acquired afresh.
    pub fn reset(&mut self) {
        self.history.clear();
        self.centroid = None;
    }

    /// Tracks the next frame's surface voxels.
    pub fn track(&mut self, d: &FrameData) -> LiveFrame {
        let fp = &self.params.fit;
        let prediction = match self.history.as_slice() {
            [a, b, ..] => Some(Pose::extrapolate(a, b)),
            [a] => Some(a.clone()),
            [] => None,
        };
        if d.points.is_empty() {
            let pose = prediction
                .unwrap_or_else(|| Pose::rest(self.model.joint_count(), Vector3::zeros()));
            return self.frame(
                pose,
                FrameFit {
                    no_data: true,
                    ..FrameFit::default()
                },
            );
        }
        let mut starts: Vec<Pose> = Vec::new();
        if let Some(p) = &prediction {
            starts.push(p.clone());
        }
        if let (Some(p), Some(c)) = (self.history.first(), self.centroid) {
            let mut q = p.clone();
            q.root += centroid(d) - c;
            starts.push(q);
        }
        let best_start = starts
            .into_iter()
            .map(|s| (pose_cost(&self.model, &s, d, fp), s))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, s)| s);
        let mut restarted = false;
        let mut r = match &best_start {
            Some(s) => fit_pose(&self.model, &self.chains, d, s, prediction.as_ref(), fp),
            None => self.acquire(d),
        };
        if best_start.is_some() && r.coverage < 0.5 {
            let again = self.acquire(d);
            if again.cost < r.cost {
                r = again;
                restarted = true;
            }
        }
        self.history.insert(0, r.pose.clone());
        self.history.truncate(2);
        self.centroid = Some(centroid(d));
        let fit = FrameFit {
            cost: r.cost,
            coverage: r.coverage,
            restarted,
            no_data: false,
        };
        self.frame(r.pose, fit)
    }

    fn acquire(&self, d: &FrameData) -> super::fit::FitResult {
        acquire_pose(&self.model, &self.chains, d, &self.params.fit)
    }

    fn frame(&self, pose: Pose, fit: FrameFit) -> LiveFrame {
        let positions = self.model.world(&pose).positions;
        LiveFrame {
            pose,
            fit,
            positions,
        }
    }

    /// Local rotation of every joint in `frame` (the root's is its world
    /// rotation).
    pub fn rotations(frame: &LiveFrame) -> &[UnitQuaternion<f64>] {
        &frame.pose.local
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::{frame_data, solve_sequence, SequenceParams};
    use crate::solver::NssParams;
    use crate::synth::Up;

    #[test]
    fn live_tracking_follows_the_batch_track_of_the_same_take() {
        let s = crate::synth::presets::preset("human_waving", 24).unwrap();
        let vols: Vec<_> = (0..24).map(|t| s.scan(t, 20.0).unwrap()).collect();
        let solver = NssParams::default().validate().unwrap();
        let sol = solve_sequence(&vols, &solver, &SequenceParams::default()).unwrap();
        let tracked = sol.tracked.as_ref().unwrap();
        let mut live = LiveTracker::new(tracked.model.clone(), TrackParams::default()).unwrap();
        let mut worst: f64 = 0.0;
        for (t, v) in vols.iter().enumerate() {
            let f = live.track(&frame_data(v, Up::Y));
            assert!(!f.fit.no_data);
            let (batch, _) = tracked.motion.world_positions(t);
            let mean = f
                .positions
                .iter()
                .zip(&batch)
                .map(|(a, b)| (a - Vector3::from(*b)).norm())
                .sum::<f64>()
                / batch.len() as f64;
            assert!(
                f.fit.coverage > tracked.fits[t].coverage - 0.02,
                "frame {t}: coverage {} against the batch's {}",
                f.fit.coverage,
                tracked.fits[t].coverage
            );
            worst = worst.max(mean);
        }
        // Within a fifth of a voxel of the batch tracker, which also sees
        // the future (measured: 1.2 mm).
        assert!(worst < 4.0, "worst mean joint distance {worst:.1} mm");
        // An empty frame: the prediction, flagged.
        let empty = FrameData {
            points: Vec::new(),
            voxel_size: 20.0,
            viewpoints: Vec::new(),
            rays: Default::default(),
        };
        let f = live.track(&empty);
        assert!(f.fit.no_data);
        assert_eq!(f.positions.len(), tracked.model.joint_count());
        live.reset();
        let f = live.track(&frame_data(&vols[10], Up::Y));
        assert!(f.fit.coverage > 0.7, "re-acquired after a reset");
    }
}
