//! The C ABI called from Rust: status codes, messages, buffers, NULLs.

use std::ffi::CString;
use std::ptr::{null, null_mut};
use voxkin::ffi::*;
use voxkin::synth::presets::preset;
use voxkin::synth::render::RingRig;

fn last_error() -> String {
    let mut buf = vec![0u8; 512];
    let n = unsafe { voxkin_last_error(buf.as_mut_ptr() as *mut _, buf.len()) };
    String::from_utf8_lossy(&buf[..n.min(511)]).into_owned()
}

#[test]
fn null_pointers_and_bad_values_are_reported_not_crashed() {
    unsafe {
        assert_eq!(
            voxkin_solver_new(null_mut()),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert!(last_error().contains("out is NULL"));
        let mut v = null_mut();
        assert_eq!(
            voxkin_volume_from_points(null(), 3, 3, 20.0, &mut v),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        let pts = [0.0f64; 9];
        assert_eq!(
            voxkin_volume_from_points(pts.as_ptr(), 3, 2, 20.0, &mut v),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("stride"));
        assert_eq!(
            voxkin_volume_from_points(pts.as_ptr(), 3, 3, -1.0, &mut v),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(v.is_null(), "out-params are written only on success");
        assert_eq!(
            voxkin_solver_solve(null(), null(), null_mut()),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        let missing = CString::new("/nonexistent/x.ply").unwrap();
        assert_eq!(
            voxkin_volume_read_ply(missing.as_ptr(), 0.0, &mut v),
            voxkin_status::VOXKIN_STATUS_IO
        );
        assert!(last_error().contains("/nonexistent/x.ply"));
        let mut s = null_mut();
        assert_eq!(
            voxkin_sequence_new(0.0, 6.0, &mut s),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert_eq!(voxkin_volume_len(null()), 0);
        assert_eq!(voxkin_frame_leaf_count(null()), 0);
        // _free(NULL) is a no-op.
        voxkin_volume_free(null_mut());
        voxkin_solver_free(null_mut());
        voxkin_frame_free(null_mut());
        voxkin_sequence_free(null_mut());
        voxkin_rig_free(null_mut());
        voxkin_carver_free(null_mut());
        // Asking for the length only.
        assert!(voxkin_last_error(null_mut(), 0) > 0);
        let v = std::ffi::CStr::from_ptr(voxkin_version()).to_str().unwrap();
        assert_eq!(v, env!("CARGO_PKG_VERSION"));
    }
}

#[test]
fn solve_a_sequence_and_write_a_bvh_through_the_abi() {
    let s = preset("chain5", 6).unwrap();
    let d = tempfile::tempdir().unwrap();
    unsafe {
        let mut solver = null_mut();
        assert_eq!(
            voxkin_solver_new(&mut solver),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let k = CString::new("shells").unwrap();
        let bad = CString::new("1").unwrap();
        assert_eq!(
            voxkin_solver_set_option(solver, k.as_ptr(), bad.as_ptr()),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        let unknown = CString::new("wobble").unwrap();
        assert_eq!(
            voxkin_solver_set_option(solver, unknown.as_ptr(), bad.as_ptr()),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("unknown option 'wobble'"));
        let mut seq = null_mut();
        assert_eq!(
            voxkin_sequence_new(30.0, 6.0, &mut seq),
            voxkin_status::VOXKIN_STATUS_OK
        );
        for t in 0..6 {
            // Points with a stride of 4 doubles (x y z w), as interleaved buffers have.
            let centres = s.scan(t, 20.0).unwrap().centres();
            let flat: Vec<f64> = centres
                .iter()
                .flat_map(|c| [c[0], c[1], c[2], 9.0])
                .collect();
            let mut vol = null_mut();
            assert_eq!(
                voxkin_volume_from_points(flat.as_ptr(), centres.len(), 4, 20.0, &mut vol),
                voxkin_status::VOXKIN_STATUS_OK
            );
            assert_eq!(voxkin_volume_len(vol), centres.len());
            let mut back = vec![0.0; 3 * centres.len()];
            let mut written = 0;
            assert_eq!(
                voxkin_volume_centres(vol, back.as_mut_ptr(), centres.len() - 1, &mut written),
                voxkin_status::VOXKIN_STATUS_BUFFER_TOO_SMALL
            );
            assert_eq!(
                voxkin_volume_centres(vol, back.as_mut_ptr(), centres.len(), &mut written),
                voxkin_status::VOXKIN_STATUS_OK
            );
            assert_eq!(written, centres.len());
            let mut frame = null_mut();
            assert_eq!(
                voxkin_solver_solve(solver, vol, &mut frame),
                voxkin_status::VOXKIN_STATUS_OK
            );
            assert_eq!(voxkin_frame_leaf_count(frame), 2);
            let n = voxkin_frame_node_count(frame);
            let mut xyz = vec![0.0; 3 * n];
            let mut parents = vec![0i64; n];
            assert_eq!(
                voxkin_frame_nodes(frame, xyz.as_mut_ptr(), parents.as_mut_ptr(), n),
                voxkin_status::VOXKIN_STATUS_OK
            );
            assert_eq!(parents[0], -1);
            assert!(parents[1..].iter().all(|&p| p >= 0 && (p as usize) < n));
            // Frame 3 pushed as unsolved: interpolated.
            assert_eq!(
                voxkin_sequence_push(seq, if t == 3 { null() } else { frame }),
                voxkin_status::VOXKIN_STATUS_OK
            );
            voxkin_frame_free(frame);
            voxkin_volume_free(vol);
        }
        assert_eq!(voxkin_sequence_frame_count(seq), 6);
        // Options: bad values and names are refused with a message and
        // change nothing; good ones take.
        let set = |k: &str, v: &str| {
            let (k, v) = (CString::new(k).unwrap(), CString::new(v).unwrap());
            voxkin_sequence_set_option(seq, k.as_ptr(), v.as_ptr())
        };
        assert_eq!(
            set("min_support", "1.5"),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("min_support"), "{}", last_error());
        assert_eq!(
            set("cutoff_hz", "-2"),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert_eq!(
            set("up", "x"),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert_eq!(
            set("track", "maybe"),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("track"), "{}", last_error());
        assert_eq!(
            set("names", "fancy"),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("humanoid or structural"),
            "{}",
            last_error()
        );
        assert_eq!(
            set("wobble", "1"),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("unknown option 'wobble'"));
        assert_eq!(
            voxkin_sequence_set_option(seq, null(), null()),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        for (k, v) in [
            ("min_support", "0.3"),
            ("new_track_cost", "2"),
            ("cutoff_hz", "off"),
            ("cutoff_hz", "6"),
            ("up", "y"),
            ("track", "on"),
            ("track", "off"),
            ("names", "humanoid"),
            ("names", "structural"),
            ("rest_pose", "mean"),
            ("rest_pose", "reference"),
        ] {
            assert_eq!(set(k, v), voxkin_status::VOXKIN_STATUS_OK, "{k}={v}");
        }
        let path = d.path().join("m.bvh");
        let cpath = CString::new(path.to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_sequence_write_bvh(seq, cpath.as_ptr(), 10.0),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let y_up = voxkin::bvh::Bvh::read(&path).unwrap();
        assert_eq!(y_up.frame_count, 6);
        // The same frames read as a Z-up world come out turned to Y-up.
        assert_eq!(set("up", "z"), voxkin_status::VOXKIN_STATUS_OK);
        let path_z = d.path().join("m_z.bvh");
        let cpath_z = CString::new(path_z.to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_sequence_write_bvh(seq, cpath_z.as_ptr(), 10.0),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let z_up = voxkin::bvh::Bvh::read(&path_z).unwrap();
        let root = |b: &voxkin::bvh::Bvh| [b.motion[0], b.motion[1], b.motion[2]];
        let want = voxkin::sequence::to_y_up(voxkin::synth::Up::Z, root(&y_up));
        let got = root(&z_up);
        assert!(
            (0..3).all(|a| (got[a] - want[a]).abs() < 1e-2),
            "{got:?} vs {want:?}"
        );
        // A body model: written from this take, tracked in its place; a
        // missing or foreign file is refused with a message.
        assert_eq!(set("up", "y"), voxkin_status::VOXKIN_STATUS_OK);
        let mpath = d.path().join("actor.json");
        let cm = CString::new(mpath.to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_sequence_write_model(seq, cm.as_ptr()),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT,
            "tracking is off"
        );
        assert!(last_error().contains("tracking is off"), "{}", last_error());
        assert_eq!(set("track", "on"), voxkin_status::VOXKIN_STATUS_OK);
        assert_eq!(
            voxkin_sequence_write_model(seq, cm.as_ptr()),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(
            set("body_model", mpath.to_str().unwrap()),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let tracked = d.path().join("tracked.bvh");
        let ct = CString::new(tracked.to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_sequence_write_bvh(seq, ct.as_ptr(), 10.0),
            voxkin_status::VOXKIN_STATUS_OK,
            "{}",
            last_error()
        );
        assert_eq!(voxkin::bvh::Bvh::read(&tracked).unwrap().frame_count, 6);
        assert_eq!(
            set("body_model", d.path().join("absent.json").to_str().unwrap()),
            voxkin_status::VOXKIN_STATUS_IO
        );
        assert!(last_error().contains("absent.json"), "{}", last_error());
        assert_eq!(
            set("body_model", path.to_str().unwrap()),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("not a voxkin body model"),
            "{}",
            last_error()
        );
        assert_eq!(
            voxkin_sequence_write_model(seq, null()),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        voxkin_sequence_free(seq);
        voxkin_solver_free(solver);
    }
}

#[test]
fn carve_through_the_abi_with_padded_masks() {
    let s = preset("human_waving", 1).unwrap();
    let cams = RingRig {
        cameras: 4,
        width: 320,
        image_height: 240,
        focal: 350.0,
        ..RingRig::default()
    }
    .build();
    let d = tempfile::tempdir().unwrap();
    let calib = d.path().join("rig.toml");
    std::fs::write(&calib, voxkin::calibration::to_anipose_toml(&cams)).unwrap();
    // Masks padded to a 384-byte stride.
    let masks: Vec<Vec<u8>> = cams
        .iter()
        .map(|c| {
            s.silhouette(0, c)
                .chunks(320)
                .flat_map(|r| r.iter().copied().chain(std::iter::repeat_n(0, 64)))
                .collect()
        })
        .collect();
    unsafe {
        let mut rig = null_mut();
        let cpath = CString::new(calib.to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_rig_load(cpath.as_ptr(), 0.0, &mut rig),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(voxkin_rig_camera_count(rig), 4);
        let (mut w, mut h) = (0u32, 0u32);
        assert_eq!(
            voxkin_rig_camera_size(rig, 3, &mut w, &mut h),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert!(w > 0 && h > 0);
        assert_eq!(
            voxkin_rig_camera_size(rig, 4, &mut w, &mut h),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("4 cameras"), "{}", last_error());
        assert_eq!(
            voxkin_rig_camera_size(rig, 0, null_mut(), &mut h),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        let bounds = [-1000.0, 0.0, -800.0, 1000.0, 2000.0, 800.0];
        let mut carver = null_mut();
        let bad = [1000.0, 0.0, -800.0, -1000.0, 2000.0, 800.0];
        assert_eq!(
            voxkin_carver_new(rig, bad.as_ptr(), 25.0, 0, 127, &mut carver),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("min < max"));
        assert_eq!(
            voxkin_carver_new(rig, bounds.as_ptr(), 25.0, 0, 127, &mut carver),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let views: Vec<voxkin_mask> = masks
            .iter()
            .map(|m| voxkin_mask {
                data: m.as_ptr(),
                width: 320,
                height: 240,
                stride: 384,
            })
            .collect();
        let mut vol = null_mut();
        assert_eq!(
            voxkin_carver_carve(carver, views.as_ptr(), 3, &mut vol),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("3 masks for 4 cameras"));
        assert_eq!(
            voxkin_carver_carve(carver, views.as_ptr(), 4, &mut vol),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert!(voxkin_volume_len(vol) > 1000);
        // The carved volume carries its four cameras' centres; a caller's
        // own volume gets them set, and bad ones are refused.
        assert_eq!(voxkin_volume_viewpoint_count(vol), 4);
        assert_eq!(
            voxkin_volume_set_viewpoints(vol, null(), 0),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(voxkin_volume_viewpoint_count(vol), 0);
        let centres = [3500.0, 1200.0, 0.0, 0.0, 1200.0, 3500.0];
        assert_eq!(
            voxkin_volume_set_viewpoints(vol, centres.as_ptr(), 2),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(voxkin_volume_viewpoint_count(vol), 2);
        let bad = [0.0, f64::NAN, 0.0];
        assert_eq!(
            voxkin_volume_set_viewpoints(vol, bad.as_ptr(), 1),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("viewpoint 0 is not finite"),
            "{}",
            last_error()
        );
        assert_eq!(voxkin_volume_viewpoint_count(vol), 2, "left as it was");
        assert_eq!(
            voxkin_volume_set_viewpoints(vol, null(), 1),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert_eq!(
            voxkin_volume_set_viewpoints(null_mut(), centres.as_ptr(), 2),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert_eq!(voxkin_volume_viewpoint_count(null()), 0);
        voxkin_volume_free(vol);
        voxkin_carver_free(carver);
        voxkin_rig_free(rig);
    }
}

/// Hardening findings at the C boundary: values the CLI refuses are refused
/// here too, with a status and a message.
#[test]
fn the_abi_refuses_what_the_tool_refuses() {
    unsafe {
        let mut s = null_mut();
        assert_eq!(
            voxkin_sequence_new(30.0, f64::INFINITY, &mut s),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("cut-off"), "{}", last_error());
        assert_eq!(
            voxkin_sequence_new(30.0, 20.0, &mut s),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("Nyquist"), "{}", last_error());
        assert!(s.is_null());
        // Frames of mixed voxel sizes cannot share one sequence.
        assert_eq!(
            voxkin_sequence_new(30.0, 6.0, &mut s),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let mut solver = null_mut();
        assert_eq!(
            voxkin_solver_new(&mut solver),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let body = preset("chain5", 1).unwrap();
        let mut frames = Vec::new();
        for size in [30.0, 40.0] {
            let c: Vec<f64> = body
                .scan(0, size)
                .unwrap()
                .centres()
                .into_iter()
                .flatten()
                .collect();
            let mut v = null_mut();
            assert_eq!(
                voxkin_volume_from_points(c.as_ptr(), c.len() / 3, 3, size, &mut v),
                voxkin_status::VOXKIN_STATUS_OK
            );
            let mut f = null_mut();
            assert_eq!(
                voxkin_solver_solve(solver, v, &mut f),
                voxkin_status::VOXKIN_STATUS_OK
            );
            voxkin_volume_free(v);
            frames.push(f);
        }
        assert_eq!(
            voxkin_sequence_push(s, frames[0]),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(
            voxkin_sequence_push(s, frames[1]),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("voxel size 40 mm differs from 30 mm"),
            "{}",
            last_error()
        );
        assert_eq!(
            voxkin_sequence_frame_count(s),
            1,
            "the refused frame is not kept"
        );
        for f in frames {
            voxkin_frame_free(f);
        }
        voxkin_solver_free(solver);
        voxkin_sequence_free(s);
        // A unit of infinite or NaN millimetres is not "the format's unit".
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("rig.toml");
        let cams = RingRig {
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
        std::fs::write(&path, voxkin::calibration::to_anipose_toml(&cams)).unwrap();
        let cpath = CString::new(path.to_str().unwrap()).unwrap();
        let mut rig = null_mut();
        for mm in [f64::INFINITY, f64::NAN] {
            assert_eq!(
                voxkin_rig_load(cpath.as_ptr(), mm, &mut rig),
                voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
            );
            assert!(
                last_error().contains("mm_per_unit must be finite"),
                "{}",
                last_error()
            );
        }
        assert_eq!(
            voxkin_rig_load(cpath.as_ptr(), 1.0, &mut rig),
            voxkin_status::VOXKIN_STATUS_OK
        );
        // Mask count must match the rig before any mask is read.
        let bounds = [-500.0, 0.0, -500.0, 500.0, 1800.0, 500.0];
        let mut carver = null_mut();
        assert_eq!(
            voxkin_carver_new(rig, bounds.as_ptr(), 50.0, 0, 127, &mut carver),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let mut v = null_mut();
        assert_eq!(
            voxkin_carver_carve(carver, [].as_ptr(), 0, &mut v),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("got 0 masks for 3 cameras"),
            "{}",
            last_error()
        );
        voxkin_carver_free(carver);
        voxkin_rig_free(rig);
        // Messages escape control bytes coming from input.
        let evil = d.path().join("evil\u{1b}[2J.ply");
        let cevil = CString::new(evil.to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_volume_read_ply(cevil.as_ptr(), 0.0, &mut v),
            voxkin_status::VOXKIN_STATUS_IO
        );
        let e = last_error();
        assert!(
            !e.contains('\u{1b}') && e.contains("evil\\x1b[2J.ply"),
            "{e:?}"
        );
    }
}

/// The ring's cameras as the C ABI's in-memory descriptions.
fn camera_descs(
    cams: &[voxkin::camera::Camera],
    names: &[CString],
    rvec: bool,
) -> Vec<voxkin_camera> {
    cams.iter()
        .zip(names)
        .map(|(c, name)| {
            let voxkin::camera::Projection::Pinhole { k, dist, r, t } = &c.projection else {
                panic!("ring cameras are pinhole")
            };
            // Through a quaternion: stable at half-turns (Rotation3's
            // axis is not, and one ring camera turns by exactly pi).
            let rv = nalgebra::UnitQuaternion::from_rotation_matrix(
                &nalgebra::Rotation3::from_matrix_unchecked(*r),
            )
            .scaled_axis();
            voxkin_camera {
                name: name.as_ptr(),
                width: c.width,
                height: c.height,
                k: std::array::from_fn(|i| k[(i / 3, i % 3)]),
                dist: *dist,
                r: std::array::from_fn(|i| r[(i / 3, i % 3)]),
                rvec: [rv.x, rv.y, rv.z],
                use_rvec: i32::from(rvec),
                t: [t.x / 1000.0, t.y / 1000.0, t.z / 1000.0],
                mm_per_unit: 1000.0,
            }
        })
        .collect()
}

unsafe fn text(f: impl Fn(*mut std::ffi::c_char, usize, *mut usize) -> voxkin_status) -> String {
    let mut needed = 0usize;
    assert_eq!(
        f(null_mut(), 0, &mut needed),
        voxkin_status::VOXKIN_STATUS_OK
    );
    let mut small = vec![0u8; needed];
    assert_eq!(
        f(small.as_mut_ptr() as *mut _, needed, &mut needed),
        voxkin_status::VOXKIN_STATUS_BUFFER_TOO_SMALL,
        "no room for the NUL"
    );
    assert!(
        small.iter().all(|&b| b == 0),
        "nothing written when too small"
    );
    let mut buf = vec![0xffu8; needed + 1];
    assert_eq!(
        f(buf.as_mut_ptr() as *mut _, buf.len(), &mut needed),
        voxkin_status::VOXKIN_STATUS_OK
    );
    assert_eq!(buf[needed], 0, "NUL-terminated");
    String::from_utf8(buf[..needed].to_vec()).unwrap()
}

#[test]
fn a_rig_from_memory_carves_like_its_file_and_carver_options_take() {
    let s = preset("human_waving", 1).unwrap();
    let cams = RingRig {
        cameras: 4,
        width: 320,
        image_height: 240,
        focal: 350.0,
        ..RingRig::default()
    }
    .build();
    let masks: Vec<Vec<u8>> = cams.iter().map(|c| s.silhouette(0, c)).collect();
    let views: Vec<voxkin_mask> = masks
        .iter()
        .map(|m| voxkin_mask {
            data: m.as_ptr(),
            width: 320,
            height: 240,
            stride: 320,
        })
        .collect();
    let names: Vec<CString> = cams
        .iter()
        .map(|c| CString::new(c.name.clone()).unwrap())
        .collect();
    let bounds = [-1000.0, 0.0, -800.0, 1000.0, 2000.0, 800.0];
    let carve = |rig: *const voxkin_rig, opts: &[(&str, &str)]| unsafe {
        let mut carver = null_mut();
        assert_eq!(
            voxkin_carver_new(rig, bounds.as_ptr(), 25.0, 0, 127, &mut carver),
            voxkin_status::VOXKIN_STATUS_OK
        );
        for (k, v) in opts {
            let (k, v) = (CString::new(*k).unwrap(), CString::new(*v).unwrap());
            assert_eq!(
                voxkin_carver_set_option(carver, k.as_ptr(), v.as_ptr()),
                voxkin_status::VOXKIN_STATUS_OK
            );
        }
        let mut vol = null_mut();
        assert_eq!(
            voxkin_carver_carve(carver, views.as_ptr(), views.len(), &mut vol),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let n = voxkin_volume_len(vol);
        voxkin_volume_free(vol);
        voxkin_carver_free(carver);
        n
    };
    unsafe {
        let direct = {
            let grid = voxkin::grid::VoxelGrid::from_bounds(
                [-1000.0, 0.0, -800.0],
                [1000.0, 2000.0, 800.0],
                25.0,
            )
            .unwrap();
            let c = voxkin::carve::Carver::new(&cams, grid, Default::default()).unwrap();
            let v: Vec<voxkin::carve::MaskView> = masks
                .iter()
                .map(|m| voxkin::carve::MaskView::packed(m, 320, 240))
                .collect();
            c.carve(&v).unwrap().len()
        };
        for rvec in [false, true] {
            let descs = camera_descs(&cams, &names, rvec);
            let mut rig = null_mut();
            assert_eq!(
                voxkin_rig_new(descs.as_ptr(), descs.len(), &mut rig),
                voxkin_status::VOXKIN_STATUS_OK,
                "{}",
                last_error()
            );
            assert_eq!(voxkin_rig_camera_count(rig), 4);
            for (i, c) in cams.iter().enumerate() {
                assert_eq!(
                    text(|b, l, n| voxkin_rig_camera_name(rig, i, b, l, n)),
                    c.name
                );
            }
            let mut needed = 0;
            assert_eq!(
                voxkin_rig_camera_name(rig, 4, null_mut(), 0, &mut needed),
                voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
            );
            assert_eq!(carve(rig, &[]), direct, "rvec {rvec}: the same hull");
            assert_eq!(carve(rig, &[("exhaustive", "on")]), direct);
            assert!(
                carve(rig, &[("min_views", "2")]) > direct,
                "fewer votes keep more"
            );
            // Bad options are refused and change nothing.
            let mut carver = null_mut();
            voxkin_carver_new(rig, bounds.as_ptr(), 25.0, 0, 127, &mut carver);
            for (k, v, needle) in [
                ("threshold", "300", "above 255"),
                ("min_views", "9", "min_views"),
                ("min_seen", "0", "min_seen"),
                ("exhaustive", "maybe", "on or off"),
                ("colour", "1", "unknown option"),
            ] {
                let (k, v) = (CString::new(k).unwrap(), CString::new(v).unwrap());
                assert_eq!(
                    voxkin_carver_set_option(carver, k.as_ptr(), v.as_ptr()),
                    voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
                );
                assert!(last_error().contains(needle), "{}", last_error());
            }
            voxkin_carver_free(carver);
            voxkin_rig_free(rig);
        }
        // What a file would be refused for is refused here, naming the camera.
        let mut descs = camera_descs(&cams, &names, false);
        descs[1].name = descs[0].name;
        let mut rig = null_mut();
        assert_eq!(
            voxkin_rig_new(descs.as_ptr(), descs.len(), &mut rig),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("earlier camera"), "{}", last_error());
        let mut descs = camera_descs(&cams, &names, false);
        descs[2].r[0] = 2.0;
        assert_eq!(
            voxkin_rig_new(descs.as_ptr(), descs.len(), &mut rig),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("cam2") && last_error().contains("rotation"),
            "{}",
            last_error()
        );
        let mut descs = camera_descs(&cams, &names, false);
        descs[0].name = null();
        assert_eq!(
            voxkin_rig_new(descs.as_ptr(), descs.len(), &mut rig),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert_eq!(
            voxkin_rig_new(descs.as_ptr(), 0, &mut rig),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(rig.is_null());
    }
}

#[test]
fn a_finished_sequence_gives_its_bvh_joints_and_poses_in_memory() {
    let s = preset("human_waving", 12).unwrap();
    unsafe {
        let mut solver = null_mut();
        voxkin_solver_new(&mut solver);
        let mut seq = null_mut();
        assert_eq!(
            voxkin_sequence_new(30.0, 6.0, &mut seq),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let push = |seq: *mut voxkin_sequence, t: usize| {
            let pts: Vec<f64> = s
                .scan(t, 20.0)
                .unwrap()
                .centres()
                .into_iter()
                .flatten()
                .collect();
            let mut vol = null_mut();
            voxkin_volume_from_points(pts.as_ptr(), pts.len() / 3, 3, 20.0, &mut vol);
            let mut frame = null_mut();
            assert_eq!(
                voxkin_solver_solve(solver, vol, &mut frame),
                voxkin_status::VOXKIN_STATUS_OK
            );
            assert_eq!(
                voxkin_sequence_push(seq, frame),
                voxkin_status::VOXKIN_STATUS_OK
            );
            voxkin_frame_free(frame);
            voxkin_volume_free(vol);
        };
        for t in 0..12 {
            push(seq, t);
        }
        let mut needed = 0;
        assert_eq!(
            voxkin_sequence_bvh(seq, 1.0, null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("voxkin_sequence_finish"),
            "{}",
            last_error()
        );
        assert_eq!(voxkin_sequence_joint_count(seq), 0);
        assert_eq!(voxkin_sequence_finish(seq), voxkin_status::VOXKIN_STATUS_OK);
        let bvh_text = text(|b, l, n| voxkin_sequence_bvh(seq, 1.0, b, l, n));
        let bvh = voxkin::bvh::Bvh::parse(std::path::Path::new("memory.bvh"), &bvh_text).unwrap();
        assert_eq!(bvh.frame_count, 12);
        let n = voxkin_sequence_joint_count(seq);
        assert_eq!(n, bvh.joints.len());
        let mut parents = vec![0i64; n];
        assert_eq!(
            voxkin_sequence_joint_parents(seq, parents.as_mut_ptr(), n - 1),
            voxkin_status::VOXKIN_STATUS_BUFFER_TOO_SMALL
        );
        assert_eq!(
            voxkin_sequence_joint_parents(seq, parents.as_mut_ptr(), n),
            voxkin_status::VOXKIN_STATUS_OK
        );
        for (j, bj) in bvh.joints.iter().enumerate() {
            assert_eq!(
                text(|b, l, k| voxkin_sequence_joint_name(seq, j, b, l, k)),
                bj.name
            );
            assert_eq!(parents[j], bj.parent.map_or(-1, |p| p as i64));
        }
        // Poses: the BVH's own forward kinematics, and unit quaternions.
        let mut xyz = vec![0.0; 3 * n];
        let mut wxyz = vec![0.0; 4 * n];
        for f in [0, 7, 11] {
            assert_eq!(
                voxkin_sequence_pose(seq, f, xyz.as_mut_ptr(), wxyz.as_mut_ptr(), n),
                voxkin_status::VOXKIN_STATUS_OK
            );
            for (j, p) in bvh.world_positions(f).iter().enumerate() {
                for a in 0..3 {
                    assert!((xyz[3 * j + a] - p[a]).abs() < 1e-3, "frame {f} joint {j}");
                }
                let q = &wxyz[4 * j..4 * j + 4];
                assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-9);
            }
        }
        assert_eq!(
            voxkin_sequence_pose(seq, 12, xyz.as_mut_ptr(), null_mut(), n),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        // A push makes the result stale: finish is due again.
        push(seq, 0);
        assert_eq!(voxkin_sequence_joint_count(seq), 0);
        assert_eq!(
            voxkin_sequence_pose(seq, 0, xyz.as_mut_ptr(), null_mut(), n),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert_eq!(
            voxkin_sequence_finish(null_mut()),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        voxkin_sequence_free(seq);
        voxkin_solver_free(solver);
    }
}

/// A sequence of `n` solved frames of `name` pushed through the ABI, and
/// an unsolved one at the end.
unsafe fn pushed_sequence(name: &str, n: usize) -> *mut voxkin_sequence {
    let s = preset(name, n).unwrap();
    let mut solver = null_mut();
    voxkin_solver_new(&mut solver);
    let mut seq = null_mut();
    assert_eq!(
        voxkin_sequence_new(30.0, 6.0, &mut seq),
        voxkin_status::VOXKIN_STATUS_OK
    );
    for t in 0..n {
        let pts: Vec<f64> = s
            .scan(t, 20.0)
            .unwrap()
            .centres()
            .into_iter()
            .flatten()
            .collect();
        let mut vol = null_mut();
        voxkin_volume_from_points(pts.as_ptr(), pts.len() / 3, 3, 20.0, &mut vol);
        let mut frame = null_mut();
        assert_eq!(
            voxkin_solver_solve(solver, vol, &mut frame),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(
            voxkin_sequence_push(seq, frame),
            voxkin_status::VOXKIN_STATUS_OK
        );
        voxkin_frame_free(frame);
        voxkin_volume_free(vol);
    }
    assert_eq!(
        voxkin_sequence_push(seq, null()),
        voxkin_status::VOXKIN_STATUS_OK
    );
    voxkin_solver_free(solver);
    seq
}

/// What the progress callback saw, and the stage at which it cancels.
struct Seen {
    calls: Vec<(String, usize, usize)>,
    cancel_at: Option<&'static str>,
}

unsafe extern "C" fn observe(
    user: *mut std::ffi::c_void,
    stage: *const std::ffi::c_char,
    done: usize,
    total: usize,
) -> i32 {
    let seen = &mut *(user as *mut Seen);
    let stage = std::ffi::CStr::from_ptr(stage)
        .to_str()
        .unwrap()
        .to_string();
    let stop = seen.cancel_at == Some(stage.as_str()) && done > 0;
    seen.calls.push((stage, done, total));
    i32::from(stop)
}

#[test]
fn progress_is_reported_stage_by_stage_and_a_callback_can_cancel() {
    unsafe {
        let seq = pushed_sequence("human_waving", 10);
        let mut seen = Seen {
            calls: Vec::new(),
            cancel_at: None,
        };
        let user = &mut seen as *mut Seen as *mut std::ffi::c_void;
        assert_eq!(
            voxkin_sequence_set_progress(null_mut(), Some(observe), user),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert_eq!(
            voxkin_sequence_set_progress(seq, Some(observe), user),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(voxkin_sequence_finish(seq), voxkin_status::VOXKIN_STATUS_OK);
        let stages: Vec<&str> = seen.calls.iter().map(|c| c.0.as_str()).collect();
        assert_eq!(&stages[..4], ["normalise", "normalise", "motion", "motion"]);
        assert!(stages[4..].iter().all(|s| *s == "track"), "{stages:?}");
        // Every tracking sweep runs from 0 to the frame count (11 frames).
        let ends = seen
            .calls
            .iter()
            .filter(|c| c.0 == "track" && c.1 == c.2)
            .count();
        assert!(ends >= 1, "{:?}", seen.calls);
        assert!(seen
            .calls
            .iter()
            .all(|c| c.1 <= c.2 && (c.0 != "track" || c.2 == 11)));
        let joints = voxkin_sequence_joint_count(seq);
        assert!(joints > 0);
        // Cancelled in the first tracking sweep: the call fails, keeps
        // nothing and writes nothing.
        seen.calls.clear();
        seen.cancel_at = Some("track");
        assert_eq!(
            voxkin_sequence_finish(seq),
            voxkin_status::VOXKIN_STATUS_CANCELLED
        );
        assert!(last_error().contains("cancelled"), "{}", last_error());
        assert_eq!(voxkin_sequence_joint_count(seq), 0, "nothing kept");
        let calls = seen.calls.len();
        // The sweep's start and its first frame, which cancels; no report
        // after it.
        assert_eq!(
            seen.calls[calls - 2..],
            [("track".to_string(), 0, 11), ("track".to_string(), 1, 11)],
            "{:?}",
            seen.calls
        );
        assert_eq!(seen.calls.iter().filter(|c| c.0 == "track").count(), 2);
        let dir = tempfile::tempdir().unwrap();
        let path = CString::new(dir.path().join("c.bvh").to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_sequence_write_bvh(seq, path.as_ptr(), 1000.0),
            voxkin_status::VOXKIN_STATUS_CANCELLED
        );
        assert!(seen.calls.len() > calls);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "no file");
        // NULL removes the callback.
        assert_eq!(
            voxkin_sequence_set_progress(seq, None, null_mut()),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let calls = seen.calls.len();
        assert_eq!(voxkin_sequence_finish(seq), voxkin_status::VOXKIN_STATUS_OK);
        assert_eq!(seen.calls.len(), calls);
        assert_eq!(voxkin_sequence_joint_count(seq), joints);
        voxkin_sequence_free(seq);
    }
}

#[test]
fn the_sidecar_comes_in_memory_and_as_a_file_and_matches_the_motion() {
    unsafe {
        let seq = pushed_sequence("human_jumping_jacks", 8);
        let mut needed = 0usize;
        assert_eq!(
            voxkin_sequence_sidecar(seq, 1000.0, null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("voxkin_sequence_finish"));
        assert_eq!(voxkin_sequence_finish(seq), voxkin_status::VOXKIN_STATUS_OK);
        assert_eq!(
            voxkin_sequence_sidecar(seq, f64::NAN, null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        let json = text(|b, l, n| voxkin_sequence_sidecar(seq, 1000.0, b, l, n));
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["bvh_units"], "m");
        assert_eq!(v["fps"], 30.0);
        let frames = v["frames"].as_array().unwrap();
        assert_eq!(frames.len(), 9);
        assert_eq!(frames[8]["unsolved"], true);
        assert!(frames[0]["voxels"].as_u64().unwrap() > 100);
        assert!(
            frames[0]["skeleton_curve"]["points"]
                .as_array()
                .unwrap()
                .len()
                > 10
        );
        // The sidecar's world joint positions are the pose call's.
        let n = voxkin_sequence_joint_count(seq);
        let mut xyz = vec![0.0; 3 * n];
        assert_eq!(
            voxkin_sequence_pose(seq, 3, xyz.as_mut_ptr(), null_mut(), n),
            voxkin_status::VOXKIN_STATUS_OK
        );
        for j in 0..n {
            let name = text(|b, l, k| voxkin_sequence_joint_name(seq, j, b, l, k));
            let p = &frames[3]["joint_positions_mm"][&name];
            for a in 0..3 {
                assert!(
                    (p[a].as_f64().unwrap() - xyz[3 * j + a]).abs() < 1e-6,
                    "{name}"
                );
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let path = CString::new(dir.path().join("m.json").to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_sequence_write_sidecar(seq, path.as_ptr(), 1000.0),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(
            std::fs::read_to_string(dir.path().join("m.json")).unwrap(),
            json
        );
        let bad = CString::new("/nonexistent-dir/m.json").unwrap();
        assert_eq!(
            voxkin_sequence_write_sidecar(seq, bad.as_ptr(), 1000.0),
            voxkin_status::VOXKIN_STATUS_IO
        );
        assert!(last_error().contains("nonexistent-dir"));
        assert_eq!(
            voxkin_sequence_write_sidecar(null(), path.as_ptr(), 1000.0),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        voxkin_sequence_free(seq);
    }
}

#[test]
fn a_live_tracker_follows_the_take_its_model_came_from_frame_by_frame() {
    unsafe {
        let seq = pushed_sequence("human_waving", 16);
        let (k, v) = (
            CString::new("cutoff_hz").unwrap(),
            CString::new("off").unwrap(),
        );
        assert_eq!(
            voxkin_sequence_set_option(seq, k.as_ptr(), v.as_ptr()),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let dir = tempfile::tempdir().unwrap();
        let model = CString::new(dir.path().join("actor.json").to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_sequence_write_model(seq, model.as_ptr()),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(voxkin_sequence_finish(seq), voxkin_status::VOXKIN_STATUS_OK);
        let mut tr = null_mut();
        let missing = CString::new(dir.path().join("none.json").to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_tracker_new(missing.as_ptr(), &mut tr),
            voxkin_status::VOXKIN_STATUS_IO
        );
        assert!(last_error().contains("none.json"));
        assert_eq!(
            voxkin_tracker_new(model.as_ptr(), null_mut()),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert_eq!(
            voxkin_tracker_new(model.as_ptr(), &mut tr),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let n = voxkin_tracker_joint_count(tr);
        assert_eq!(n, voxkin_sequence_joint_count(seq));
        let mut parents = vec![0i64; n];
        assert_eq!(
            voxkin_tracker_joint_parents(tr, parents.as_mut_ptr(), n),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(parents[0], -1);
        assert_eq!(
            text(|b, l, k| voxkin_tracker_joint_name(tr, 0, b, l, k)),
            text(|b, l, k| voxkin_sequence_joint_name(seq, 0, b, l, k))
        );
        let (bad_k, bad_v) = (CString::new("up").unwrap(), CString::new("x").unwrap());
        assert_eq!(
            voxkin_tracker_set_option(tr, bad_k.as_ptr(), bad_v.as_ptr()),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        let tget = |k, b, l, n| voxkin_tracker_get_option(tr, k, b, l, n);
        assert_eq!(get(tget, "up"), "y", "unchanged when refused");
        let z = CString::new("z").unwrap();
        assert_eq!(
            voxkin_tracker_set_option(tr, bad_k.as_ptr(), z.as_ptr()),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(get(tget, "up"), "z");
        let y = CString::new("y").unwrap();
        voxkin_tracker_set_option(tr, bad_k.as_ptr(), y.as_ptr());
        let mut needed = 0;
        assert_eq!(
            voxkin_tracker_get_option(null(), bad_k.as_ptr(), null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        // The same take, one volume per call: the poses of the batch track.
        let s = preset("human_waving", 16).unwrap();
        let (mut xyz, mut wxyz) = (vec![0.0; 3 * n], vec![0.0; 4 * n]);
        let mut batch = vec![0.0; 3 * n];
        let mut worst: f64 = 0.0;
        for t in 0..16 {
            let pts: Vec<f64> = s
                .scan(t, 20.0)
                .unwrap()
                .centres()
                .into_iter()
                .flatten()
                .collect();
            let mut vol = null_mut();
            voxkin_volume_from_points(pts.as_ptr(), pts.len() / 3, 3, 20.0, &mut vol);
            let mut q = voxkin_track_quality::default();
            assert_eq!(
                voxkin_tracker_track(tr, vol, xyz.as_mut_ptr(), wxyz.as_mut_ptr(), n, &mut q),
                voxkin_status::VOXKIN_STATUS_OK
            );
            if t == 0 {
                assert_eq!(
                    voxkin_tracker_track(tr, vol, xyz.as_mut_ptr(), null_mut(), n - 1, null_mut()),
                    voxkin_status::VOXKIN_STATUS_BUFFER_TOO_SMALL
                );
            }
            assert!(q.coverage > 0.7 && q.predicted == 0, "frame {t}: {q:?}");
            voxkin_sequence_pose(seq, t, batch.as_mut_ptr(), null_mut(), n);
            let mean = (0..n)
                .map(|j| {
                    (0..3)
                        .map(|a| (xyz[3 * j + a] - batch[3 * j + a]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .sum::<f64>()
                / n as f64;
            worst = worst.max(mean);
            for j in 0..n {
                let norm: f64 = wxyz[4 * j..4 * j + 4].iter().map(|x| x * x).sum();
                assert!((norm - 1.0).abs() < 1e-9);
            }
            voxkin_volume_free(vol);
        }
        assert!(
            worst < 10.0,
            "live against batch: worst mean joint distance {worst:.1} mm"
        );
        // An empty volume: the prediction, flagged.
        let mut empty = null_mut();
        voxkin_volume_from_points(null(), 0, 3, 20.0, &mut empty);
        let mut q = voxkin_track_quality::default();
        if !empty.is_null() {
            assert_eq!(
                voxkin_tracker_track(tr, empty, xyz.as_mut_ptr(), null_mut(), n, &mut q),
                voxkin_status::VOXKIN_STATUS_OK
            );
            assert_eq!(q.predicted, 1);
            voxkin_volume_free(empty);
        }
        assert_eq!(voxkin_tracker_reset(tr), voxkin_status::VOXKIN_STATUS_OK);
        assert_eq!(
            voxkin_tracker_track(null_mut(), null(), null_mut(), null_mut(), 0, null_mut()),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        voxkin_tracker_free(tr);
        voxkin_tracker_free(null_mut());
        voxkin_sequence_free(seq);
    }
}

/// `_get_option` of one handle, through the copy-out rule.
unsafe fn get(
    f: impl Fn(*const std::ffi::c_char, *mut std::ffi::c_char, usize, *mut usize) -> voxkin_status,
    key: &str,
) -> String {
    let k = CString::new(key).unwrap();
    text(|b, l, n| f(k.as_ptr(), b, l, n))
}

#[test]
fn every_option_table_is_described_read_and_set_through_the_abi() {
    unsafe {
        // The tables, as the Python binding and help texts read them.
        for t in ["solver", "sequence", "carver", "tracker"] {
            let name = CString::new(t).unwrap();
            let json = text(|b, l, n| voxkin_options_describe(name.as_ptr(), b, l, n));
            let v: serde_json::Value = serde_json::from_str(&json).unwrap();
            let rows = v.as_array().unwrap();
            assert!(!rows.is_empty(), "{t}");
            for r in rows {
                for f in ["key", "values", "default", "help"] {
                    assert!(r[f].is_string(), "{t}: {r}");
                }
            }
        }
        let shells = serde_json::from_str::<serde_json::Value>(&{
            let name = CString::new("solver").unwrap();
            text(|b, l, n| voxkin_options_describe(name.as_ptr(), b, l, n))
        })
        .unwrap();
        assert_eq!(shells[0]["key"], "shells");
        assert_eq!(shells[0]["default"], "25");
        let nope = CString::new("camera").unwrap();
        let mut needed = 0;
        assert_eq!(
            voxkin_options_describe(nope.as_ptr(), null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("tables: solver"), "{}", last_error());
        assert_eq!(
            voxkin_options_describe(null(), null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );

        // Solver: set, read back, refuse, and keep the old value.
        let mut solver = null_mut();
        assert_eq!(
            voxkin_solver_new(&mut solver),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let sget = |k, b, l, n| voxkin_solver_get_option(solver, k, b, l, n);
        assert_eq!(get(sget, "neighbours"), "18");
        let (k, v) = (
            CString::new("neighbours").unwrap(),
            CString::new("knn:8").unwrap(),
        );
        assert_eq!(
            voxkin_solver_set_option(solver, k.as_ptr(), v.as_ptr()),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(get(sget, "neighbours"), "knn:8");
        let bad = CString::new("knn:99").unwrap();
        assert_eq!(
            voxkin_solver_set_option(solver, k.as_ptr(), bad.as_ptr()),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert_eq!(get(sget, "neighbours"), "knn:8", "unchanged when refused");
        let unknown = CString::new("wobble").unwrap();
        assert_eq!(
            voxkin_solver_get_option(solver, unknown.as_ptr(), null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("unknown option 'wobble'"));
        assert_eq!(
            voxkin_solver_get_option(null(), k.as_ptr(), null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert_eq!(
            voxkin_solver_get_option(solver, null(), null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert_eq!(
            voxkin_solver_get_option(solver, k.as_ptr(), null_mut(), 0, null_mut()),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        voxkin_solver_free(solver);

        // Sequence: the values its constructor took, and an unreadable model.
        let mut seq = null_mut();
        assert_eq!(
            voxkin_sequence_new(60.0, 0.0, &mut seq),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let qget = |k, b, l, n| voxkin_sequence_get_option(seq, k, b, l, n);
        assert_eq!(get(qget, "fps"), "60");
        assert_eq!(get(qget, "cutoff_hz"), "off");
        assert_eq!(get(qget, "body_model"), "none");
        let (k, v) = (
            CString::new("cutoff_hz").unwrap(),
            CString::new("31").unwrap(),
        );
        assert_eq!(
            voxkin_sequence_set_option(seq, k.as_ptr(), v.as_ptr()),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT,
            "above Nyquist at 60 fps"
        );
        assert!(last_error().contains("Nyquist"), "{}", last_error());
        let (k, v) = (
            CString::new("body_model").unwrap(),
            CString::new("/nonexistent/actor.json").unwrap(),
        );
        assert_eq!(
            voxkin_sequence_set_option(seq, k.as_ptr(), v.as_ptr()),
            voxkin_status::VOXKIN_STATUS_IO
        );
        assert!(last_error().contains("actor.json"), "{}", last_error());
        voxkin_sequence_free(seq);

        // Carver: its rig-dependent rule (min_views against the cameras) too.
        let cams = RingRig {
            cameras: 3,
            width: 64,
            image_height: 48,
            focal: 70.0,
            ..RingRig::default()
        }
        .build();
        let names: Vec<CString> = cams
            .iter()
            .map(|c| CString::new(c.name.clone()).unwrap())
            .collect();
        let descs = camera_descs(&cams, &names, false);
        let mut rig = null_mut();
        assert_eq!(
            voxkin_rig_new(descs.as_ptr(), descs.len(), &mut rig),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let bounds = [-1000.0, 0.0, -800.0, 1000.0, 2000.0, 800.0];
        let mut carver = null_mut();
        assert_eq!(
            voxkin_carver_new(rig, bounds.as_ptr(), 100.0, 0, 127, &mut carver),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let cget = |k, b, l, n| voxkin_carver_get_option(carver, k, b, l, n);
        assert_eq!(get(cget, "min_views"), "all");
        assert_eq!(get(cget, "exhaustive"), "off");
        let (k, v) = (
            CString::new("min_views").unwrap(),
            CString::new("2").unwrap(),
        );
        assert_eq!(
            voxkin_carver_set_option(carver, k.as_ptr(), v.as_ptr()),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(get(cget, "min_views"), "2");
        let four = CString::new("4").unwrap();
        assert_eq!(
            voxkin_carver_set_option(carver, k.as_ptr(), four.as_ptr()),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert_eq!(get(cget, "min_views"), "2");
        voxkin_carver_free(carver);
        voxkin_rig_free(rig);
    }
}

#[test]
fn a_frame_shipped_as_text_gives_the_same_sequence_as_the_frame_itself() {
    unsafe {
        let s = preset("tripod_tail", 10).unwrap();
        let mut solver = null_mut();
        voxkin_solver_new(&mut solver);
        let (mut direct, mut shipped) = (null_mut(), null_mut());
        voxkin_sequence_new(30.0, 6.0, &mut direct);
        voxkin_sequence_new(30.0, 6.0, &mut shipped);
        for t in 0..10 {
            let pts: Vec<f64> = s
                .scan(t, 20.0)
                .unwrap()
                .centres()
                .into_iter()
                .flatten()
                .collect();
            let mut vol = null_mut();
            voxkin_volume_from_points(pts.as_ptr(), pts.len() / 3, 3, 20.0, &mut vol);
            let mut frame = null_mut();
            assert_eq!(
                voxkin_solver_solve(solver, vol, &mut frame),
                voxkin_status::VOXKIN_STATUS_OK
            );
            let json = text(|b, l, n| voxkin_frame_serialize(frame, b, l, n));
            let mut back = null_mut();
            assert_eq!(
                voxkin_frame_deserialize(json.as_ptr() as *const _, json.len(), &mut back),
                voxkin_status::VOXKIN_STATUS_OK,
                "{}",
                last_error()
            );
            assert_eq!(
                voxkin_frame_node_count(back),
                voxkin_frame_node_count(frame)
            );
            assert_eq!(
                voxkin_sequence_push(direct, frame),
                voxkin_status::VOXKIN_STATUS_OK
            );
            assert_eq!(
                voxkin_sequence_push(shipped, back),
                voxkin_status::VOXKIN_STATUS_OK
            );
            voxkin_frame_free(back);
            voxkin_frame_free(frame);
            voxkin_volume_free(vol);
        }
        for seq in [direct, shipped] {
            assert_eq!(voxkin_sequence_finish(seq), voxkin_status::VOXKIN_STATUS_OK);
        }
        let a = text(|b, l, n| voxkin_sequence_bvh(direct, 1000.0, b, l, n));
        let b = text(|b, l, n| voxkin_sequence_bvh(shipped, 1000.0, b, l, n));
        assert!(a.starts_with("HIERARCHY"));
        assert_eq!(a, b, "the same BVH, byte for byte");

        // Not a frame: named, nothing written.
        let mut out = null_mut();
        for (bad, needle) in [
            ("{", "not a voxkin frame"),
            ("{\"format\":\"voxkin-frame\",\"version\":2}", "version 2"),
            ("[1,2,3]", "not a voxkin frame"),
        ] {
            assert_eq!(
                voxkin_frame_deserialize(bad.as_ptr() as *const _, bad.len(), &mut out),
                voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
            );
            assert!(last_error().contains(needle), "{}", last_error());
            assert!(out.is_null());
        }
        let bytes = [0xffu8, 0xfe];
        assert_eq!(
            voxkin_frame_deserialize(bytes.as_ptr() as *const _, 2, &mut out),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(last_error().contains("UTF-8"));
        assert_eq!(
            voxkin_frame_deserialize(null(), 0, &mut out),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        let mut needed = 0;
        assert_eq!(
            voxkin_frame_serialize(null(), null_mut(), 0, &mut needed),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        voxkin_sequence_free(direct);
        voxkin_sequence_free(shipped);
        voxkin_solver_free(solver);
    }
}

/// A handle address that may cross threads (the C ABI's rule: `const`
/// handles are shared).
struct Shared<T>(*const T);
impl<T> Clone for Shared<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Shared<T> {}
// SAFETY: the ABI documents carvers and solvers as shareable through const
// pointers; this test is what checks it.
unsafe impl<T> Send for Shared<T> {}
// SAFETY: as above.
unsafe impl<T> Sync for Shared<T> {}

#[test]
fn two_threads_sharing_a_carver_and_a_solver_get_the_serial_results() {
    let s = preset("human_waving", 8).unwrap();
    let cams = RingRig {
        cameras: 4,
        width: 240,
        image_height: 180,
        focal: 260.0,
        ..RingRig::default()
    }
    .build();
    let names: Vec<CString> = cams
        .iter()
        .map(|c| CString::new(c.name.clone()).unwrap())
        .collect();
    let masks: Vec<Vec<Vec<u8>>> = (0..8)
        .map(|t| cams.iter().map(|c| s.silhouette(t, c)).collect())
        .collect();
    unsafe {
        let descs = camera_descs(&cams, &names, false);
        let mut rig = null_mut();
        assert_eq!(
            voxkin_rig_new(descs.as_ptr(), descs.len(), &mut rig),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let bounds = [-1000.0, 0.0, -800.0, 1000.0, 2000.0, 800.0];
        let (mut carver, mut solver) = (null_mut(), null_mut());
        voxkin_carver_new(rig, bounds.as_ptr(), 25.0, 0, 127, &mut carver);
        voxkin_solver_new(&mut solver);
        let (c, v) = (
            Shared(carver as *const voxkin_carver),
            Shared(solver as *const voxkin_solver),
        );
        // One frame: its voxel centres and skeleton-curve nodes.
        let one = move |frame: &[Vec<u8>]| -> (Vec<f64>, Vec<f64>) {
            let (c, v) = (c, v); // the Shared wrappers, not their raw fields
            let views: Vec<voxkin_mask> = frame
                .iter()
                .map(|m| voxkin_mask {
                    data: m.as_ptr(),
                    width: 240,
                    height: 180,
                    stride: 240,
                })
                .collect();
            let mut vol = null_mut();
            assert_eq!(
                voxkin_carver_carve(c.0, views.as_ptr(), views.len(), &mut vol),
                voxkin_status::VOXKIN_STATUS_OK
            );
            let n = voxkin_volume_len(vol);
            let mut xyz = vec![0.0; 3 * n];
            let mut written = 0;
            voxkin_volume_centres(vol, xyz.as_mut_ptr(), n, &mut written);
            let mut f = null_mut();
            assert_eq!(
                voxkin_solver_solve(v.0, vol, &mut f),
                voxkin_status::VOXKIN_STATUS_OK
            );
            let k = voxkin_frame_node_count(f);
            let (mut nodes, mut parents) = (vec![0.0; 3 * k], vec![0i64; k]);
            voxkin_frame_nodes(f, nodes.as_mut_ptr(), parents.as_mut_ptr(), k);
            voxkin_frame_free(f);
            voxkin_volume_free(vol);
            (xyz, nodes)
        };
        let serial: Vec<_> = masks.iter().map(|m| one(m)).collect();
        let (even, odd): (Vec<usize>, Vec<usize>) = (0..8).partition(|t| t % 2 == 0);
        let parallel: Vec<_> = std::thread::scope(|sc| {
            let a = sc.spawn(|| {
                even.iter()
                    .map(|&t| (t, one(&masks[t])))
                    .collect::<Vec<_>>()
            });
            let b = sc.spawn(|| odd.iter().map(|&t| (t, one(&masks[t]))).collect::<Vec<_>>());
            let mut all = a.join().unwrap();
            all.extend(b.join().unwrap());
            all.sort_by_key(|x| x.0);
            all.into_iter().map(|x| x.1).collect()
        });
        assert!(serial
            .iter()
            .all(|(xyz, nodes)| xyz.len() > 300 && nodes.len() > 6));
        assert_eq!(
            parallel, serial,
            "two threads, one carver and one solver: the serial results"
        );
        voxkin_solver_free(solver);
        voxkin_carver_free(carver);
        voxkin_rig_free(rig);
    }
}

#[test]
fn a_tracker_takes_masks_as_carving_then_tracking_does() {
    let s = preset("human_waving", 12).unwrap();
    let cams = RingRig {
        cameras: 4,
        width: 240,
        image_height: 180,
        focal: 260.0,
        ..RingRig::default()
    }
    .build();
    let names: Vec<CString> = cams
        .iter()
        .map(|c| CString::new(c.name.clone()).unwrap())
        .collect();
    let masks: Vec<Vec<Vec<u8>>> = (0..12)
        .map(|t| cams.iter().map(|c| s.silhouette(t, c)).collect())
        .collect();
    let views = |t: usize| -> Vec<voxkin_mask> {
        masks[t]
            .iter()
            .map(|m| voxkin_mask {
                data: m.as_ptr(),
                width: 240,
                height: 180,
                stride: 240,
            })
            .collect()
    };
    unsafe {
        let descs = camera_descs(&cams, &names, false);
        let mut rig = null_mut();
        voxkin_rig_new(descs.as_ptr(), descs.len(), &mut rig);
        let bounds = [-1000.0, 0.0, -800.0, 1000.0, 2000.0, 800.0];
        let (mut carver, mut solver, mut seq) = (null_mut(), null_mut(), null_mut());
        voxkin_carver_new(rig, bounds.as_ptr(), 25.0, 0, 127, &mut carver);
        voxkin_solver_new(&mut solver);
        voxkin_sequence_new(30.0, 6.0, &mut seq);
        for t in 0..12 {
            let v = views(t);
            let mut vol = null_mut();
            voxkin_carver_carve(carver, v.as_ptr(), v.len(), &mut vol);
            let mut f = null_mut();
            assert_eq!(
                voxkin_solver_solve(solver, vol, &mut f),
                voxkin_status::VOXKIN_STATUS_OK
            );
            voxkin_sequence_push(seq, f);
            voxkin_frame_free(f);
            voxkin_volume_free(vol);
        }
        let dir = tempfile::tempdir().unwrap();
        let model = CString::new(dir.path().join("actor.json").to_str().unwrap()).unwrap();
        assert_eq!(
            voxkin_sequence_write_model(seq, model.as_ptr()),
            voxkin_status::VOXKIN_STATUS_OK,
            "{}",
            last_error()
        );
        let (mut by_masks, mut by_volume) = (null_mut(), null_mut());
        voxkin_tracker_new(model.as_ptr(), &mut by_masks);
        voxkin_tracker_new(model.as_ptr(), &mut by_volume);
        let n = voxkin_tracker_joint_count(by_masks);
        for t in 0..12 {
            let v = views(t);
            let (mut a, mut b) = (vec![0.0; 3 * n], vec![0.0; 3 * n]);
            let (mut qa, mut qb) = (
                std::mem::zeroed::<voxkin_track_quality>(),
                std::mem::zeroed::<voxkin_track_quality>(),
            );
            assert_eq!(
                voxkin_tracker_track_masks(
                    by_masks,
                    carver,
                    v.as_ptr(),
                    v.len(),
                    a.as_mut_ptr(),
                    null_mut(),
                    n,
                    &mut qa
                ),
                voxkin_status::VOXKIN_STATUS_OK,
                "{}",
                last_error()
            );
            let mut vol = null_mut();
            voxkin_carver_carve(carver, v.as_ptr(), v.len(), &mut vol);
            voxkin_tracker_track(by_volume, vol, b.as_mut_ptr(), null_mut(), n, &mut qb);
            voxkin_volume_free(vol);
            assert_eq!(a, b, "frame {t}: the same pose");
            assert_eq!(qa.cost, qb.cost);
            assert!(qa.coverage > 0.5, "frame {t}: coverage {}", qa.coverage);
        }
        let v = views(0);
        let mut xyz = vec![0.0; 3 * n];
        assert_eq!(
            voxkin_tracker_track_masks(
                by_masks,
                carver,
                v.as_ptr(),
                3,
                xyz.as_mut_ptr(),
                null_mut(),
                n,
                null_mut()
            ),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert!(
            last_error().contains("3 masks for 4 cameras"),
            "{}",
            last_error()
        );
        assert_eq!(
            voxkin_tracker_track_masks(
                by_masks,
                null(),
                v.as_ptr(),
                4,
                xyz.as_mut_ptr(),
                null_mut(),
                n,
                null_mut()
            ),
            voxkin_status::VOXKIN_STATUS_NULL_POINTER
        );
        assert_eq!(
            voxkin_tracker_track_masks(
                by_masks,
                carver,
                v.as_ptr(),
                4,
                xyz.as_mut_ptr(),
                null_mut(),
                n - 1,
                null_mut()
            ),
            voxkin_status::VOXKIN_STATUS_BUFFER_TOO_SMALL
        );
        for tr in [by_masks, by_volume] {
            voxkin_tracker_free(tr);
        }
        voxkin_sequence_free(seq);
        voxkin_solver_free(solver);
        voxkin_carver_free(carver);
        voxkin_rig_free(rig);
    }
}
