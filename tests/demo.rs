//! `voxkin demo`: the built-in capture runs end to end, its BVH re-imports,
//! and the error it reports is the one recomputed here from the files it
//! wrote (the BVH through the parser, the truth from truth.json).

use nalgebra::{Point3, Vector3};
use std::path::Path;
use std::process::Command;
use voxkin::bvh::Bvh;

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

/// Mean over frames of each true terminal's distance to the nearest End
/// Site of the re-imported BVH (mm).
fn end_effector_error(bvh: &Bvh, truth: &serde_json::Value) -> Vec<f64> {
    let mm = 1000.0; // the demo writes metres
    let leaves: Vec<usize> = truth["leaves"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let frames = truth["frames"].as_array().unwrap();
    assert_eq!(
        frames.len(),
        bvh.frame_count,
        "one BVH frame per truth frame"
    );
    let mut err = vec![0.0; leaves.len()];
    for (f, tf) in frames.iter().enumerate() {
        let world = bvh.world_transforms(f);
        let ends: Vec<Vector3<f64>> = bvh
            .joints
            .iter()
            .enumerate()
            .filter_map(|(j, joint)| {
                joint
                    .end_site
                    .map(|e| (world[j] * Point3::from(e)).coords * mm)
            })
            .collect();
        for (k, &l) in leaves.iter().enumerate() {
            let p: Vec<f64> = tf["joints"][l]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let p = Vector3::new(p[0], p[1], p[2]);
            let d = ends
                .iter()
                .map(|e| (e - p).norm())
                .fold(f64::INFINITY, f64::min);
            err[k] += d / frames.len() as f64;
        }
    }
    err
}

#[test]
fn demo_runs_and_reports_the_error_its_files_show() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let run = Command::new(env!("CARGO_BIN_EXE_voxkin"))
        .args(["demo", "--frames", "30", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "demo failed: {stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    println!("{stdout}");
    assert!(stdout.contains("end effectors"), "summary printed");
    let summary = read_json(&out.join("summary.json"));
    let subjects = summary["subjects"].as_array().unwrap();
    assert_eq!(subjects.len(), 2, "a human and a non-human subject");
    let voxel = summary["voxel_mm"].as_f64().unwrap();
    for s in subjects {
        let folder = out.join(s["folder"].as_str().unwrap());
        let bvh = Bvh::read(&folder.join("motion.bvh")).unwrap();
        let truth = read_json(&folder.join("truth.json"));
        let err = end_effector_error(&bvh, &truth);
        let mean = err.iter().sum::<f64>() / err.len() as f64;
        let reported = s["mean_end_effector_mm"].as_f64().unwrap();
        println!(
            "{}: end effectors {mean:.2} mm recomputed, {reported:.2} mm reported",
            s["folder"]
        );
        // The BVH holds 6 decimals of metres: the two agree to far
        // better than a millimetre.
        assert!(
            (mean - reported).abs() < 0.05,
            "reported {reported} mm, the files give {mean} mm"
        );
        for (k, r) in s["evaluation"]["end_effectors"]
            .as_array()
            .unwrap()
            .iter()
            .enumerate()
        {
            assert!((r["mean_mm"].as_f64().unwrap() - err[k]).abs() < 0.05);
        }
        assert!(
            mean < 2.0 * voxel,
            "{}: end effectors {mean} mm from the truth",
            s["folder"]
        );
        let ends = bvh.joints.iter().filter(|j| j.end_site.is_some()).count();
        assert_eq!(
            ends,
            truth["leaves"].as_array().unwrap().len(),
            "one End Site per true terminal"
        );
        assert_eq!(
            s["evaluation"]["found_terminals"].as_u64().unwrap() as usize,
            ends
        );
        // Every figure the index lists is a PNG of the stated size, and not blank.
        let index = read_json(&folder.join("figures/index.json"));
        let figures = index.as_array().unwrap();
        let volumes = figures
            .iter()
            .filter(|f| f["file"].as_str().unwrap().ends_with("_volume.png"))
            .count();
        assert!(volumes >= 2, "volume figures of chosen frames");
        assert!(figures.iter().any(|f| f["file"] == "quality.png"));
        for f in figures {
            let path = folder.join("figures").join(f["file"].as_str().unwrap());
            let img = image::open(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
                .to_rgb8();
            assert_eq!(
                (img.width() as u64, img.height() as u64),
                (f["width"].as_u64().unwrap(), f["height"].as_u64().unwrap()),
                "{}",
                path.display()
            );
            let first = *img.get_pixel(0, 0);
            let drawn = img.pixels().filter(|p| **p != first).count();
            assert!(
                drawn > 2000,
                "{}: only {drawn} pixels drawn",
                path.display()
            );
        }
        let sidecar = read_json(&folder.join("motion.json"));
        assert_eq!(voxkin::fsutil::written_by(&out).as_deref(), Some("demo"));
        assert_eq!(sidecar["frames"].as_array().unwrap().len(), bvh.frame_count);
    }
}

#[test]
fn demo_refuses_a_folder_of_other_files() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("mine.txt"), "keep").unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_voxkin"))
        .args(["demo", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("not empty"), "{err}");
    assert_eq!(
        std::fs::read_to_string(dir.path().join("mine.txt")).unwrap(),
        "keep"
    );
}

#[test]
fn the_demo_runs_again_into_its_own_folder_but_not_into_another_commands() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d");
    let demo = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_voxkin"))
            .args(["demo", "--frames", "12", "--quiet", "--out"])
            .arg(&out)
            .args(extra)
            .output()
            .unwrap()
    };
    assert!(demo(&[]).status.success());
    assert!(
        demo(&[]).status.success(),
        "an earlier demo's folder is replaced"
    );
    // A folder another command wrote needs --force.
    let synth = dir.path().join("s");
    let ok = Command::new(env!("CARGO_BIN_EXE_voxkin"))
        .args([
            "synth",
            "--preset",
            "chain5",
            "--voxel-size",
            "40",
            "--frames",
            "3",
            "--quiet",
            "--out",
        ])
        .arg(&synth)
        .status()
        .unwrap();
    assert!(ok.success());
    let r = Command::new(env!("CARGO_BIN_EXE_voxkin"))
        .args(["demo", "--frames", "12", "--quiet", "--out"])
        .arg(&synth)
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--force"));
}
