//! Regression tests of the hardening findings: each bad input gets a
//! one-line error (no panic, no hang, no abort) and leaves nothing partial.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use voxkin::synth::presets::preset;
use voxkin::synth::render::RingRig;

/// Runs the tool; returns (success, stderr). Fails the test when the run
/// takes over `secs` seconds (a hang) or crashes with a signal (an abort).
fn voxkin_within(secs: u64, args: &[&str]) -> (bool, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_voxkin"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let out = child.wait_with_output().unwrap();
            let err = String::from_utf8_lossy(&out.stderr).into_owned();
            assert!(
                status.code().is_some(),
                "{args:?}: killed by a signal (abort?): {err}"
            );
            return (status.success(), err);
        }
        if start.elapsed() > Duration::from_secs(secs) {
            let _ = child.kill();
            panic!("{args:?}: still running after {secs} s (hang)");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn voxkin(args: &[&str]) -> (bool, String) {
    voxkin_within(60, args)
}

/// The run failed with exactly one readable line containing `needle`.
fn refused(args: &[&str], needle: &str) -> String {
    let (ok, err) = voxkin_within(30, args);
    assert!(!ok, "{args:?} succeeded");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{args:?}: not one line: {err}"
    );
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    assert!(err.len() < 400, "{args:?}: {} bytes: {err}", err.len());
    err
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn synth_sizes_are_checked_before_allocation() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("o");
    let o = out.to_str().unwrap();
    let base = [
        "synth",
        "--preset",
        "chain5",
        "--voxel-size",
        "40",
        "--out",
        o,
        "--quiet",
    ];
    let with = |extra: &[&'static str]| -> Vec<&str> {
        let mut a = base.to_vec();
        a.extend_from_slice(extra);
        a
    };
    refused(
        &with(&["--frames", "18446744073709551615"]),
        "reaches past frame",
    );
    refused(&with(&["--start", "1000000000"]), "reaches past frame");
    refused(
        &with(&["--step", "100000000000", "--frames", "2"]),
        "reaches past frame",
    );
    refused(
        &with(&["--step", "18446744073709551615", "--frames", "3"]),
        "reaches past frame",
    );
    refused(&with(&["--step", "0"]), "--step must be >= 1");
    refused(
        &with(&["--noise", "holes=1000000000"]),
        "at most 1000 per frame",
    );
    refused(
        &with(&["--noise", "ghosts=1000,ghost_radius=50"]),
        "more than the limit",
    );
    // Tiny voxels: the grid estimate is refused, with the estimate and the limit.
    let tiny = [
        "synth",
        "--preset",
        "human_waving",
        "--voxel-size",
        "0.7",
        "--frames",
        "1",
        "--out",
        o,
        "--quiet",
        "--memory-limit",
        "1G",
    ];
    let e = refused(&tiny, "more than the memory limit of 1 GiB");
    assert!(e.contains("GiB"), "{e}");
    // At the default limit too: 0.7 mm voxels need over 8 GiB a frame.
    refused(&tiny[..10], "more than the memory limit of 8 GiB");
    let e = refused(
        &[
            "synth",
            "--preset",
            "chain5",
            "--voxel-size",
            "1e-300",
            "--frames",
            "1",
            "--out",
            o,
            "--quiet",
        ],
        "1e-300 mm voxels are too small",
    );
    assert!(!e.contains("00000000"), "{e}");
    // Nothing was left behind by any of them.
    assert!(!out.exists());
    assert_eq!(names(d.path()), Vec::<String>::new());
}

#[test]
fn thread_counts_are_bounded() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("s");
    let (ok, err) = voxkin(&[
        "synth",
        "--preset",
        "chain5",
        "--voxel-size",
        "40",
        "--frames",
        "3",
        "--out",
        seq.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let bvh = d.path().join("m.bvh");
    refused(
        &[
            "solve",
            seq.to_str().unwrap(),
            "--out",
            bvh.to_str().unwrap(),
            "--threads",
            "100000",
        ],
        "more than the limit of 256",
    );
    assert!(!bvh.exists());
}

const ONE_JOINT: &str = "HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n End Site\n {\n  OFFSET 0 100 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0\n1 1 1\n";

#[test]
fn bad_bvh_files_are_refused_with_one_line() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("o");
    let o = out.to_str().unwrap();
    let try_bvh = |name: &str, text: &str, needle: &str| {
        let p = d.path().join(name);
        std::fs::write(&p, text).unwrap();
        refused(
            &[
                "synth",
                "--bvh",
                p.to_str().unwrap(),
                "--voxel-size",
                "20",
                "--out",
                o,
                "--quiet",
            ],
            needle,
        );
    };
    let no_channels = ONE_JOINT
        .replace("CHANNELS 3 Xposition Yposition Zposition", "CHANNELS 0")
        .replace("Frames: 2", "Frames: 10000000000000");
    try_bvh("zero.bvh", &no_channels, "no channels");
    try_bvh(
        "huge.bvh",
        &ONE_JOINT.replace("Frames: 2", "Frames: 10000000000000"),
        "more than the limit",
    );
    try_bvh(
        "extra.bvh",
        &ONE_JOINT.replace("0 0 0\n1 1 1", "0 0 0 5\n1 1 1"),
        "frame 0 holds more than the 3 values",
    );
    // Control and escape bytes of the file are escaped in the message.
    let e = {
        let p = d.path().join("esc.bvh");
        std::fs::write(&p, ONE_JOINT.replace("End Site", "\u{1b}[31mEvil\u{7}")).unwrap();
        refused(
            &[
                "synth",
                "--bvh",
                p.to_str().unwrap(),
                "--voxel-size",
                "20",
                "--out",
                o,
                "--quiet",
            ],
            "\\x1b[31mEvil\\x07",
        )
    };
    assert!(!e.contains('\u{1b}') && !e.contains('\u{7}'), "{e:?}");
    assert!(!out.exists());
}

#[test]
fn numbers_in_messages_are_short() {
    let d = tempfile::tempdir().unwrap();
    let seq = d.path().join("s");
    let (ok, err) = voxkin(&[
        "synth",
        "--preset",
        "chain5",
        "--voxel-size",
        "40",
        "--frames",
        "3",
        "--out",
        seq.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let bvh = d.path().join("m.bvh");
    let e = refused(
        &[
            "solve",
            seq.to_str().unwrap(),
            "--out",
            bvh.to_str().unwrap(),
            "--cutoff",
            "1e300",
        ],
        "1e300",
    );
    assert!(!e.contains("0000000000"), "{e}");
    let e = refused(
        &[
            "solve",
            seq.to_str().unwrap(),
            "--out",
            bvh.to_str().unwrap(),
            "--fps",
            "-1e300",
        ],
        "-1e300",
    );
    assert!(!e.contains("0000000000"), "{e}");
    assert!(!bvh.exists());
}

fn synth_seq(dir: &Path, frames: &str) -> PathBuf {
    let seq = dir.join("seq");
    let (ok, err) = voxkin(&[
        "synth",
        "--preset",
        "chain5",
        "--voxel-size",
        "30",
        "--frames",
        frames,
        "--out",
        seq.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    seq
}

#[test]
fn solve_writes_all_of_its_outputs_or_none() {
    let d = tempfile::tempdir().unwrap();
    let seq = synth_seq(d.path(), "8");
    let s = seq.to_str().unwrap();
    let bvh = d.path().join("m.bvh");
    let b = bvh.to_str().unwrap();
    let missing = d.path().join("missing/r.json");
    refused(
        &[
            "solve",
            s,
            "--out",
            b,
            "--report",
            missing.to_str().unwrap(),
        ],
        "does not exist",
    );
    refused(
        &[
            "solve",
            s,
            "--out",
            b,
            "--raw-out",
            missing.to_str().unwrap(),
        ],
        "does not exist",
    );
    refused(
        &["solve", s, "--out", b, "--report", b],
        "--out and --report name the same file",
    );
    let dotted = d.path().join(".").join("m.bvh");
    refused(
        &[
            "solve",
            s,
            "--out",
            b,
            "--raw-out",
            dotted.to_str().unwrap(),
        ],
        "name the same file",
    );
    assert_eq!(
        names(d.path()),
        vec!["seq"],
        "nothing written by refused runs"
    );
    let (ok, err) = voxkin(&["solve", s, "--out", b, "--quiet"]);
    assert!(ok, "{err}");
    assert_eq!(
        names(d.path()),
        vec!["m.bvh", "m.json", "seq"],
        "no temporary left"
    );
    refused(
        &["solve", s, "--out", b, "--model", b],
        "would overwrite the --model file",
    );
}

/// Kills `solve` at spread-out moments: whenever the BVH exists, its sidecar
/// exists and describes the same number of frames (the BVH is renamed last).
#[test]
fn a_killed_solve_never_leaves_a_bvh_beside_a_stale_sidecar() {
    use std::os::unix::process::ExitStatusExt;
    let d = tempfile::tempdir().unwrap();
    let seq = synth_seq(d.path(), "12");
    let bvh = d.path().join("m.bvh");
    let side = d.path().join("m.json");
    // An old, complete pair from a different take (3 frames).
    let old = synth_seq(&d.path().join("old"), "3");
    let (ok, err) = voxkin(&[
        "solve",
        old.to_str().unwrap(),
        "--out",
        bvh.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let start = Instant::now();
    let (ok, _) = voxkin(&[
        "solve",
        seq.to_str().unwrap(),
        "--out",
        bvh.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok);
    let full = start.elapsed();
    for k in 0..8u32 {
        let delay = full.mul_f64(0.3 + 0.12 * k as f64);
        let mut child = Command::new(env!("CARGO_BIN_EXE_voxkin"))
            .args([
                "solve",
                seq.to_str().unwrap(),
                "--out",
                bvh.to_str().unwrap(),
                "--quiet",
            ])
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(delay);
        let _ = child.kill();
        let status = child.wait().unwrap();
        let _ = status.signal();
        if bvh.exists() {
            let b = voxkin::bvh::Bvh::read(&bvh).unwrap();
            let s: serde_json::Value =
                serde_json::from_slice(&std::fs::read(&side).unwrap()).unwrap();
            assert_eq!(
                s["frames"].as_array().unwrap().len(),
                b.frame_count,
                "kill after {delay:?}: BVH and sidecar from different runs"
            );
        }
    }
}

/// A virtual six-camera rig's calibration and `frames` frames of masks.
fn write_rig(dir: &Path, frames: usize) -> PathBuf {
    let s = preset("chain5", frames).unwrap();
    let cams = RingRig {
        cameras: 4,
        radius: 3500.0,
        height: 1200.0,
        target: [0.0, 600.0, 0.0],
        focal: 400.0,
        width: 160,
        image_height: 120,
        k1: 0.0,
    }
    .build();
    let calib = dir.join("rig.toml");
    std::fs::write(&calib, voxkin::calibration::to_anipose_toml(&cams)).unwrap();
    for c in &cams {
        let d = dir.join("masks").join(&c.name);
        std::fs::create_dir_all(&d).unwrap();
        for t in 0..frames {
            image::GrayImage::from_raw(160, 120, s.silhouette(t, c))
                .unwrap()
                .save(d.join(format!("{t}.png")))
                .unwrap();
        }
    }
    calib
}

#[test]
fn carve_and_capture_write_everything_or_nothing() {
    let d = tempfile::tempdir().unwrap();
    let calib = write_rig(d.path(), 6);
    let masks = d.path().join("masks");
    let out = d.path().join("vol");
    let carve = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "carve",
            "--calib",
            calib.to_str().unwrap(),
            "--masks",
            masks.to_str().unwrap(),
            "--voxel-size",
            "40",
            "--bounds",
            "-1200,-200,-1200,1200,1800,1200",
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ];
        a.extend_from_slice(extra);
        voxkin(&a)
    };
    let (ok, err) = carve(&out, &[]);
    assert!(ok, "{err}");
    assert_eq!(voxkin::frames::list_frames(&out).unwrap().len(), 6);
    assert!(out.join(voxkin::fsutil::MANIFEST).is_file());
    // A corrupt mask at the fourth frame: the old folder is kept as it was,
    // and a new target is not created at all.
    let keep = names(&out);
    std::fs::write(masks.join("cam1/3.png"), b"not a png").unwrap();
    let (ok, err) = carve(&out, &["--force"]);
    assert!(!ok && err.contains("3.png"), "{err}");
    assert_eq!(names(&out), keep);
    let fresh = d.path().join("fresh");
    let (ok, _) = carve(&fresh, &[]);
    assert!(!ok && !fresh.exists());
    // A folder of someone else's files is refused, untouched.
    let mine = d.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), "keep").unwrap();
    let (ok, err) = carve(&mine, &[]);
    assert!(!ok && err.contains("not written by voxkin"), "{err}");
    assert_eq!(names(&mine), vec!["notes.txt"]);
    // capture refuses a bad cut-off before carving anything.
    let bvh = d.path().join("c.bvh");
    for cut in ["0", "-5", "nan", "inf", "20"] {
        let a = [
            "capture",
            "--calib",
            calib.to_str().unwrap(),
            "--masks",
            masks.to_str().unwrap(),
            "--voxel-size",
            "40",
            "--bounds=-1200,-200,-1200,1200,1800,1200",
            "--out",
            bvh.to_str().unwrap(),
            "--fps",
            "30",
            "--cutoff",
            cut,
            "--quiet",
        ];
        refused(&a, "cut-off");
    }
    assert!(!bvh.exists());
    // A reused folder is refused without --force, and replaced as a whole
    // with it: fewer frames leave no stale ones.
    let seq = d.path().join("seq");
    for (frames, force) in [("5", false), ("2", true)] {
        let mut a = vec![
            "synth",
            "--preset",
            "chain5",
            "--voxel-size",
            "40",
            "--frames",
            frames,
            "--out",
            seq.to_str().unwrap(),
            "--quiet",
        ];
        if force {
            a.push("--force");
        }
        let (ok, err) = voxkin(&a);
        assert!(ok, "{err}");
    }
    let again = refused(
        &[
            "synth",
            "--preset",
            "chain5",
            "--voxel-size",
            "40",
            "--out",
            seq.to_str().unwrap(),
        ],
        "--force",
    );
    assert!(again.contains("earlier run"), "{again}");
    assert_eq!(voxkin::frames::list_frames(&seq).unwrap().len(), 2);
}

#[test]
fn segment_writes_every_camera_or_nothing() {
    let d = tempfile::tempdir().unwrap();
    let images = d.path().join("img");
    for cam in ["a", "b"] {
        std::fs::create_dir_all(images.join(cam)).unwrap();
        for t in 0..3u8 {
            let mut img = image::RgbImage::new(40, 30);
            for x in 10..(15 + 3 * t as u32) {
                for y in 5..20 {
                    img.put_pixel(x, y, image::Rgb([250, 250, 250]));
                }
            }
            // Camera a's images are JPEG (the format segment --help offers).
            let ext = if cam == "a" { "jpg" } else { "png" };
            img.save(images.join(cam).join(format!("{t}.{ext}")))
                .unwrap();
        }
    }
    let out = d.path().join("masks");
    let run = || {
        voxkin(&[
            "segment",
            "--images",
            images.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--min-blob",
            "1",
        ])
    };
    let (ok, err) = run();
    assert!(ok, "{err}");
    assert_eq!(names(&out.join("b")).len(), 3);
    assert_eq!(names(&out.join("a")), vec!["0.png", "1.png", "2.png"]);
    std::fs::write(images.join("b/2.png"), b"broken").unwrap();
    std::fs::remove_dir_all(&out).unwrap();
    let (ok, err) = run();
    assert!(!ok && err.contains("2.png"), "{err}");
    assert!(!out.exists(), "camera a's masks must not be left behind");
}

#[test]
fn easymocap_matrices_with_bad_sizes_are_refused() {
    use voxkin::calibration::parse_easymocap_rig;
    let intri = |w: &str| {
        format!(
            "%YAML:1.0\n---\nnames:\n   - \"a\"\nK_a: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\n{w}dist_a: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0. ]\n"
        )
    };
    let extri = "%YAML:1.0\n---\nR_a: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0., 0. ]\nT_a: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0., 3. ]\n";
    let parse = |w: &str| {
        parse_easymocap_rig(
            (Path::new("intri.yml"), &intri(w)),
            (Path::new("extri.yml"), extri),
            None,
        )
    };
    assert_eq!(parse("").unwrap().cameras.len(), 1);
    let empty = "W_a: !!opencv-matrix\n   rows: 0\n   cols: 0\n   dt: d\n   data: [ ]\n";
    let e = parse(empty).unwrap_err().to_string();
    assert!(e.contains("W_a") && e.contains("exactly one number"), "{e}");
    let huge =
        "H_a: !!opencv-matrix\n   rows: 4294967296\n   cols: 4294967296\n   dt: d\n   data: [ ]\n";
    let e = parse(huge).unwrap_err().to_string();
    assert!(e.contains("more than the 65536"), "{e}");
    // Through the C ABI the same file is an IO status with that message, not PANIC.
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("intri.yml"), intri(empty)).unwrap();
    std::fs::write(d.path().join("extri.yml"), extri).unwrap();
    let p = std::ffi::CString::new(d.path().join("intri.yml").to_str().unwrap()).unwrap();
    let mut rig = std::ptr::null_mut();
    let st = unsafe { voxkin::ffi::voxkin_rig_load(p.as_ptr(), 0.0, &mut rig) };
    assert_eq!(st, voxkin::ffi::voxkin_status::VOXKIN_STATUS_IO);
    assert!(rig.is_null());
}

/// Every numeric option fed absurd numbers: a one-line error each, no
/// panic or hang, and no number printed with dozens of digits.
#[test]
fn absurd_numbers_in_every_option_get_one_short_line() {
    let d = tempfile::tempdir().unwrap();
    let seq = synth_seq(d.path(), "3");
    let s = seq.to_str().unwrap();
    let rig = d.path().join("rig.toml");
    std::fs::write(
        &rig,
        voxkin::calibration::to_anipose_toml(
            &RingRig {
                cameras: 2,
                radius: 3000.0,
                height: 1000.0,
                target: [0.0, 900.0, 0.0],
                focal: 300.0,
                width: 64,
                image_height: 48,
                k1: 0.0,
            }
            .build(),
        ),
    )
    .unwrap();
    let r = rig.to_str().unwrap();
    let o = d.path().join("out");
    let o = o.to_str().unwrap();
    let b = d.path().join("m.bvh");
    let b = b.to_str().unwrap();
    let mut tried = 0;
    for v in [
        "1e300",
        "-1e300",
        "nan",
        "inf",
        "1e-300",
        "18446744073709551616",
    ] {
        let bounds = format!("0,0,0,1000,1000,{v}");
        let flip = format!("flip={v}");
        let cases: Vec<Vec<&str>> = vec![
            vec![
                "synth",
                "--preset",
                "chain5",
                "--voxel-size",
                v,
                "--frames",
                "2",
                "--out",
                o,
            ],
            vec![
                "synth",
                "--preset",
                "chain5",
                "--voxel-size",
                "40",
                "--noise",
                &flip,
                "--out",
                o,
            ],
            vec!["solve", s, "--out", b, "--fps", v],
            vec!["solve", s, "--out", b, "--cutoff", v],
            vec!["solve", s, "--out", b, "--voxel-size", v],
            vec!["calib", "show", r, "--calib-units", v],
            vec![
                "carve",
                "--calib",
                r,
                "--masks",
                o,
                "--voxel-size",
                v,
                "--bounds",
                "0,0,0,1,1,1",
                "--out",
                o,
            ],
            vec![
                "carve",
                "--calib",
                r,
                "--masks",
                o,
                "--voxel-size",
                "10",
                "--bounds",
                &bounds,
                "--out",
                o,
            ],
            vec![
                "--memory-limit",
                v,
                "synth",
                "--preset",
                "chain5",
                "--voxel-size",
                "40",
                "--out",
                o,
            ],
        ];
        for args in cases {
            let (ok, err) = voxkin_within(30, &args);
            if ok {
                continue; // e.g. --voxel-size for files that state theirs
            }
            tried += 1;
            assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
            assert!(
                !err.contains("panicked") && err.len() < 400,
                "{args:?}: {err}"
            );
            let longest_digits = err
                .split(|c: char| !c.is_ascii_digit())
                .map(str::len)
                .max()
                .unwrap_or(0);
            assert!(longest_digits <= 20, "{args:?}: {err}");
        }
    }
    assert!(tried >= 40, "only {tried} runs were refused");
}

/// `calib show` says what a user should know: a duplicated camera, a Z-up
/// rig; a broken TOML gets its line number, a Qualisys file its own message.
#[test]
fn calib_show_warns_and_points_at_the_line() {
    let d = tempfile::tempdir().unwrap();
    let mut cams = RingRig {
        cameras: 3,
        radius: 3000.0,
        height: 1000.0,
        target: [0.0, 900.0, 0.0],
        focal: 300.0,
        width: 64,
        image_height: 48,
        k1: 0.0,
    }
    .build();
    let mut copy = cams[1].clone();
    copy.name = "copy".into();
    cams.push(copy);
    let rig = d.path().join("rig.toml");
    std::fs::write(&rig, voxkin::calibration::to_anipose_toml(&cams)).unwrap();
    let (ok, err) = voxkin(&["calib", "show", rig.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(
        err.contains("cameras 'cam1' and 'copy' are identical"),
        "{err}"
    );
    assert!(
        !err.contains("image 'up'"),
        "a Y-up rig needs no note: {err}"
    );
    // The same rig in a Z-up world: rotate every camera by -90° about X.
    let rx = nalgebra::Rotation3::from_axis_angle(
        &nalgebra::Vector3::x_axis(),
        std::f64::consts::FRAC_PI_2,
    );
    for c in &mut cams {
        if let voxkin::camera::Projection::Pinhole { r, .. } = &mut c.projection {
            *r *= rx.inverse().into_inner();
        }
    }
    std::fs::write(&rig, voxkin::calibration::to_anipose_toml(&cams)).unwrap();
    let (ok, err) = voxkin(&["calib", "show", rig.to_str().unwrap()]);
    assert!(ok && err.contains("+Z; pass --up z"), "{err}");
    std::fs::write(&rig, "[cam_0]\nname = \"a\"\nsize = [ 1, 2\nmatrix = 3\n").unwrap();
    refused(
        &["calib", "show", rig.to_str().unwrap()],
        "line 4, column 1",
    );
    let qca = d.path().join("Calib.qca.txt");
    std::fs::write(&qca, "<?xml version=\"1.0\"?>\n<calibration/>\n").unwrap();
    refused(
        &["calib", "show", qca.to_str().unwrap()],
        "Qualisys QTM (XML) calibration is not read",
    );
}

#[test]
fn carve_records_the_frame_rate_and_capture_writes_sidecar_and_figures() {
    let d = tempfile::tempdir().unwrap();
    let calib = write_rig(d.path(), 12);
    let masks = d.path().join("masks");
    let common = |cmd: &'static str| -> Vec<String> {
        [
            cmd,
            "--calib",
            calib.to_str().unwrap(),
            "--masks",
            masks.to_str().unwrap(),
            "--voxel-size",
            "40",
            "--bounds=-1200,-200,-1200,1200,1800,1200",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let run = |args: Vec<String>| {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        voxkin(&refs)
    };
    // carve --fps records the rate; solve then needs no --fps and warns of nothing.
    let vol = d.path().join("vol");
    let mut a = common("carve");
    a.extend(["--fps", "60", "--out", vol.to_str().unwrap()].map(String::from));
    let (ok, err) = run(a);
    assert!(ok, "{err}");
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(vol.join("sequence.json")).unwrap()).unwrap();
    assert_eq!(meta["fps"], 60.0);
    let bvh = d.path().join("s.bvh");
    let (ok, err) = voxkin(&[
        "solve",
        vol.to_str().unwrap(),
        "--out",
        bvh.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(!err.contains("assuming"), "{err}");
    let parsed = voxkin::bvh::Bvh::read(&bvh).unwrap();
    assert!((parsed.frame_time - 1.0 / 60.0).abs() < 1e-6);
    assert!(err.contains("metres"), "the unit is printed: {err}");
    // capture: sidecar and figures like solve; no --fps is a warning.
    let cbvh = d.path().join("c.bvh");
    let figs = d.path().join("figs");
    let mut a = common("capture");
    a.extend(
        [
            "--out",
            cbvh.to_str().unwrap(),
            "--figures",
            figs.to_str().unwrap(),
        ]
        .map(String::from),
    );
    let (ok, err) = run(a);
    assert!(ok, "{err}");
    assert!(err.contains("assuming 30 fps"), "{err}");
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.path().join("c.json")).unwrap()).unwrap();
    assert_eq!(side["frames"].as_array().unwrap().len(), 12);
    assert_eq!(side["fps"], 30.0);
    assert_eq!(side["bvh_units"], "m");
    let index: serde_json::Value =
        serde_json::from_slice(&std::fs::read(figs.join("index.json")).unwrap()).unwrap();
    for f in index.as_array().unwrap() {
        let img = image::open(figs.join(f["file"].as_str().unwrap())).unwrap();
        assert_eq!(img.width() as u64, f["width"].as_u64().unwrap());
    }
    // JPEG masks carve like PNG ones.
    let jmasks = d.path().join("jmasks");
    for cam in std::fs::read_dir(&masks).unwrap() {
        let cam = cam.unwrap().path();
        let out = jmasks.join(cam.file_name().unwrap());
        std::fs::create_dir_all(&out).unwrap();
        for f in std::fs::read_dir(&cam).unwrap() {
            let f = f.unwrap().path();
            image::open(&f)
                .unwrap()
                .to_luma8()
                .save(out.join(f.file_stem().unwrap()).with_extension("jpg"))
                .unwrap();
        }
    }
    let jvol = d.path().join("jvol");
    let mut a = common("carve");
    a[4] = jmasks.to_str().unwrap().to_string();
    a.extend(["--out", jvol.to_str().unwrap(), "--quiet"].map(String::from));
    let (ok, err) = run(a);
    assert!(ok, "{err}");
    assert_eq!(voxkin::frames::list_frames(&jvol).unwrap().len(), 12);
}
