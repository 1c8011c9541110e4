//! Solves preset frames and prints leaf counts and timings (development aid).
use voxkin::solver::NssParams;
use voxkin::synth::presets::preset;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map(String::as_str).unwrap_or("human_waving");
    let vs: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let frames: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(60);
    let s = if name.ends_with(".bvh") {
        let bvh = voxkin::bvh::Bvh::read(std::path::Path::new(name)).unwrap();
        let (subj, _) = voxkin::synth::bvh_subject::subject_from_bvh(
            &bvh,
            "bvh",
            voxkin::synth::bvh_subject::BvhUnits::Auto,
        )
        .unwrap();
        let step = (subj.frame_count() / frames).max(1);
        subj.resample(1, step, Some(frames)).unwrap()
    } else {
        preset(name, frames).unwrap()
    };
    let frames = s.frame_count();
    let (mut apart, mut apart_ok, mut touch_ok) = (0, 0, 0);
    let seed: u64 = std::env::var("VK_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let noise = if std::env::var("VK_NOISE").is_ok() {
        voxkin::synth::noise::NoiseSpec {
            seed,
            ..voxkin::synth::noise::NoiseSpec::default()
        }
    } else {
        voxkin::synth::noise::NoiseSpec::none()
    };
    let isomap = match std::env::var("VK_L").ok().and_then(|v| v.parse().ok()) {
        Some(l) => voxkin::solver::IsomapMethod::Landmark(l),
        None => voxkin::solver::IsomapMethod::Auto,
    };
    let min_branch_shells = std::env::var("VK_PRUNE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let solver = NssParams {
        isomap,
        min_branch_shells,
        ..NssParams::default()
    }
    .validate()
    .unwrap();
    let want = s.leaves().len();
    let mut ok = 0;
    for t in 0..frames {
        let v = noise.apply(&s.scan(t, vs).unwrap(), t as u64);
        let sol = solver.solve(&v).unwrap();
        let leaves = sol.skeleton.leaves().len();
        if leaves == want {
            ok += 1;
        }
        if s.clearance(t) > 2.0 * vs {
            apart += 1;
            apart_ok += usize::from(leaves == want);
        } else {
            touch_ok += usize::from(leaves == want);
        }
        let tm = sol.timings;
        if leaves != want && std::env::var("VK_DESC").is_ok() {
            describe(&sol);
        }
        if t < 1 || leaves != want {
            println!(
                "{name} t={t} dropped={} voxels={} leaves={leaves} want={want} nodes={} joints={} loops={} ms: graph {:.2} iso {:.2} shells {:.2} skel {:.2}",
                sol.dropped_voxels, v.len(), sol.skeleton.nodes.len(), sol.model.joints.len(), sol.loops,
                tm.graph * 1e3, tm.isomap * 1e3, tm.shells * 1e3, tm.skeleton * 1e3
            );
        }
    }
    println!("{name} @ {vs} mm: {ok}/{frames} frames with {want} leaves; limbs apart {apart_ok}/{apart}, touching {touch_ok}/{}", frames - apart);
}

#[allow(dead_code)]
pub fn describe(sol: &voxkin::solver::FrameSolution) {
    let sk = &sol.skeleton;
    for path in sk.leaf_branches() {
        let top = *path.last().unwrap();
        let j = sk.nodes[top].parent.unwrap();
        let leaf = &sk.nodes[path[0]];
        let d: f64 = (0..3)
            .map(|a| (leaf.position[a] - sk.nodes[j].position[a]).powi(2))
            .sum::<f64>()
            .sqrt();
        println!(
            "   leaf shell {} junction {} (shell {}, kind {:?}) nodes {} extent {:.0} mm voxels {}",
            leaf.shell,
            j,
            sk.nodes[j].shell,
            sk.nodes[j].kind,
            path.len(),
            d,
            path.iter()
                .map(|&n| sk.nodes[n].voxels.len())
                .sum::<usize>()
        );
    }
}
