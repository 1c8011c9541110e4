//! Acceptance tests of the foundation: PLY I/O, frame order, scan conversion,
//! BVH-driven subjects against an independent forward kinematics.

use nalgebra::{Matrix4, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use voxkin::bvh::{Bvh, Channel};
use voxkin::frames::{list_frames, read_sequence};
use voxkin::ply::{encode_volume, parse_ply, read_volume, write_volume};
use voxkin::synth::bvh_subject::{subject_from_bvh, BvhUnits};
use voxkin::synth::presets::{preset, PRESET_NAMES};
use voxkin::volume::PointVolume;

mod common;

/// The real motions: all of `../shared/data/motions` (at least ten), or
/// the four excerpts of `tests/data/motions` in a plain clone.
fn motion_files() -> Vec<PathBuf> {
    let v = common::motion_files();
    let full = v.iter().all(|p| common::is_full(p));
    let want = if full { 10 } else { 4 };
    assert!(
        v.len() >= want,
        "at least {want} real motions, found {}",
        v.len()
    );
    v
}

/// A motion file and whether it is the full file (not an excerpt).
fn motion(name: &str) -> (PathBuf, bool) {
    let p = common::data(&format!("motions/{name}")).expect("an excerpt is kept in tests/data");
    let full = common::is_full(&p);
    (p, full)
}

#[test]
fn ply_round_trip_is_exact() {
    let d = tempfile::tempdir().unwrap();
    for name in PRESET_NAMES {
        let v = preset(name, 1).unwrap().scan(0, 20.0).unwrap();
        let p = d.path().join(format!("{name}.ply"));
        write_volume(&p, &v).unwrap();
        let back = read_volume(&p, None).unwrap();
        assert_eq!(back.voxel_size(), v.voxel_size());
        assert_eq!(back.centres(), v.centres(), "{name}: centres bit-exact");
    }
}

fn ascii_ply(v: &PointVolume, with_size: bool) -> Vec<u8> {
    let mut s = String::from("ply\nformat ascii 1.0\n");
    if with_size {
        s += &format!("comment voxel_size {}\n", v.voxel_size());
    }
    s += &format!("element vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar label\nend_header\n", v.len());
    for c in v.centres() {
        s += &format!("{} {} {} 7\n", c[0], c[1], c[2]);
    }
    s.into_bytes()
}

fn big_endian_ply(v: &PointVolume) -> Vec<u8> {
    let mut b = format!(
        "ply\nformat binary_big_endian 1.0\ncomment voxel_size {}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        v.voxel_size(),
        v.len()
    )
    .into_bytes();
    for c in v.centres() {
        for x in c {
            b.extend_from_slice(&(x as f32).to_be_bytes());
        }
    }
    b
}

#[test]
fn ascii_and_big_endian_read_the_same_volume_and_infer_voxel_size() {
    let v = preset("chain5", 1).unwrap().scan(0, 20.0).unwrap();
    let d = tempfile::tempdir().unwrap();
    for (name, bytes) in [
        ("a.ply", ascii_ply(&v, true)),
        ("b.ply", big_endian_ply(&v)),
        ("c.ply", ascii_ply(&v, false)),
    ] {
        let p = d.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        let back = read_volume(&p, None).unwrap();
        assert!(
            (back.voxel_size() - 20.0).abs() < 1e-9,
            "{name}: voxel size {}",
            back.voxel_size()
        );
        assert_eq!(back.len(), v.len(), "{name}");
        for (a, b) in back.centres().iter().zip(v.centres()) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-3, "{name}");
            }
        }
    }
    // The override applies where the header is silent.
    let p = d.path().join("c.ply");
    assert_eq!(read_volume(&p, Some(40.0)).unwrap().voxel_size(), 40.0);
}

#[test]
fn corrupted_files_give_errors_never_panics() {
    let v = preset("human_waving", 1).unwrap().scan(0, 40.0).unwrap();
    let bin = encode_volume(&v);
    let asc = ascii_ply(&v, true);
    let p = Path::new("corrupt.ply");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let mut errors = 0usize;
    let mut cases = 0usize;
    for base in [&bin, &asc] {
        let header_len = base.windows(10).position(|w| w == b"end_header").unwrap() + 11;
        // Truncations: everywhere in the header, and through the data.
        for cut in (0..base.len())
            .step_by(base.len() / 400 + 1)
            .chain(0..header_len)
        {
            cases += 1;
            let r = parse_ply(p, &base[..cut]);
            if cut < base.len() - 1 {
                // Any cut before the last byte loses data or header.
                let e = r.expect_err("truncated file must fail").to_string();
                assert!(e.starts_with("corrupt.ply: "), "error names the file: {e}");
                errors += 1;
            }
        }
        // Flipped bytes anywhere: must not panic.
        for _ in 0..600 {
            let mut b = base.clone();
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
            cases += 1;
            if parse_ply(p, &b).is_err() {
                errors += 1;
            }
        }
    }
    // Absurd and hostile headers.
    let hostile: Vec<Vec<u8>> = vec![
        b"".to_vec(),
        b"PNG\x89 not a ply".to_vec(),
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999999999\nproperty double x\nproperty double y\nproperty double z\nend_header\n".to_vec(),
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nend_header\n1 2\n3 4\n".to_vec(),
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 1 2\n".to_vec(),
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\ninf 1 2\n".to_vec(),
        b"ply\nformat ascii 1.0\nelement vertex -1\nend_header\n".to_vec(),
        b"ply\nformat ascii 2.0 extra\nelement vertex 0\nproperty float x\nend_header\n".to_vec(),
        b"ply\nformat xml 1.0\nend_header\n".to_vec(),
        b"ply\nformat binary_little_endian 1.0\nelement face 1\nproperty list uint int v\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n\xff\xff\xff\xff".to_vec(),
        b"ply\nformat ascii 1.0\nproperty float x\nend_header\n".to_vec(),
        b"ply\nformat ascii 1.0\ncomment voxel_size -3\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec(),
    ];
    for (k, b) in hostile.iter().enumerate() {
        cases += 1;
        let e = parse_ply(p, b).expect_err(&format!("hostile case {k} must fail"));
        assert!(e.to_string().starts_with("corrupt.ply: "), "{e}");
        errors += 1;
    }
    // A file with no points is valid PLY but not a volume.
    let d = tempfile::tempdir().unwrap();
    let empty = d.path().join("empty.ply");
    std::fs::write(&empty, b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n").unwrap();
    let e = read_volume(&empty, None).unwrap_err().to_string();
    assert!(e.contains("empty.ply") && e.contains("no points"), "{e}");
    assert!(errors > cases / 3, "{errors} of {cases} variants failed");
}

#[test]
fn frames_are_read_in_natural_order() {
    let d = tempfile::tempdir().unwrap();
    let v = preset("chain5", 12).unwrap();
    let names = [
        "f10.ply",
        "f2.ply",
        "f1.ply",
        "f11.PLY",
        "f3.ply",
        "notes.txt",
    ];
    for (t, n) in names.iter().enumerate() {
        if n.ends_with("txt") {
            std::fs::write(d.path().join(n), "x").unwrap();
        } else {
            write_volume(&d.path().join(n), &v.scan(t, 20.0).unwrap()).unwrap();
        }
    }
    let got: Vec<String> = list_frames(d.path())
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(got, ["f1.ply", "f2.ply", "f3.ply", "f10.ply", "f11.PLY"]);
    assert_eq!(read_sequence(d.path(), None).unwrap().len(), 5);
    // Mixed voxel sizes are refused, empty directories too.
    write_volume(&d.path().join("f12.ply"), &v.scan(0, 10.0).unwrap()).unwrap();
    let e = read_sequence(d.path(), None).unwrap_err().to_string();
    assert!(e.contains("f12.ply") && e.contains("voxel size"), "{e}");
    let empty = tempfile::tempdir().unwrap();
    assert!(list_frames(empty.path())
        .unwrap_err()
        .to_string()
        .contains("no .ply"));
    assert!(list_frames(&empty.path().join("missing")).is_err());
}

#[test]
fn whole_human_volume_within_three_percent_of_converged_reference() {
    // The union of overlapping capsules has no closed-form volume; the
    // reference is the same scan at 2.5 mm, which converges (checked on one
    // capsule in the unit tests to well under 1%).
    for name in ["human_waving", "human_jumping_jacks"] {
        let s = preset(name, 8).unwrap();
        for t in [0, 7] {
            let reference = s.scan(t, 2.5).unwrap().occupied_volume();
            let v = s.scan(t, 10.0).unwrap().occupied_volume();
            let rel = (v - reference).abs() / reference;
            assert!(rel < 0.03, "{name} frame {t}: {rel}");
            // Sanity: the union is smaller than the summed capsule volumes.
            assert!(reference < s.summed_body_volume());
        }
    }
}

/// Forward kinematics written out with 4x4 matrices, independent of the
/// library's quaternion code.
fn matrix_fk(bvh: &Bvh, f: usize) -> Vec<Vector3<f64>> {
    let row = bvh.frame(f);
    let mut world: Vec<Matrix4<f64>> = Vec::new();
    for j in &bvh.joints {
        let mut m: Matrix4<f64> = Matrix4::new_translation(&Vector3::from(j.offset));
        let vals = &row[j.channel_start..j.channel_start + j.channels.len()];
        let mut pos: Vector3<f64> = Vector3::zeros();
        let mut rot: Matrix4<f64> = Matrix4::identity();
        for (c, &v) in j.channels.iter().zip(vals) {
            let (s, co) = v.to_radians().sin_cos();
            let r = match c {
                Channel::Xposition => {
                    pos.x += v;
                    continue;
                }
                Channel::Yposition => {
                    pos.y += v;
                    continue;
                }
                Channel::Zposition => {
                    pos.z += v;
                    continue;
                }
                Channel::Xrotation => Matrix4::new(
                    1., 0., 0., 0., 0., co, -s, 0., 0., s, co, 0., 0., 0., 0., 1.,
                ),
                Channel::Yrotation => Matrix4::new(
                    co, 0., s, 0., 0., 1., 0., 0., -s, 0., co, 0., 0., 0., 0., 1.,
                ),
                Channel::Zrotation => Matrix4::new(
                    co, -s, 0., 0., s, co, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.,
                ),
            };
            rot *= r;
        }
        m *= Matrix4::new_translation(&pos) * rot;
        let w = match j.parent {
            Some(p) => world[p] * m,
            None => m,
        };
        world.push(w);
    }
    world
        .iter()
        .map(|w| (w * Vector4::new(0., 0., 0., 1.)).xyz())
        .collect()
}

#[test]
fn bvh_driven_humans_match_independent_forward_kinematics() {
    for path in motion_files() {
        let bvh = Bvh::read(&path).unwrap();
        let (s, map) = subject_from_bvh(&bvh, "real", BvhUnits::Auto).unwrap();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(s.frame_count(), bvh.frame_count, "{name}");
        assert_eq!(s.leaves().len(), 5, "{name}: head, two hands, two feet");
        // Plausible human height: 1.3 to 2.0 m.
        assert!(
            (1300.0..2000.0).contains(&map.height_mm),
            "{name}: height {}",
            map.height_mm
        );
        let lengths = |t: usize| -> Vec<f64> {
            let p = s.joint_positions(t);
            s.joints
                .iter()
                .enumerate()
                .filter_map(|(i, j)| {
                    j.parent
                        .map(|q| (Vector3::from(p[i]) - Vector3::from(p[q])).norm())
                })
                .collect()
        };
        let l0 = lengths(0);
        assert!(l0.iter().all(|&l| l > 1.0), "{name}: no zero-length link");
        let step = (bvh.frame_count / 25).max(1);
        for t in (0..bvh.frame_count).step_by(step) {
            for (a, b) in lengths(t).iter().zip(&l0) {
                assert!(
                    (a - b).abs() < 1e-6 * b.max(1.0),
                    "{name} frame {t}: link length {a} vs {b}"
                );
            }
            let fk = matrix_fk(&bvh, t);
            let p = s.joint_positions(t);
            for (i, b) in map.bvh_joint.iter().enumerate() {
                if let Some(b) = b {
                    let expect = fk[*b] * map.mm_per_unit;
                    let err = (Vector3::from(p[i]) - expect).norm();
                    assert!(
                        err < 1e-6 * expect.norm().max(1.0),
                        "{name} frame {t} joint {}: {err}",
                        s.joints[i].name
                    );
                }
            }
        }
    }
}

#[test]
fn bvh_units_are_detected() {
    // CMU's own unit for the MotionBuilder and 3dsMax conversions, cm-like for Daz.
    for path in motion_files() {
        let bvh = Bvh::read(&path).unwrap();
        let (_, map) = subject_from_bvh(&bvh, "x", BvhUnits::Auto).unwrap();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        // The Daz-friendly conversions (shared/data/motions/SOURCES.md)
        // are about 150 units tall: cm.
        let daz = [
            "cmu_16_36_run.bvh",
            "cmu_10_02_kick.bvh",
            "cmu_05_14_dance.bvh",
            "cmu_05_15_dance.bvh",
            "cmu_07_03_walk.bvh",
            "cmu_14_19_laugh.bvh",
        ]
        .contains(&name.as_str());
        let expect = if daz {
            10.0
        } else {
            voxkin::synth::bvh_subject::CMU_UNIT_MM
        };
        assert_eq!(map.mm_per_unit, expect, "{name}");
    }
}

#[test]
fn rotation_orders_and_line_endings_of_real_files() {
    let (hop, full) = motion("cmu_131_03_hop.bvh");
    let hop = Bvh::read(&hop).unwrap();
    assert_eq!(hop.frame_count, if full { 1102 } else { 30 });
    assert_eq!(hop.joints.len(), 31);
    let zxy = hop
        .joints
        .iter()
        .filter(|j| j.channels.len() == 3 && j.channels[1] == Channel::Xrotation)
        .count();
    assert_eq!(zxy, 12, "12 arm and hand joints use ZXY");
    let (wave, full) = motion("cmu_13_26_wave.bvh");
    let wave = Bvh::read(&wave).unwrap();
    assert_eq!(
        (wave.frame_count, wave.joints.len(), wave.channel_count()),
        (if full { 3029 } else { 30 }, 31, 96)
    );
    let (run, full) = motion("cmu_16_36_run.bvh");
    let run = Bvh::read(&run).unwrap();
    assert_eq!(
        (run.frame_count, run.joints.len(), run.channel_count()),
        (if full { 190 } else { 30 }, 43, 132)
    );
    assert!((run.frame_time - 0.00833333).abs() < 1e-12);
}
