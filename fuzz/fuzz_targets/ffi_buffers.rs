#![no_main]
//! The C entry points that take buffers, strides and strings, called as a C
//! host would (every buffer as large as the call says), with fuzzer-chosen
//! counts, strides, sizes and option strings.
use libfuzzer_sys::fuzz_target;
use std::ffi::CString;
use voxkin::ffi::*;

#[derive(arbitrary::Arbitrary, Debug)]
struct Call {
    points: Vec<f64>,
    stride: u8,
    voxel_size: f64,
    masks: Vec<(u8, u8, u8, u8)>,
    option: (String, String),
    seq: (f64, f64),
    nodes_capacity: u16,
}

fuzz_target!(|c: Call| unsafe {
    let stride = c.stride as usize;
    // The most points a buffer of this length holds at this stride.
    let count = if c.points.len() < 3 {
        0
    } else {
        (c.points.len() - 3) / stride.max(1) + 1
    };
    let mut vol = std::ptr::null_mut();
    let st = voxkin_volume_from_points(c.points.as_ptr(), count, stride, c.voxel_size, &mut vol);
    if st == voxkin_status::VOXKIN_STATUS_OK {
        let n = voxkin_volume_len(vol);
        let mut out = vec![0.0; 3 * n];
        let mut written = 0;
        assert_eq!(
            voxkin_volume_centres(vol, out.as_mut_ptr(), n, &mut written),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let mut solver = std::ptr::null_mut();
        assert_eq!(
            voxkin_solver_new(&mut solver),
            voxkin_status::VOXKIN_STATUS_OK
        );
        if let (Ok(k), Ok(v)) = (
            CString::new(c.option.0.clone()),
            CString::new(c.option.1.clone()),
        ) {
            let _ = voxkin_solver_set_option(solver, k.as_ptr(), v.as_ptr());
        }
        if n <= 3000 {
            let mut frame = std::ptr::null_mut();
            if voxkin_solver_solve(solver, vol, &mut frame) == voxkin_status::VOXKIN_STATUS_OK {
                let cap = c.nodes_capacity as usize;
                let mut xyz = vec![0.0; 3 * cap];
                let mut parents = vec![0i64; cap];
                let _ = voxkin_frame_nodes(frame, xyz.as_mut_ptr(), parents.as_mut_ptr(), cap);
                voxkin_frame_free(frame);
            }
        }
        voxkin_solver_free(solver);
    }
    voxkin_volume_free(vol);

    let mut seq = std::ptr::null_mut();
    if voxkin_sequence_new(c.seq.0, c.seq.1, &mut seq) == voxkin_status::VOXKIN_STATUS_OK {
        if let (Ok(k), Ok(v)) = (CString::new(c.option.0), CString::new(c.option.1)) {
            if !k.as_bytes().starts_with(b"body_model") {
                let _ = voxkin_sequence_set_option(seq, k.as_ptr(), v.as_ptr());
            }
        }
        voxkin_sequence_free(seq);
    }

    // Masks of fuzzer-chosen size and stride over buffers that hold them.
    let bufs: Vec<Vec<u8>> = c
        .masks
        .iter()
        .take(4)
        .map(|&(w, h, pad, fill)| {
            let (h, stride) = (h as usize, w as usize + pad as usize % 8);
            vec![fill; stride * h.max(1)]
        })
        .collect();
    let masks: Vec<voxkin_mask> = c
        .masks
        .iter()
        .take(4)
        .zip(&bufs)
        .map(|(&(w, h, pad, _), b)| voxkin_mask {
            data: b.as_ptr(),
            width: w as usize,
            height: h as usize,
            stride: w as usize + pad as usize % 8,
        })
        .collect();
    if let Some(carver) = carver() {
        let mut v = std::ptr::null_mut();
        let _ = voxkin_carver_carve(carver.0, masks.as_ptr(), masks.len(), &mut v);
        voxkin_volume_free(v);
    }
});

struct Shared(*mut voxkin_carver);
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

fn carver() -> Option<&'static Shared> {
    static C: std::sync::OnceLock<Option<Shared>> = std::sync::OnceLock::new();
    C.get_or_init(|| unsafe {
        let dir = std::env::temp_dir().join(format!("voxkin-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok()?;
        let path = dir.join("rig.toml");
        std::fs::write(&path, "[cam_0]\nname = \"a\"\nsize = [ 64, 48,]\nmatrix = [ [ 60.0, 0.0, 32.0,], [ 0.0, 60.0, 24.0,], [ 0.0, 0.0, 1.0,],]\ndistortions = [ 0.0, 0.0, 0.0, 0.0, 0.0,]\nrotation = [ 0.0, 0.0, 0.0,]\ntranslation = [ 0.0, 0.0, 2000.0,]\n\n[cam_1]\nname = \"b\"\nsize = [ 32, 24,]\nmatrix = [ [ 30.0, 0.0, 16.0,], [ 0.0, 30.0, 12.0,], [ 0.0, 0.0, 1.0,],]\ndistortions = [ 0.0, 0.0, 0.0, 0.0, 0.0,]\nrotation = [ 0.0, 1.5707963, 0.0,]\ntranslation = [ 0.0, 0.0, 2000.0,]\n").ok()?;
        let p = CString::new(path.to_str()?).ok()?;
        let mut rig = std::ptr::null_mut();
        if voxkin_rig_load(p.as_ptr(), 1.0, &mut rig) != voxkin_status::VOXKIN_STATUS_OK {
            return None;
        }
        let bounds = [-300.0, -300.0, -300.0, 300.0, 300.0, 300.0];
        let mut c = std::ptr::null_mut();
        let st = voxkin_carver_new(rig, bounds.as_ptr(), 50.0, 0, 127, &mut c);
        voxkin_rig_free(rig);
        (st == voxkin_status::VOXKIN_STATUS_OK).then_some(Shared(c))
    })
    .as_ref()
}
