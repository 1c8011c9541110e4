//! The `voxkin` command line: exit codes, error lines, negative numbers,
//! atomic outputs.

use std::path::Path;
use std::process::Command;

fn voxkin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_voxkin"))
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = voxkin().args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn synth_writes_frames_and_truth() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("seq");
    let (ok, _, err) = run(&[
        "synth",
        "--preset",
        "hexapod_walker",
        "--voxel-size",
        "20",
        "--frames",
        "4",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("truth.json")).unwrap()).unwrap();
    assert_eq!(truth["frames"].as_array().unwrap().len(), 4);
    assert_eq!(truth["leaves"].as_array().unwrap().len(), 6);
    assert_eq!(truth["units"], "mm");
    let plys = voxkin::frames::list_frames(&out).unwrap();
    assert_eq!(plys.len(), 4);
    for (p, f) in plys.iter().zip(truth["frames"].as_array().unwrap()) {
        let v = voxkin::ply::read_volume(p, None).unwrap();
        assert_eq!(v.len() as u64, f["voxel_count"].as_u64().unwrap());
        assert_eq!(
            p.file_name().unwrap().to_str().unwrap(),
            f["file"].as_str().unwrap()
        );
    }
    // No temporary files are left behind.
    assert!(std::fs::read_dir(&out).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .starts_with('.')));
}

#[test]
fn negative_bounds_parse_with_and_without_equals() {
    let d = tempfile::tempdir().unwrap();
    for (k, form) in [
        vec!["--bounds", "-1000,0,-1000,1000,1200,1000"],
        vec!["--bounds=-1000,0,-1000,1000,1200,1000"],
    ]
    .into_iter()
    .enumerate()
    {
        let out = d.path().join(format!("b{k}"));
        let mut args = vec![
            "synth",
            "--preset",
            "human_waving",
            "--voxel-size",
            "40",
            "--frames",
            "1",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(form);
        let (ok, _, err) = run(&args);
        assert!(ok, "{err}");
        // The crop at y = 1200 mm removes the upper body.
        let v = voxkin::ply::read_volume(&out.join("frame_0000.ply"), None).unwrap();
        assert!(v.centres().iter().all(|c| c[1] <= 1200.0));
        assert!(!v.is_empty());
    }
}

#[test]
fn up_z_puts_the_head_on_top_in_z() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("z");
    let (ok, _, err) = run(&[
        "synth",
        "--preset",
        "human_waving",
        "--voxel-size",
        "40",
        "--frames",
        "1",
        "--up",
        "z",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("truth.json")).unwrap()).unwrap();
    let j = &truth["frames"][0]["joints"];
    // head_top (2) above the feet (11, 14) along z.
    assert!(j[2][2].as_f64().unwrap() > j[11][2].as_f64().unwrap() + 1500.0);
    assert_eq!(truth["up"], "z");
}

#[test]
fn bad_input_gives_one_clear_line_and_failure() {
    let d = tempfile::tempdir().unwrap();
    let o = d.path().join("x");
    let o = o.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "synth",
                "--preset",
                "octopus",
                "--voxel-size",
                "20",
                "--out",
                o,
            ],
            "unknown preset 'octopus'",
        ),
        (
            vec![
                "synth",
                "--preset",
                "chain5",
                "--voxel-size",
                "-3",
                "--out",
                o,
            ],
            "must be finite and > 0",
        ),
        (
            vec![
                "synth",
                "--preset",
                "chain5",
                "--voxel-size",
                "20",
                "--bounds",
                "0,0,0,1,1",
                "--out",
                o,
            ],
            "6 numbers",
        ),
        (
            vec![
                "synth",
                "--preset",
                "chain5",
                "--voxel-size",
                "20",
                "--bounds",
                "5,0,0,1,1,1",
                "--out",
                o,
            ],
            "min < max",
        ),
        (
            vec![
                "synth",
                "--preset",
                "chain5",
                "--voxel-size",
                "20",
                "--noise",
                "flip=7",
                "--out",
                o,
            ],
            "between 0 and 1",
        ),
        (
            vec![
                "synth",
                "--bvh",
                "/nonexistent/file.bvh",
                "--voxel-size",
                "20",
                "--out",
                o,
            ],
            "/nonexistent/file.bvh",
        ),
        (
            vec![
                "synth",
                "--preset",
                "chain5",
                "--voxel-size",
                "20",
                "--frames",
                "0",
                "--out",
                o,
            ],
            "--frames",
        ),
    ];
    for (args, needle) in cases {
        let (ok, _, err) = run(&args);
        assert!(!ok, "{args:?} should fail");
        assert!(
            err.contains(needle),
            "{args:?}: stderr {err:?} lacks {needle:?}"
        );
    }
    // A BVH that is not one.
    let bad = d.path().join("bad.bvh");
    std::fs::write(&bad, "HIERARCHY\nROOT a\n{\nOFFSET 0 0\n").unwrap();
    let (ok, _, err) = run(&[
        "synth",
        "--bvh",
        bad.to_str().unwrap(),
        "--voxel-size",
        "20",
        "--out",
        o,
    ]);
    assert!(!ok);
    assert!(
        err.starts_with("voxkin: error: ")
            && err.contains("bad.bvh")
            && err.trim().lines().count() == 1,
        "{err}"
    );
    assert!(!Path::new(o).join("truth.json").exists());
}

#[test]
fn help_documents_units_and_defaults() {
    let (ok, out, _) = run(&["synth", "--help"]);
    assert!(ok);
    for needle in [
        "--voxel-size <MM>",
        "in mm",
        "[default: none]",
        "--up",
        "--bounds",
        "--noise",
    ] {
        assert!(out.contains(needle), "help lacks {needle}:\n{out}");
    }
}

#[test]
fn skeleton_solves_a_synthetic_sequence() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    let (ok, _, err) = run(&[
        "synth",
        "--preset",
        "tripod_tail",
        "--voxel-size",
        "20",
        "--frames",
        "5",
        "--out",
        seq.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let out = d.path().join("skel.json");
    let (ok, _, err) = run(&[
        "skeleton",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let frames = j["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 5);
    assert!(
        frames.iter().all(|f| f["leaves"] == 4),
        "tripod_tail has 4 terminals"
    );
    // Bad input: an empty directory, a bad parameter.
    let empty = d.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let (ok, _, err) = run(&[
        "skeleton",
        empty.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("no .ply files"), "{err}");
    let (ok, _, err) = run(&[
        "skeleton",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--shells",
        "1",
    ]);
    assert!(!ok && err.contains("shells must be"), "{err}");
}

fn synth(dir: &Path, preset: &str, frames: &str, extra: &[&str]) {
    let mut args = vec![
        "synth",
        "--preset",
        preset,
        "--voxel-size",
        "20",
        "--frames",
        frames,
        "--quiet",
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (ok, _, err) = run(&args);
    assert!(ok, "{err}");
}

#[test]
fn solve_writes_bvh_and_sidecar() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    synth(&seq, "human_waving", "20", &[]);
    let bvh = d.path().join("out/motion.bvh");
    std::fs::create_dir(d.path().join("out")).unwrap();
    let raw = d.path().join("out/raw.bvh");
    let (ok, _, err) = run(&[
        "solve",
        seq.to_str().unwrap(),
        "--out",
        bvh.to_str().unwrap(),
        "--fps",
        "30",
        "--units",
        "cm",
        "--raw-out",
        raw.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let b = voxkin::bvh::Bvh::read(&bvh).unwrap();
    assert_eq!(b.frame_count, 20);
    assert!((b.frame_time - 1.0 / 30.0).abs() < 1e-8);
    assert!(voxkin::bvh::Bvh::read(&raw).unwrap().frame_count == 20);
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(bvh.with_extension("json")).unwrap()).unwrap();
    assert_eq!(side["frames"].as_array().unwrap().len(), 20);
    assert_eq!(side["bvh_units"], "cm");
    assert_eq!(
        side["skeleton"]["joints"].as_array().unwrap().len(),
        b.joints.len()
    );
    assert!(side["timings_s"]["pass2_normalise"].as_f64().unwrap() >= 0.0);
    // cm: the human is about 175 units tall in the BVH.
    let root_y = b.frame(0)[1];
    assert!((60.0..120.0).contains(&root_y), "root height {root_y} cm");
}

#[test]
fn solve_writes_the_same_motion_with_and_without_figures() {
    // Without --figures the workers keep only what passes 2-4 need of each
    // frame; with them, the whole solutions: the motion must not differ.
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    synth(&seq, "human_waving", "12", &["--noise", "default"]);
    let solve = |name: &str, extra: &[&str]| -> Vec<u8> {
        let bvh = d.path().join(name);
        let mut args = vec![
            "solve",
            seq.to_str().unwrap(),
            "--out",
            bvh.to_str().unwrap(),
            "--fps",
            "30",
            "--quiet",
        ];
        args.extend_from_slice(extra);
        let (ok, _, err) = run(&args);
        assert!(ok, "{err}");
        std::fs::read(&bvh).unwrap()
    };
    let figs = d.path().join("figs");
    let plain = solve("plain.bvh", &[]);
    let with = solve("figs.bvh", &["--figures", figs.to_str().unwrap()]);
    assert!(figs.join("index.json").is_file());
    assert_eq!(plain, with);
}

#[test]
fn solve_bad_input_leaves_no_bvh() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("m.bvh");
    let empty = d.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let (ok, _, err) = run(&[
        "solve",
        empty.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("no .ply files"), "{err}");
    let (ok, _, err) = run(&[
        "solve",
        d.path().join("missing").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("cannot read directory"), "{err}");
    // Frames of two voxel sizes.
    let seq = d.path().join("mixed");
    synth(&seq, "chain5", "3", &[]);
    let v = voxkin::synth::presets::preset("chain5", 1)
        .unwrap()
        .scan(0, 10.0)
        .unwrap();
    voxkin::ply::write_volume(&seq.join("frame_9999.ply"), &v).unwrap();
    let (ok, _, err) = run(&[
        "solve",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("voxel size"), "{err}");
    let (ok, _, err) = run(&[
        "solve",
        d.path().to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--fps",
        "0",
    ]);
    assert!(!ok && err.contains("--fps"), "{err}");
    assert!(!out.exists(), "no BVH left behind");
    assert!(std::fs::read_dir(d.path()).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .contains(".partial")));
}

#[test]
fn solve_flags_frames_where_the_subject_left_the_volume() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    synth(&seq, "chain5", "12", &[]);
    // Empty out three frames by hand, as a carver with nobody inside writes.
    for f in ["frame_0004.ply", "frame_0005.ply", "frame_0006.ply"] {
        let empty = voxkin::volume::PointVolume::from_indices([0.0; 3], 20.0, vec![]).unwrap();
        voxkin::ply::write_volume(&seq.join(f), &empty).unwrap();
    }
    let out = d.path().join("m.bvh");
    let (ok, _, err) = run(&[
        "solve",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.with_extension("json")).unwrap()).unwrap();
    let frames = side["frames"].as_array().unwrap();
    for (t, f) in frames.iter().enumerate() {
        let unsolved = f["unsolved"].as_bool().unwrap_or(false);
        assert_eq!(unsolved, (4..7).contains(&t), "frame {t}: {f}");
    }
    assert_eq!(voxkin::bvh::Bvh::read(&out).unwrap().frame_count, 12);
}

/// `solve` takes the frame rate `synth` recorded (120 fps for a CMU motion)
/// unless `--fps` is given; clap's errors keep their details on one line.
#[test]
fn solve_uses_the_recorded_frame_rate_and_errors_keep_their_details() {
    let d = tempfile::tempdir().unwrap();
    let bvh = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/motions/cmu_16_36_run.bvh");
    let seq = d.path().join("run");
    let (ok, _, err) = run(&[
        "synth",
        "--bvh",
        bvh.to_str().unwrap(),
        "--voxel-size",
        "40",
        "--frames",
        "12",
        "--out",
        seq.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let out = d.path().join("run.bvh");
    let (ok, _, err) = run(&[
        "solve",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let b = voxkin::bvh::Bvh::read(&out).unwrap();
    assert!(
        (1.0 / b.frame_time - 120.0).abs() < 1e-3,
        "{} fps",
        1.0 / b.frame_time
    );
    let (ok, _, err) = run(&[
        "solve",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--fps",
        "60",
    ]);
    assert!(
        ok && err.contains("differs from the 120 fps recorded"),
        "{err}"
    );
    let (ok, _, err) = run(&["solve"]);
    assert!(
        !ok && err.contains("--out <FILE>") && err.lines().count() == 1,
        "{err}"
    );
    let (ok, out, err) = run(&[]);
    assert!(
        !ok && (out + &err).contains("Commands:"),
        "bare voxkin shows the help"
    );
}

#[test]
fn the_mean_rest_pose_moves_the_same_joints_and_names_are_humanoid() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    synth(&seq, "human_waving", "30", &[]);
    let solve = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "solve",
            seq.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--no-filter",
            "--quiet",
        ];
        a.extend_from_slice(extra);
        let (ok, _, err) = run(&a);
        assert!(ok, "{err}");
        voxkin::bvh::Bvh::read(out).unwrap()
    };
    let reference = solve(&d.path().join("r.bvh"), &[]);
    let mean = solve(&d.path().join("m.bvh"), &["--rest-pose", "mean"]);
    let structural = solve(&d.path().join("s.bvh"), &["--names", "structural"]);
    assert_eq!(reference.joints[0].name, "Hips");
    assert!(reference.joint_index("Head").is_some());
    assert!(
        reference.joint_index("LeftArm").is_some() && reference.joint_index("RightUpLeg").is_some()
    );
    assert_eq!(structural.joints[0].name, "root");
    assert_eq!(reference.frame_count, mean.frame_count);
    let rest_moved = reference
        .joints
        .iter()
        .zip(&mean.joints)
        .any(|(a, b)| (0..3).any(|k| (a.offset[k] - b.offset[k]).abs() > 1e-3));
    assert!(rest_moved, "a different rest pose");
    for f in [0, 11, 29] {
        // Metres with six decimals: the same world joints to a few microns.
        for (a, b) in reference
            .world_positions(f)
            .iter()
            .zip(mean.world_positions(f))
        {
            let d = (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt();
            assert!(d < 1e-4, "frame {f}: {a:?} vs {b:?}");
        }
    }
}

#[test]
fn option_tables_make_the_flags_and_list_themselves() {
    // Every table-driven key is a flag of the commands that take its table,
    // with the table's default in the help.
    let (ok, json, _) = run(&["options", "--json"]);
    assert!(ok);
    let tables: serde_json::Value = serde_json::from_str(&json).unwrap();
    for (cmd, table) in [
        ("skeleton", "solver"),
        ("solve", "solver"),
        ("solve", "sequence"),
        ("carve", "carver"),
        ("capture", "carver"),
        ("capture", "sequence"),
    ] {
        let (ok, help, _) = run(&[cmd, "--help"]);
        assert!(ok);
        for o in tables[table].as_array().unwrap() {
            let key = o["key"].as_str().unwrap();
            if ["fps", "track", "body_model"].contains(&key) {
                continue; // the commands' own --fps, --no-track and --model
            }
            let flag = format!("--{}", key.replace('_', "-"));
            assert!(help.contains(&flag), "{cmd} --help lacks {flag}");
        }
    }
    let (ok, out, _) = run(&["options", "solver"]);
    assert!(
        ok && out.contains("shells") && out.contains("2..=1000"),
        "{out}"
    );
    let (ok, _, err) = run(&["options", "camera"]);
    assert!(
        !ok && err.contains("tables: solver, sequence, carver, tracker"),
        "{err}"
    );
    // A bad value is refused by the table's rule, naming the flag.
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    synth(&seq, "tripod_tail", "3", &[]);
    let (ok, _, err) = run(&[
        "skeleton",
        seq.to_str().unwrap(),
        "--out",
        d.path().join("s.json").to_str().unwrap(),
        "--neighbours",
        "12",
    ]);
    assert!(
        !ok && err.contains("--neighbours: '12' is not 6, 18, 26 or knn:K"),
        "{err}"
    );
}

/// Pass 4's table-driven flags reach the tracker: accepted values solve,
/// a value the tracker's rules refuse (or one given with tracking off)
/// fails naming the flag and leaves no BVH.
#[test]
fn tracker_flags_tune_pass_4_and_bad_ones_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("seq");
    synth(&seq, "chain5", "12", &[]);
    let out = d.path().join("m.bvh");
    let solve = |extra: &[&str]| {
        let mut a = vec![
            "solve",
            seq.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ];
        a.extend_from_slice(extra);
        run(&a)
    };
    let (ok, _, err) = solve(&[
        "--track-persistent-share",
        "0.5",
        "--track-grow-limbs",
        "off",
        "--track-split-bends",
        "off",
        "--track-ray-tolerance",
        "off",
        "--track-sigma",
        "2.5",
        "--track-min-limb-share",
        "0.1",
    ]);
    assert!(ok, "{err}");
    assert_eq!(voxkin::bvh::Bvh::read(&out).unwrap().frame_count, 12);
    std::fs::remove_file(&out).unwrap();
    let (ok, _, err) = solve(&["--track-persistent-share", "1"]);
    assert!(
        !ok && err.contains("--track-persistent-share") && err.contains("[0, 1)"),
        "{err}"
    );
    let (ok, _, err) = solve(&["--no-track", "--track-sigma", "3"]);
    assert!(
        !ok && err.contains("--track-sigma") && err.contains("tracking is off"),
        "{err}"
    );
    assert!(!out.exists(), "no BVH left behind");
}
