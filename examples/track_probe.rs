//! Per-frame view of the tracking pass on one clip of a real BVH motion
//! driving the capsule human: leaf error of pass 3 and of pass 4, the fit
//! cost and coverage, re-seeds; per leaf, its error along and across the
//! model's leaf bone; the inner joints' errors. `VK_POS=t`, `VK_CAPS=t`
//! and `VK_ARM=t` print the joints, the capsules or the arm's voxels of
//! frame `t`. A synthetic preset's name in place of the file runs that
//! preset (FRAMES its length).
//!
//! `cargo run --release --example track_probe FILE.bvh [START_FRACTION] [STEP] [FRAMES] [VOXEL_MM] [SHIFT_MM]`
//! (`SHIFT_MM`: the subject moved by that much along each axis, another
//! phase of the voxel lattice).
use nalgebra::Vector3;
use voxkin::bvh::Bvh;
use voxkin::sequence::motion::Motion;
use voxkin::sequence::{solve_sequence, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::bvh_subject::{subject_from_bvh, BvhUnits};

fn leaf_error(m: &Motion, truth: &[[f64; 3]], leaves: &[usize], t: usize) -> f64 {
    let (_, ends) = m.world_positions(t);
    leaves
        .iter()
        .map(|&l| {
            ends.iter()
                .flatten()
                .map(|e| (Vector3::from(*e) - Vector3::from(truth[l])).norm())
                .fold(f64::INFINITY, f64::min)
        })
        .sum::<f64>()
        / leaves.len() as f64
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let subject = if a[1].ends_with(".bvh") {
        let bvh = Bvh::read(std::path::Path::new(&a[1])).unwrap();
        subject_from_bvh(&bvh, "bvh", BvhUnits::Auto).unwrap().0
    } else {
        voxkin::synth::presets::preset(&a[1], a.get(4).and_then(|s| s.parse().ok()).unwrap_or(240))
            .unwrap()
    };
    let start: f64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    let step: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let frames: usize = a.get(4).and_then(|s| s.parse().ok()).unwrap_or(240);
    let vs: f64 = a.get(5).and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let first = (start * subject.frame_count() as f64) as usize;
    let n = frames.min(subject.frame_count().saturating_sub(first) / step);
    // Another phase of the voxel lattice: the subject moved by SHIFT_MM
    // along each axis.
    let shift: f64 = a.get(6).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    let mut s = subject.resample(first, step, Some(n)).unwrap();
    let moved = nalgebra::Translation3::new(shift, shift, shift);
    for p in s.poses.iter_mut().flatten() {
        *p = moved * *p;
    }
    let vols: Vec<_> = (0..n).map(|t| s.scan(t, vs).unwrap()).collect();
    let params = SequenceParams {
        fps: s.fps,
        // A sparse clip (a large STEP) keeps its filter below Nyquist.
        cutoff_hz: Some((0.4 * s.fps).min(6.0)),
        track: Some(voxkin::sequence::track::TrackParams::default()),
        ..SequenceParams::default()
    };
    let solver = NssParams::default().validate().unwrap();
    let sol = solve_sequence(&vols, &solver, &params).unwrap();
    let tr = sol.tracked.as_ref().unwrap();
    let leaves = s.leaves();
    println!(
        "joints: initial {} tracked {}; reference frame {}; timings {:?}",
        sol.initial.joints.len(),
        tr.model.joints.len(),
        sol.model.reference_frame,
        sol.timings
    );
    for (k, t) in sol.model.tracks.iter().enumerate() {
        println!(
            "  track {k}: parent {:?} leaf {} len {:.0} joints {:?} support {} root_body {}",
            t.parent, t.is_leaf, t.mean_length, t.joints, t.support, t.root_body
        );
    }
    for j in &tr.model.joints {
        let parent = j.parent.map_or("-", |p| tr.model.joints[p].name.as_str());
        let len = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        println!(
            "  joint {:>10} parent {:>10} offset {:6.1} end site {}",
            j.name,
            parent,
            len(j.offset),
            j.end_site.map_or("-".into(), |e| format!("{:.1}", len(e)))
        );
    }
    for c in &tr.model.capsules {
        println!(
            "  capsule on {:>8}: len {:6.1} ra {:5.1} rb {:5.1}",
            tr.model.joints[c.joint].name,
            c.length(),
            c.ra,
            c.rb
        );
    }
    if let Some(t) = std::env::var("VK_POS").ok().and_then(|v| v.parse().ok()) {
        dump_positions(&s, &sol.raw, t);
    }
    // With `VK_CAPS=t`: every capsule of the tracked model posed at frame
    // `t` (axis ends in mm, radii), to see which flesh each one holds.
    if let Some(t) = std::env::var("VK_CAPS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        use voxkin::sequence::track::body::BodyModel;
        let pose = BodyModel::pose_of(&tr.motion, t);
        let world = tr.model.world(&pose);
        for ((a, b), c) in tr.model.capsule_axes(&world).iter().zip(&tr.model.capsules) {
            println!(
                "  capsule {:>12}: {:5.0} {:5.0} {:5.0} -> {:5.0} {:5.0} {:5.0} r {:3.0} {:3.0}",
                tr.model.joints[c.joint].name, a[0], a[1], a[2], b[0], b[1], b[2], c.ra, c.rb
            );
        }
    }
    if let Some(t) = std::env::var("VK_ARM").ok().and_then(|v| v.parse().ok()) {
        dump_arm(&s, tr, t, vs);
    }
    let (mut e0, mut e1) = (0.0, 0.0);
    for t in 0..n {
        let truth = s.joint_positions(t);
        let a = leaf_error(&sol.initial, &truth, &leaves, t) / vs;
        let b = leaf_error(&sol.raw, &truth, &leaves, t) / vs;
        e0 += a;
        e1 += b;
        let f = &tr.fits[t];
        println!(
            "{t:4} pass3 {a:6.2} track {b:6.2} cost {:.3} cov {:.2} {}{} missing {:?}",
            f.cost,
            f.coverage,
            if f.restarted { "R" } else { " " },
            if sol.initial.quality[t].missing_tracks.is_empty() {
                " "
            } else {
                "m"
            },
            sol.initial.quality[t].missing_tracks
        );
    }
    println!(
        "mean: pass3 {:.2} track {:.2}",
        e0 / n as f64,
        e1 / n as f64
    );
    for &l in &leaves {
        let (mut a, mut b) = (0.0, 0.0);
        for t in 0..n {
            let truth = s.joint_positions(t);
            a += leaf_error(&sol.initial, &truth, &[l], t) / vs;
            b += leaf_error(&sol.raw, &truth, &[l], t) / vs;
        }
        println!(
            "  leaf {}: pass3 {:.2} track {:.2}",
            s.joints[l].name,
            a / n as f64,
            b / n as f64
        );
    }
    print_inner_joint_errors(&s, &sol.raw, vs);
    print_leaf_error_split(&s, &sol.raw, vs);
}

/// Per true leaf, the mean over frames of its nearest End Site's error
/// split along the model's leaf bone (its joint to the End Site; positive:
/// beyond the true leaf) and across it (voxels): a systematic End Site
/// length shows as an along error in every clip, a limb tracked or built
/// wrong (a foot missing, a forearm on the trunk) as large errors in some.
fn print_leaf_error_split(s: &voxkin::synth::Subject, m: &Motion, vs: f64) {
    for l in s.leaves() {
        let (mut along, mut across, mut n) = (0.0, 0.0, 0.0);
        for t in 0..m.frame_count() {
            let truth = Vector3::from(s.joint_positions(t)[l]);
            let (pos, ends) = m.world_positions(t);
            let nearest = ends
                .iter()
                .enumerate()
                .filter_map(|(j, e)| e.map(|e| (j, Vector3::from(e))))
                .min_by(|a, b| (a.1 - truth).norm().total_cmp(&(b.1 - truth).norm()));
            let Some((j, e)) = nearest else { continue };
            let Some(u) = (e - Vector3::from(pos[j])).try_normalize(1e-9) else {
                continue;
            };
            let d = e - truth;
            along += d.dot(&u);
            across += (d - u * d.dot(&u)).norm();
            n += 1.0;
        }
        if n > 0.0 {
            println!(
                "  leaf {} error along its bone {:.2}, across {:.2}",
                s.joints[l].name,
                along / n / vs,
                across / n / vs
            );
        }
    }
}

/// Mean distance (voxels) of each inner joint of the truth (one with
/// children, the root left out) from the nearest joint of the tracked
/// motion: how far the model's articulations sit from the body's.
fn print_inner_joint_errors(s: &voxkin::synth::Subject, m: &Motion, vs: f64) {
    let children = s.children();
    let n = m.frame_count();
    let inner: Vec<usize> = (0..s.joints.len())
        .filter(|&j| s.joints[j].parent.is_some() && !children[j].is_empty())
        .collect();
    let mut sum = vec![0.0; inner.len()];
    for t in 0..n {
        let truth = s.joint_positions(t);
        let (pos, _) = m.world_positions(t);
        for (k, &j) in inner.iter().enumerate() {
            let x = Vector3::from(truth[j]);
            sum[k] += pos
                .iter()
                .map(|p| (Vector3::from(*p) - x).norm())
                .fold(f64::INFINITY, f64::min)
                / vs;
        }
    }
    let line: Vec<String> = inner
        .iter()
        .zip(&sum)
        .map(|(&j, e)| format!("{} {:.2}", s.joints[j].name, e / n as f64))
        .collect();
    println!("  inner joints: {}", line.join(", "));
}

/// With `VK_POS=t`: the truth's joints and the tracked motion's joints and
/// End Sites at frame `t` (mm, Y up), to see where a wrong model attaches.
#[allow(dead_code)]
fn dump_positions(s: &voxkin::synth::Subject, m: &Motion, t: usize) {
    let truth = s.joint_positions(t);
    for (j, p) in s.joints.iter().zip(&truth) {
        println!(
            "  truth {:>12} {:7.0} {:7.0} {:7.0}",
            j.name, p[0], p[1], p[2]
        );
    }
    let (pos, ends) = m.world_positions(t);
    for (i, j) in m.joints.iter().enumerate() {
        let p = pos[i];
        print!(
            "  model {:>12} {:7.0} {:7.0} {:7.0}",
            j.name, p[0], p[1], p[2]
        );
        if let Some(e) = ends[i] {
            print!("  end {:7.0} {:7.0} {:7.0}", e[0], e[1], e[2]);
        }
        println!();
    }
}

/// With `VK_ARM=t`: the surface voxels within 70 mm of the truth's
/// `lShldr`–`lForeArm`–`lHand` chain at frame `t`, by the tracked joint
/// whose capsule surface is nearest, with the mean signed distance (voxels).
#[allow(dead_code)]
fn dump_arm(s: &voxkin::synth::Subject, tr: &voxkin::sequence::track::Tracked, t: usize, vs: f64) {
    use voxkin::sequence::track::body::{segment_parameter, BodyModel};
    let truth = s.joint_positions(t);
    let idx = |n: &str| s.joints.iter().position(|j| j.name == n);
    let (Some(a), Some(b), Some(c)) = (idx("lShldr"), idx("lForeArm"), idx("lHand")) else {
        return;
    };
    let segs = [(truth[a], truth[b]), (truth[b], truth[c])];
    let vol = s.scan(t, vs).unwrap();
    let data = voxkin::sequence::track::surface_data(&vol, |x| x);
    let pose = BodyModel::pose_of(&tr.motion, t);
    let world = tr.model.world(&pose);
    let axes = tr.model.capsule_axes(&world);
    let mut by: std::collections::BTreeMap<String, (usize, f64)> = Default::default();
    for x in &data.points {
        let near_arm = segs.iter().any(|(p, q)| {
            let (p, q) = (Vector3::from(*p), Vector3::from(*q));
            let pq = q - p;
            let u = segment_parameter(x, &p, &pq, pq.norm_squared());
            (x - (p + pq * u)).norm() < 70.0
        });
        if !near_arm {
            continue;
        }
        let mut best = (f64::INFINITY, 0usize);
        for ((p, q), cap) in axes.iter().zip(&tr.model.capsules) {
            let pq = q - p;
            let u = segment_parameter(x, p, &pq, pq.norm_squared());
            let sd = (x - (p + pq * u)).norm() - (cap.ra + (cap.rb - cap.ra) * u);
            if sd < best.0 {
                best = (sd, cap.joint);
            }
        }
        let e = by
            .entry(tr.model.joints[best.1].name.clone())
            .or_insert((0, 0.0));
        e.0 += 1;
        e.1 += best.0 / vs;
    }
    for (k, (n, d)) in by {
        println!(
            "  arm voxels on {k}: {n}, mean signed distance {:.2} voxels",
            d / n as f64
        );
    }
}
