//! Evaluates the sequence pipeline against synthetic ground truth (development aid).
use nalgebra::Vector3;
use voxkin::sequence::{solve_sequence, SequenceParams};
use voxkin::solver::NssParams;
use voxkin::synth::presets::preset;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map(String::as_str).unwrap_or("human_waving");
    let vs: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let n: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(60);
    let s = if name.ends_with(".bvh") {
        let bvh = voxkin::bvh::Bvh::read(std::path::Path::new(name)).unwrap();
        let (subj, _) = voxkin::synth::bvh_subject::subject_from_bvh(
            &bvh,
            "bvh",
            voxkin::synth::bvh_subject::BvhUnits::Auto,
        )
        .unwrap();
        let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
        let step = env("VK_STEP").map_or((subj.frame_count() / n).max(1), |v| v as usize);
        // VK_START: first frame as a fraction of the file.
        let start = env("VK_START").map_or(1, |f| (f * subj.frame_count() as f64) as usize);
        let n = n.min((subj.frame_count() - start) / step);
        subj.resample(start, step, Some(n)).unwrap()
    } else {
        preset(name, n).unwrap()
    };
    let n = s.frame_count();
    let noise = if std::env::var("VK_NOISE").is_ok() {
        voxkin::synth::noise::NoiseSpec {
            seed: std::env::var("VK_SEED")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(1),
            ..voxkin::synth::noise::NoiseSpec::default()
        }
    } else {
        voxkin::synth::noise::NoiseSpec::none()
    };
    let vols: Vec<_> = (0..n)
        .map(|t| noise.apply(&s.scan(t, vs).unwrap(), t as u64))
        .collect();
    let solver = NssParams::default().validate().unwrap();
    let mut params = SequenceParams {
        fps: s.fps,
        ..SequenceParams::default()
    };
    if let Some(v) = std::env::var("VK_MINSUP").ok().and_then(|v| v.parse().ok()) {
        params.normalise.min_support = v;
    }
    let sol = solve_sequence(&vols, &solver, &params).unwrap();
    let m = &sol.motion;
    println!(
        "{name}: {} joints, {} tracks, ref frame {}",
        m.joints.len(),
        sol.model.tracks.len(),
        sol.model.reference_frame
    );
    for (k, t) in sol.model.tracks.iter().enumerate() {
        println!(
            "  track {k}: parent {:?} leaf {} len {:.0} links {:.2} joints {:?} support {} body {}",
            t.parent,
            t.is_leaf,
            t.mean_length,
            t.mean_links,
            t.joints
                .iter()
                .map(|x| (x * 100.0).round() / 100.0)
                .collect::<Vec<_>>(),
            t.support,
            t.root_body
        );
    }
    if let Ok(jn) = std::env::var("VK_JOINT") {
        let j = s.joints.iter().position(|x| x.name == jn).unwrap();
        for (k, tr) in sol.model.tracks.iter().enumerate() {
            let (mut su, mut sd, mut c) = (0.0, 0.0, 0);
            for t in 0..n {
                let (Some(b), Some(fm)) = (sol.model.branch_of[t][k], sol.frame_models[t].as_ref())
                else {
                    continue;
                };
                let pts = &fm.branches[b].points;
                let truth = Vector3::from(s.joint_positions(t)[j]);
                let (u, d) = (0..=200)
                    .map(|i| {
                        let u = i as f64 / 200.0;
                        (
                            u,
                            (Vector3::from(voxkin::sequence::normalise::track_point(
                                pts,
                                u,
                                tr.is_leaf,
                                tr.mean_length,
                            )) - truth)
                                .norm(),
                        )
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap();
                su += u;
                sd += d;
                c += 1;
            }
            if c > 0 && sd / (c as f64) < 80.0 {
                println!(
                    "  {jn} on track {k}: mean best u {:.3}, lateral {:.1} mm; model joints {:?}",
                    su / c as f64,
                    sd / c as f64,
                    tr.joints
                );
            }
        }
    }
    if let Ok(k) = std::env::var("VK_PROF").map(|v| v.parse::<usize>().unwrap()) {
        let tr = &sol.model.tracks[k];
        let frames: Vec<voxkin::model::FrameModel> = sol
            .frame_models
            .iter()
            .map(|f| f.clone().unwrap_or_default())
            .collect();
        let seen: Vec<(usize, usize)> = (0..n)
            .filter_map(|t| sol.model.branch_of[t][k].map(|b| (t, b)))
            .collect();
        let prof = voxkin::sequence::normalise::rotation_profile(
            &seen,
            &frames,
            1.0 / 6.0,
            60,
            tr.is_leaf,
            tr.mean_length,
        );
        for (u, v) in prof {
            if (0.35..0.75).contains(&u) {
                println!("  prof u {u:.3} {v:.1}");
            }
        }
    }
    if std::env::var("VK_EXIT").is_ok() {
        for (k, _) in sol.model.tracks.iter().enumerate() {
            let ex: Vec<f64> = (0..n)
                .filter_map(|t| {
                    let b = sol.model.branch_of[t][k]?;
                    Some(
                        sol.frame_models[t].as_ref()?.branches[b].exit
                            * sol.frame_models[t].as_ref()?.branches[b].length,
                    )
                })
                .collect();
            let m = ex.iter().sum::<f64>() / ex.len().max(1) as f64;
            println!("  track {k}: mean exit distance {m:.0} mm");
        }
    }
    if std::env::var("VK_DBG").is_ok() {
        debug_frame0(&sol, &s.joint_positions(0));
        debug_points(
            &sol,
            &s.joint_positions(0),
            &s.joints.iter().map(|j| j.name.clone()).collect::<Vec<_>>(),
        );
    }
    // Leaf errors: each true terminal to its nearest End Site, mean over frames.
    let leaves = s.leaves();
    let mut errs = vec![0.0; leaves.len()];
    for t in 0..n {
        let truth = s.joint_positions(t);
        let (_, ends) = m.world_positions(t);
        let ends: Vec<[f64; 3]> = ends.into_iter().flatten().collect();
        for (i, &l) in leaves.iter().enumerate() {
            let d = ends
                .iter()
                .map(|e| (Vector3::from(*e) - Vector3::from(truth[l])).norm())
                .fold(f64::INFINITY, f64::min);
            errs[i] += d / n as f64;
        }
    }
    if std::env::var("VK_ASSIGN").is_ok() {
        for t in 0..n.min(40) {
            let fm = sol.frame_models[t].as_ref();
            let nb = fm.map_or(0, |f| f.branches.len());
            let desc: Vec<String> = fm
                .map(|f| {
                    f.branches
                        .iter()
                        .map(|b| {
                            format!(
                                "{:.0}{}",
                                b.length,
                                if b.parent_branch.is_some() { "c" } else { "r" }
                            )
                        })
                        .collect()
                })
                .unwrap_or_default();
            println!(
                "    t={t} branches {nb} {:?} tracks {:?}",
                desc, sol.model.branch_of[t]
            );
        }
    }
    if let Some(t) = std::env::var("VK_T")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        let truth = s.joint_positions(t);
        let (pos, ends) = m.world_positions(t);
        let r = |p: [f64; 3]| p.map(|x| x.round());
        println!("  t={t}: root ours {:?} truth {:?}", r(pos[0]), r(truth[0]));
        for &l in &leaves {
            println!("    truth {:>12} {:?}", s.joints[l].name, r(truth[l]));
        }
        for (j, e) in ends.iter().enumerate() {
            if let Some(e) = e {
                println!("    ours {:>12} {:?}", m.joints[j].name, r(*e));
            }
        }
        if let Some(fm) = sol.frame_models[t].as_ref() {
            for (i, b) in fm.branches.iter().enumerate() {
                println!(
                    "    branch {i}: {:?} -> {:?}",
                    r(b.points[0]),
                    r(*b.points.last().unwrap())
                );
            }
        }
    }
    if std::env::var("VK_IDS").is_ok() {
        for t in 0..n {
            let truth = s.joint_positions(t);
            let ids: Vec<String> = (0..sol.model.tracks.len())
                .map(|k| {
                    let (Some(b), Some(fm)) =
                        (sol.model.branch_of[t][k], sol.frame_models[t].as_ref())
                    else {
                        return "-".into();
                    };
                    let e = Vector3::from(*fm.branches[b].points.last().unwrap());
                    let l = leaves
                        .iter()
                        .min_by(|&&a, &&b| {
                            (Vector3::from(truth[a]) - e)
                                .norm()
                                .total_cmp(&(Vector3::from(truth[b]) - e).norm())
                        })
                        .unwrap();
                    s.joints[*l].name.clone()
                })
                .collect();
            println!("    t={t} {}", ids.join(" "));
        }
    }
    if std::env::var("VK_ROOTERR").is_ok() {
        let r = sol.model.reference_frame;
        let e: Vec<String> = (0..n)
            .map(|t| {
                let truth = s.poses[t][0].rotation * s.poses[r][0].rotation.inverse();
                let p = Vector3::from(m.root_positions[t]) - Vector3::from(s.joint_positions(t)[0]);
                format!(
                    "{:.0}/{:.0}/{:.0}/{:.0}",
                    m.rotations[t][0].angle_to(&truth).to_degrees(),
                    truth.angle().to_degrees(),
                    m.rotations[t][0].angle().to_degrees(),
                    p.norm()
                )
            })
            .collect();
        println!("  root error deg/mm: {}", e.join(" "));
    }
    if std::env::var("VK_SPLIT").is_ok() {
        let (mut ea, mut na, mut ec, mut nc) = (0.0, 0, 0.0, 0);
        for t in 0..n {
            let truth = s.joint_positions(t);
            let (_, ends) = m.world_positions(t);
            let ends: Vec<[f64; 3]> = ends.into_iter().flatten().collect();
            let e: f64 = leaves
                .iter()
                .map(|&l| {
                    ends.iter()
                        .map(|e| (Vector3::from(*e) - Vector3::from(truth[l])).norm())
                        .fold(f64::INFINITY, f64::min)
                })
                .sum::<f64>()
                / leaves.len() as f64;
            let nl = sol.frames[t]
                .as_ref()
                .map(|f| f.skeleton.leaves().len())
                .unwrap_or(0);
            if s.clearance(t) > 2.0 * vs {
                ea += e;
                na += 1;
            } else {
                ec += e;
                nc += 1;
            }
            if std::env::var("VK_FRAMES").is_ok() {
                println!(
                    "    t={t} err {e:.0} apart {} leaves {nl} missing {:?}",
                    s.clearance(t) > 2.0 * vs,
                    m.quality[t].missing_tracks
                );
            }
        }
        println!(
            "  apart frames {na}: mean leaf error {:.1} mm; contact frames {nc}: {:.1} mm",
            ea / na.max(1) as f64,
            ec / nc.max(1) as f64
        );
    }
    for (i, &l) in leaves.iter().enumerate() {
        println!(
            "  leaf {:>10}: mean error {:.1} mm ({:.2} voxels)",
            s.joints[l].name,
            errs[i],
            errs[i] / vs
        );
    }
    // Moving true joints: variation of local rotation > 20 deg, nearest model joint distance (mean).
    for (j, tj) in s.joints.iter().enumerate() {
        let Some(p) = tj.parent else { continue };
        let _ = p;
        let rel = |t: usize| {
            let x = s.poses[t][j].rotation;
            let par = tj
                .parent
                .map(|p| s.poses[t][p].rotation)
                .unwrap_or_default();
            par.inverse() * x
        };
        let var = (0..n)
            .map(|t| rel(t).angle_to(&rel(0)).to_degrees())
            .fold(0.0, f64::max);
        if var <= 20.0 || s.children()[j].is_empty() {
            continue;
        }
        let mut md = 0.0;
        for t in 0..n {
            let truth = s.joint_positions(t);
            let (pos, _) = m.world_positions(t);
            md += pos
                .iter()
                .map(|q| (Vector3::from(*q) - Vector3::from(truth[j])).norm())
                .fold(f64::INFINITY, f64::min)
                / n as f64;
        }
        println!(
            "  moving joint {:>10} (var {:.0} deg): nearest model joint {:.1} mm ({:.2} voxels)",
            tj.name,
            var,
            md,
            md / vs
        );
    }
}
#[allow(dead_code)]
fn debug_frame0(sol: &voxkin::sequence::SequenceSolution, truth: &[[f64; 3]]) {
    let fm = sol.frame_models[0].as_ref().unwrap();
    for (i, b) in fm.branches.iter().enumerate() {
        let e = b.points.last().unwrap();
        let d = truth
            .iter()
            .map(|t| ((t[0] - e[0]).powi(2) + (t[1] - e[1]).powi(2) + (t[2] - e[2]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        println!(
            "  frame0 branch {i}: {} points, end {:?}, nearest truth joint {:.1} mm",
            b.points.len(),
            e.map(|x| x.round()),
            d
        );
    }
}
#[allow(dead_code)]
pub fn debug_points(
    sol: &voxkin::sequence::SequenceSolution,
    truth: &[[f64; 3]],
    names: &[String],
) {
    let fm = sol.frame_models[0].as_ref().unwrap();
    for (i, b) in fm.branches.iter().enumerate() {
        let s: Vec<String> = b
            .points
            .iter()
            .take(6)
            .map(|p| {
                let (k, d) = truth
                    .iter()
                    .enumerate()
                    .map(|(k, t)| {
                        (
                            k,
                            ((t[0] - p[0]).powi(2) + (t[1] - p[1]).powi(2) + (t[2] - p[2]).powi(2))
                                .sqrt(),
                        )
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap();
                format!("{}:{:.0}", names[k], d)
            })
            .collect();
        println!("  branch {i} first points nearest truth: {}", s.join(" "));
    }
}
