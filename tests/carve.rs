//! Acceptance tests of the calibrated carver.

use std::path::Path;
use voxkin::calibration::load_rig;
use voxkin::carve::{CarveError, CarveParams, Carver, MaskView};
use voxkin::grid::VoxelGrid;
use voxkin::synth::presets::preset;
use voxkin::synth::render::RingRig;

mod common;

#[test]
fn real_calibrations_load_with_cameras_facing_the_rig() {
    for (rel, n) in [
        ("calib/anipose/calibration.toml", 4),
        ("calib/pose2sim/Calib_scene.toml", 4),
        (
            "calib/freemocap/freemocap_test_data_camera_calibration.toml",
            3,
        ),
        ("calib/easymocap/intri.yml", 6),
        ("multiview/middlebury_dinoSparseRing/dinoSR_par.txt", 16),
    ] {
        let Some(path) = common::data(rel) else {
            continue;
        };
        let rig = load_rig(&path, None).unwrap();
        assert_eq!(rig.cameras.len(), n, "{rel}");
        // Every camera looks towards the middle of the rig (the capture volume).
        let poses: Vec<_> = rig.cameras.iter().map(|c| c.pose()).collect();
        let mid: [f64; 3] =
            std::array::from_fn(|a| poses.iter().map(|p| p.centre[a]).sum::<f64>() / n as f64);
        for p in &poses {
            let to: Vec<f64> = (0..3).map(|a| mid[a] - p.centre[a]).collect();
            let dot: f64 = (0..3).map(|a| to[a] * p.direction[a]).sum();
            let dist = to.iter().map(|x| x * x).sum::<f64>().sqrt();
            // anipose's fixture duplicates a camera, FreeMoCap's cam 0 sits at the origin: allow near-zero.
            assert!(
                dot > -0.05 * dist,
                "{rel} {}: looks away from the rig",
                p.name
            );
        }
    }
    // Units: Pose2Sim is in metres, so its cameras are metres (thousands of mm) apart.
    let p2s = load_rig(
        &common::data("calib/pose2sim/Calib_scene.toml").unwrap(),
        None,
    )
    .unwrap();
    let c = p2s.cameras[0].pose().centre;
    assert!((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt() > 1000.0);
}

#[test]
fn calibration_errors_name_file_camera_and_field() {
    let d = tempfile::tempdir().unwrap();
    let Some(anipose) = common::data("calib/anipose/calibration.toml") else {
        return;
    };
    let good = std::fs::read_to_string(anipose).unwrap();
    let cases = [
        (
            good.replacen("769.8864926727645, 0.0, 639.5", "nan, 0.0, 639.5", 1),
            "matrix",
        ),
        (
            good.replacen("769.8864926727645, 0.0, 639.5", "0.0, 0.0, 639.5", 1),
            "matrix",
        ),
        (
            good.replacen("size = [ 1280, 1024,]", "size = [ 1280,]", 1),
            "size",
        ),
        (
            good.replacen(
                "rotation = [ -0.01620434170631696, 0.00243953661952865, -0.0008482754607133058,]",
                "rotation = [ 1, 2 ]",
                1,
            ),
            "rotation",
        ),
        ("[cam_0]\nname = \"x\"\nmatrix = 5\n".to_string(), "x"),
        ("this is not toml = = =".to_string(), "not a TOML"),
    ];
    for (k, (text, needle)) in cases.iter().enumerate() {
        let p = d.path().join(format!("c{k}.toml"));
        std::fs::write(&p, text).unwrap();
        let e = load_rig(&p, None).unwrap_err().to_string();
        assert!(
            e.contains(&format!("c{k}.toml")) && e.contains(needle),
            "case {k}: {e}"
        );
    }
    let e = load_rig(&d.path().join("missing.toml"), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.toml"));
}

/// Carves frame 0 of the human from `n` ring cameras and returns
/// (recall of voxels well inside, IoU with the true volume).
fn ring_carve(n: usize) -> (f64, f64) {
    let s = preset("human_waving", 1).unwrap();
    let cams = RingRig {
        cameras: n,
        radius: 3500.0,
        height: 1200.0,
        target: [0.0, 1000.0, 0.0],
        focal: 700.0,
        width: 640,
        image_height: 480,
        k1: -0.05,
    }
    .build();
    let masks: Vec<Vec<u8>> = cams.iter().map(|c| s.silhouette(0, c)).collect();
    let views: Vec<MaskView> = masks
        .iter()
        .map(|m| MaskView::packed(m, 640, 480))
        .collect();
    let grid =
        VoxelGrid::from_bounds([-1000.0, 0.0, -800.0], [1000.0, 2000.0, 800.0], 20.0).unwrap();
    let carver = Carver::new(&cams, grid, CarveParams::default()).unwrap();
    let hull = carver.carve(&views).unwrap();
    let truth = s.scan(0, 20.0).unwrap();
    let mut inner = s.clone();
    for b in &mut inner.bodies {
        b.radius -= 20.0;
    }
    let well_inside = inner.scan(0, 20.0).unwrap();
    let hull_set: std::collections::HashSet<[i64; 3]> = hull
        .centres()
        .iter()
        .map(|c| c.map(|x| (x * 10.0).round() as i64))
        .collect();
    let key = |c: [f64; 3]| c.map(|x| (x * 10.0).round() as i64);
    let inside = well_inside
        .centres()
        .iter()
        .filter(|&&c| hull_set.contains(&key(c)))
        .count();
    let recall = inside as f64 / well_inside.len() as f64;
    let inter = truth
        .centres()
        .iter()
        .filter(|&&c| hull_set.contains(&key(c)))
        .count();
    let iou = inter as f64 / (hull.len() + truth.len() - inter) as f64;
    (recall, iou)
}

#[test]
fn synthetic_rig_hull_contains_the_body_and_tightens_with_cameras() {
    let mut last = 0.0;
    for n in [4, 6, 8] {
        let (recall, iou) = ring_carve(n);
        println!("ring of {n} cameras: recall {recall:.4}, IoU {iou:.3}");
        assert_eq!(
            recall, 1.0,
            "{n} cameras: the visual hull contains the object"
        );
        assert!(iou > last, "more cameras, tighter hull");
        last = iou;
    }
    assert!(last > 0.6, "8 cameras IoU {last}");
}

#[test]
fn coarse_to_fine_equals_the_exhaustive_carve() {
    let s = preset("human_jumping_jacks", 1).unwrap();
    let cams = RingRig {
        cameras: 6,
        radius: 3500.0,
        height: 1200.0,
        target: [0.0, 1000.0, 0.0],
        focal: 700.0,
        width: 640,
        image_height: 480,
        k1: -0.05,
    }
    .build();
    let masks: Vec<Vec<u8>> = cams.iter().map(|c| s.silhouette(0, c)).collect();
    let views: Vec<MaskView> = masks
        .iter()
        .map(|m| MaskView::packed(m, 640, 480))
        .collect();
    let grid =
        VoxelGrid::from_bounds([-1000.0, 0.0, -800.0], [1000.0, 2000.0, 800.0], 20.0).unwrap();
    let full = Carver::new(
        &cams,
        grid,
        CarveParams {
            coarse_to_fine: false,
            ..CarveParams::default()
        },
    )
    .unwrap()
    .carve(&views)
    .unwrap();
    let fast = Carver::new(
        &cams,
        grid,
        CarveParams {
            coarse_to_fine: true,
            ..CarveParams::default()
        },
    )
    .unwrap()
    .carve(&views)
    .unwrap();
    assert_eq!(fast, full, "coarse-to-fine is exact");
    // And with a k-of-n vote.
    let k4 = CarveParams {
        min_views: Some(4),
        ..CarveParams::default()
    };
    let full4 = Carver::new(
        &cams,
        grid,
        CarveParams {
            coarse_to_fine: false,
            ..k4.clone()
        },
    )
    .unwrap()
    .carve(&views)
    .unwrap();
    let fast4 = Carver::new(
        &cams,
        grid,
        CarveParams {
            coarse_to_fine: true,
            ..k4
        },
    )
    .unwrap()
    .carve(&views)
    .unwrap();
    assert_eq!(fast4, full4);
    assert!(full4.len() > full.len(), "a looser vote keeps more");
    // Shadow-grey pixels (127, as MOG2 marks shadows) on every third row
    // and a threshold other than the default: still exact.
    let grey: Vec<Vec<u8>> = masks
        .iter()
        .map(|m| {
            let mut m = m.clone();
            for (i, v) in m.iter_mut().enumerate() {
                if (i / 640) % 3 == 0 && *v > 0 {
                    *v = 127;
                }
            }
            m
        })
        .collect();
    let grey_views: Vec<MaskView> = grey.iter().map(|m| MaskView::packed(m, 640, 480)).collect();
    for threshold in [127u8, 100] {
        let p = |coarse_to_fine| CarveParams {
            coarse_to_fine,
            threshold,
            ..CarveParams::default()
        };
        let full = Carver::new(&cams, grid, p(false))
            .unwrap()
            .carve(&grey_views)
            .unwrap();
        let fast = Carver::new(&cams, grid, p(true))
            .unwrap()
            .carve(&grey_views)
            .unwrap();
        assert_eq!(fast, full, "threshold {threshold}");
        assert!(!full.is_empty());
    }
}

#[test]
fn strided_masks_and_bad_masks() {
    let s = preset("chain5", 1).unwrap();
    let cams = RingRig {
        cameras: 4,
        radius: 3000.0,
        height: 600.0,
        target: [400.0, 300.0, 0.0],
        focal: 600.0,
        width: 320,
        image_height: 240,
        k1: 0.0,
    }
    .build();
    let grid =
        VoxelGrid::from_bounds([-300.0, -100.0, -500.0], [1300.0, 800.0, 500.0], 20.0).unwrap();
    let carver = Carver::new(&cams, grid, CarveParams::default()).unwrap();
    let masks: Vec<Vec<u8>> = cams.iter().map(|c| s.silhouette(0, c)).collect();
    let tight: Vec<MaskView> = masks
        .iter()
        .map(|m| MaskView::packed(m, 320, 240))
        .collect();
    let a = carver.carve(&tight).unwrap();
    // The same masks in buffers padded to a 384-byte stride, padding full of 255.
    let padded: Vec<Vec<u8>> = masks
        .iter()
        .map(|m| {
            m.chunks(320)
                .flat_map(|row| row.iter().copied().chain(std::iter::repeat_n(255, 64)))
                .collect()
        })
        .collect();
    let views: Vec<MaskView> = padded
        .iter()
        .map(|m| MaskView {
            data: m,
            width: 320,
            height: 240,
            stride: 384,
        })
        .collect();
    assert_eq!(carver.carve(&views).unwrap(), a);
    assert!(!a.is_empty());
    // Shadows (127) are background by default.
    let shadow: Vec<Vec<u8>> = masks
        .iter()
        .map(|m| m.iter().map(|&v| v / 2).collect())
        .collect();
    let views: Vec<MaskView> = shadow
        .iter()
        .map(|m| MaskView::packed(m, 320, 240))
        .collect();
    assert!(carver.carve(&views).unwrap().is_empty());
    // Wrong size, short buffer, wrong count.
    let small = vec![0u8; 100];
    let mut bad = tight.clone();
    bad[1] = MaskView {
        data: &small,
        width: 10,
        height: 10,
        stride: 10,
    };
    assert!(matches!(
        carver.carve(&bad),
        Err(CarveError::BadMask { .. })
    ));
    bad[1] = MaskView {
        data: &small,
        width: 320,
        height: 240,
        stride: 320,
    };
    assert!(carver
        .carve(&bad)
        .unwrap_err()
        .to_string()
        .contains("buffer holds 100 bytes"));
    assert!(matches!(
        carver.carve(&tight[..3]),
        Err(CarveError::MaskCount {
            expected: 4,
            got: 3
        })
    ));
    // A grid too large for the table budget is refused with the size it needs.
    let huge = VoxelGrid::from_bounds([-5000.0; 3], [5000.0; 3], 10.0).unwrap();
    let e = Carver::new(&cams, huge, CarveParams::default())
        .err()
        .unwrap();
    assert!(e.to_string().contains("need 20000000000 bytes"), "{e}");
    // Without coarse-to-fine only the voxel tables count: 4 bytes a voxel and camera.
    let e = Carver::new(
        &cams,
        huge,
        CarveParams {
            coarse_to_fine: false,
            ..CarveParams::default()
        },
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("need 16000000000 bytes"), "{e}");
    assert!(Carver::new(
        &cams,
        grid,
        CarveParams {
            min_views: Some(5),
            ..CarveParams::default()
        }
    )
    .is_err());
    assert!(Carver::new(&[], grid, CarveParams::default()).is_err());
}

#[test]
fn middlebury_dino_hull_matches_the_documented_bounding_box() {
    use voxkin::segment::morph;
    let Some(dir) = common::data("multiview/middlebury_dinoSparseRing") else {
        return;
    };
    let rig = load_rig(&dir.join("dinoSR_par.txt"), None).unwrap();
    let good: Vec<String> = std::fs::read_to_string(dir.join("dinoSR_good_silhouette_images.txt"))
        .unwrap()
        .lines()
        .map(|l| l.trim().trim_end_matches(".png").to_string())
        .filter(|l| !l.is_empty())
        .collect();
    let cams: Vec<_> = rig
        .cameras
        .iter()
        .filter(|c| good.contains(&c.name))
        .cloned()
        .collect();
    assert_eq!(cams.len(), 15);
    // The recipe of README.txt: threshold 0.19, dilate 10 px, erode 7 px.
    let masks: Vec<Vec<u8>> = cams
        .iter()
        .map(|c| {
            let img = image::open(dir.join(format!("{}.png", c.name)))
                .unwrap()
                .to_rgb8();
            let (w, h) = (img.width() as usize, img.height() as usize);
            let m: Vec<u8> = img
                .pixels()
                .map(|p| {
                    if p.0.iter().any(|&v| v as f64 > 0.19 * 255.0) {
                        255
                    } else {
                        0
                    }
                })
                .collect();
            morph(&morph(&m, w, h, 10, true), w, h, 7, false)
        })
        .collect();
    let views: Vec<MaskView> = masks
        .iter()
        .map(|m| MaskView::packed(m, 640, 480))
        .collect();
    let lo: [f64; 3] = [-61.897 - 10.0, -18.874 - 10.0, -57.845 - 10.0];
    let hi: [f64; 3] = [10.897 + 10.0, 68.227 + 10.0, 15.495 + 10.0];
    // 80 steps across x, as the recipe's check used.
    let size = (hi[0] - lo[0]) / 80.0;
    let grid = VoxelGrid::from_bounds(lo, hi, size).unwrap();
    let hull = Carver::new(&cams, grid, CarveParams::default())
        .unwrap()
        .carve(&views)
        .unwrap();
    let (mut mn, mut mx) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    // The hull's extent: the union of its voxel cubes.
    for c in hull.centres() {
        for a in 0..3 {
            mn[a] = mn[a].min(c[a] - size / 2.0);
            mx[a] = mx[a].max(c[a] + size / 2.0);
        }
    }
    println!("dino hull {mn:?} .. {mx:?} (voxel {size:.3} mm)");
    let doc_lo = [-61.897, -18.874, -57.845];
    let doc_hi = [10.897, 68.227, 15.495];
    for a in [0, 2] {
        assert!(
            (mn[a] - doc_lo[a]).abs() <= size,
            "axis {a} min {} vs {}",
            mn[a],
            doc_lo[a]
        );
        assert!(
            (mx[a] - doc_hi[a]).abs() <= size,
            "axis {a} max {} vs {}",
            mx[a],
            doc_hi[a]
        );
    }
}

fn voxkin(args: &[&str]) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_voxkin"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Writes a virtual rig's calibration and masks of `frames` frames.
fn write_rig(dir: &Path, frames: usize) -> std::path::PathBuf {
    let s = preset("human_jumping_jacks", frames).unwrap();
    let cams = RingRig {
        cameras: 6,
        radius: 3500.0,
        height: 1200.0,
        target: [0.0, 1000.0, 0.0],
        focal: 500.0,
        width: 320,
        image_height: 240,
        k1: -0.05,
    }
    .build();
    let calib = dir.join("rig.toml");
    std::fs::write(&calib, voxkin::calibration::to_anipose_toml(&cams)).unwrap();
    for c in &cams {
        let d = dir.join("masks").join(&c.name);
        std::fs::create_dir_all(&d).unwrap();
        for t in 0..frames {
            let m = s.silhouette(t, c);
            image::GrayImage::from_raw(320, 240, m)
                .unwrap()
                .save(d.join(format!("{t}.png")))
                .unwrap();
        }
    }
    calib
}

#[test]
fn carve_and_capture_from_the_command_line() {
    let d = tempfile::tempdir().unwrap();
    let calib = write_rig(d.path(), 12);
    let masks = d.path().join("masks");
    let out = d.path().join("vol");
    let common = [
        "--calib",
        calib.to_str().unwrap(),
        "--masks",
        masks.to_str().unwrap(),
        "--voxel-size",
        "25",
        "--quiet",
    ];
    let mut args = vec![
        "carve",
        "--bounds",
        "-1000,0,-800,1000,2000,800",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(common);
    let (ok, err) = voxkin(&args);
    assert!(ok, "{err}");
    let frames = voxkin::frames::read_sequence(&out, None).unwrap();
    assert_eq!(frames.len(), 12);
    assert!(frames.iter().all(|(_, v)| v.len() > 1000));
    let bvh = d.path().join("m.bvh");
    let mut args = vec![
        "capture",
        "--bounds=-1000,0,-800,1000,2000,800",
        "--out",
        bvh.to_str().unwrap(),
        "--fps",
        "30",
    ];
    args.extend(common);
    let (ok, err) = voxkin(&args);
    assert!(ok, "{err}");
    assert_eq!(voxkin::bvh::Bvh::read(&bvh).unwrap().frame_count, 12);
    // Bad input: bounds, a missing camera folder, unequal frame counts, a wrong mask size.
    let bad = |extra: &[&str], needle: &str| {
        let mut a = vec!["carve", "--force", "--out", out.to_str().unwrap()];
        a.extend(common);
        a.extend(extra);
        let (ok, err) = voxkin(&a);
        assert!(!ok && err.contains(needle), "{extra:?}: {err}");
    };
    bad(&["--bounds", "1000,0,-800,-1000,2000,800"], "min < max");
    std::fs::remove_file(masks.join("cam2/11.png")).unwrap();
    bad(
        &["--bounds", "-1000,0,-800,1000,2000,800"],
        "has 11 mask frames",
    );
    std::fs::remove_dir_all(masks.join("cam2")).unwrap();
    bad(
        &["--bounds", "-1000,0,-800,1000,2000,800"],
        "no mask folder for camera 'cam2'",
    );
    let cams = RingRig {
        cameras: 6,
        radius: 3500.0,
        height: 1200.0,
        target: [0.0, 1000.0, 0.0],
        focal: 500.0,
        width: 320,
        image_height: 240,
        k1: -0.05,
    }
    .build();
    for c in &cams {
        let dd = masks.join(&c.name);
        std::fs::create_dir_all(&dd).unwrap();
        for t in 0..12 {
            image::GrayImage::new(if c.name == "cam2" { 100 } else { 320 }, 240)
                .save(dd.join(format!("{t}.png")))
                .unwrap();
        }
    }
    bad(
        &["--bounds", "-1000,0,-800,1000,2000,800"],
        "mask of camera 'cam2': is 100x240",
    );
}

/// By default a voxel that fewer than two cameras see stays empty (one
/// camera cannot place anything in depth); `min_seen = 1` keeps it. With
/// every pixel foreground, the occupied share of the bounds is exactly the
/// share seen by enough cameras, in both carving modes.
#[test]
fn voxels_seen_by_one_camera_are_carved_away_by_default() {
    // Four narrow cameras around a 4 m cube: its corners are seen by one
    // camera or none.
    let cams = RingRig {
        cameras: 4,
        radius: 3500.0,
        height: 0.0,
        target: [0.0, 0.0, 0.0],
        focal: 1400.0,
        width: 320,
        image_height: 320,
        k1: 0.0,
    }
    .build();
    let full = vec![255u8; 320 * 320];
    let views: Vec<MaskView> = cams
        .iter()
        .map(|_| MaskView::packed(&full, 320, 320))
        .collect();
    let grid = VoxelGrid::from_bounds([-2000.0; 3], [2000.0; 3], 100.0).unwrap();
    let total = grid.len() as f64;
    for exhaustive in [false, true] {
        let carve = |min_seen: usize| {
            let params = CarveParams {
                min_seen,
                coarse_to_fine: !exhaustive,
                ..CarveParams::default()
            };
            let carver = Carver::new(&cams, grid, params).unwrap();
            let hull = carver.carve(&views).unwrap();
            (
                hull.len() as f64 / total,
                carver.share_seen_by_fewer_than(1),
                carver.share_seen_by_fewer_than(2),
            )
        };
        let (two, none, fewer_than_two) = carve(CarveParams::default().min_seen);
        let (one, _, _) = carve(1);
        assert!(
            fewer_than_two > none + 0.01,
            "some voxels are seen by exactly one camera"
        );
        assert!(
            (two - (1.0 - fewer_than_two)).abs() < 1e-12,
            "default: {two} vs {}",
            1.0 - fewer_than_two
        );
        assert!(
            (one - (1.0 - none)).abs() < 1e-12,
            "min_seen 1: {one} vs {}",
            1.0 - none
        );
    }
}

#[test]
fn a_carved_volume_carries_its_cameras_through_ply_into_ray_groups() {
    // The carver records the optical centres on every volume; a PLY file
    // keeps them (`comment viewpoint`), and the tracker's frame data
    // groups the hull's surface by the rays of those cameras.
    let s = preset("human_waving", 1).unwrap();
    let rig = RingRig {
        cameras: 4,
        radius: 3500.0,
        height: 1200.0,
        target: [0.0, 1000.0, 0.0],
        focal: 700.0,
        width: 640,
        image_height: 480,
        k1: -0.05,
    };
    let cams = rig.build();
    let masks: Vec<Vec<u8>> = cams.iter().map(|c| s.silhouette(0, c)).collect();
    let views: Vec<MaskView> = masks
        .iter()
        .map(|m| MaskView::packed(m, 640, 480))
        .collect();
    let grid =
        VoxelGrid::from_bounds([-1000.0, 0.0, -800.0], [1000.0, 2000.0, 800.0], 20.0).unwrap();
    let hull = Carver::new(&cams, grid, CarveParams::default())
        .unwrap()
        .carve(&views)
        .unwrap();
    assert_eq!(hull.viewpoints().len(), 4);
    for c in hull.viewpoints() {
        let horizontal = (c[0] * c[0] + c[2] * c[2]).sqrt();
        assert!((horizontal - 3500.0).abs() < 1e-6, "{c:?}");
        assert!((c[1] - 1200.0).abs() < 1e-6, "{c:?}");
    }
    let bytes = voxkin::ply::encode_volume(&hull);
    let back = voxkin::ply::parse_volume(Path::new("hull.ply"), &bytes, None).unwrap();
    assert_eq!(back.len(), hull.len());
    let same = back
        .centres()
        .iter()
        .zip(hull.centres())
        .all(|(a, b)| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-6));
    assert!(same, "the PLY file keeps the voxel centres");
    for (a, b) in back.viewpoints().iter().zip(hull.viewpoints()) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-9 * b[k].abs().max(1.0));
        }
    }
    // Every surface voxel is on one ray of each camera that sees it in
    // front: four cameras, about four memberships a voxel.
    let data = voxkin::sequence::track::surface_data(&back, |p| p);
    assert_eq!(data.viewpoints.len(), 4);
    let members = data.rays.members.len();
    assert!(
        members > 3 * data.points.len() && members <= 4 * data.points.len(),
        "{members} memberships for {} points",
        data.points.len()
    );
    assert!(data.rays.len() < members, "rays hold several voxels");
    // A scan has no cameras, hence no rays.
    let scan = voxkin::sequence::track::surface_data(&s.scan(0, 20.0).unwrap(), |p| p);
    assert!(scan.viewpoints.is_empty() && scan.rays.is_empty());
}
