//! `voxkin_rig` and `voxkin_camera`: a calibrated rig, from a file or from memory.

#![allow(non_camel_case_types)]

use super::*;

/// A calibrated rig (immutable; shareable across threads).
pub struct voxkin_rig {
    pub(super) inner: Rig,
}

/// Loads a calibration (anipose/FreeMoCap/Pose2Sim TOML, EasyMocap YAML,
/// Middlebury par); `mm_per_unit` <= 0 uses the format's unit.
#[no_mangle]
pub unsafe extern "C" fn voxkin_rig_load(
    path: *const c_char,
    mm_per_unit: f64,
    out: *mut *mut voxkin_rig,
) -> voxkin_status {
    run(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let p = unsafe { path_arg(path, "path") }?;
        if mm_per_unit.is_nan() || mm_per_unit == f64::INFINITY {
            return Err(invalid(format!(
                "mm_per_unit must be finite (or <= 0 for the format's unit), got {}",
                crate::text::num(mm_per_unit)
            )));
        }
        let rig = load_rig(&p, (mm_per_unit > 0.0).then_some(mm_per_unit))?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_rig { inner: rig }) };
        Ok(())
    })
}

/// One camera given in memory (OpenCV's model).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct voxkin_camera {
    /// Name (UTF-8, NUL-terminated; unique in the rig).
    pub name: *const c_char,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// `{fx, s, cx, 0, fy, cy, 0, 0, 1}`, row-major.
    pub k: [f64; 9],
    /// `{k1, k2, p1, p2, k3}`.
    pub dist: [f64; 5],
    /// World-to-camera rotation, row-major (`x_cam = R X + t`); ignored
    /// when `use_rvec` is non-zero.
    pub r: [f64; 9],
    /// The rotation as a Rodrigues vector (axis times angle, radians), used
    /// when `use_rvec` is non-zero.
    pub rvec: [f64; 3],
    /// Non-zero: take the rotation from `rvec`.
    pub use_rvec: i32,
    /// World-to-camera translation, in units of `mm_per_unit` mm.
    pub t: [f64; 3],
    /// Millimetres per unit of `t` (1 for mm, 1000 for m).
    pub mm_per_unit: f64,
}

/// A rig from `count` cameras given in memory (no file), checked like a
/// calibration file: image sizes, the intrinsic matrix's form, finite
/// numbers, a rotation, unique non-empty names.
#[no_mangle]
pub unsafe extern "C" fn voxkin_rig_new(
    cameras: *const voxkin_camera,
    count: usize,
    out: *mut *mut voxkin_rig,
) -> voxkin_status {
    run(|| {
        if cameras.is_null() || out.is_null() {
            return Err(null("cameras or out"));
        }
        if count == 0 {
            return Err(invalid("count must be > 0"));
        }
        check_span("cameras", count, std::mem::size_of::<voxkin_camera>())?;
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let cams = unsafe { std::slice::from_raw_parts(cameras, count) };
        let mut parts = Vec::with_capacity(count);
        for (i, c) in cams.iter().enumerate() {
            if c.name.is_null() {
                return Err(null(&format!("cameras[{i}].name")));
            }
            // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call:
            // the C API's contract.
            let name = unsafe { CStr::from_ptr(c.name) }
                .to_str()
                .map_err(|_| invalid(format!("cameras[{i}].name is not UTF-8")))?
                .to_string();
            if !(c.mm_per_unit.is_finite() && c.mm_per_unit > 0.0) {
                return Err(invalid(format!(
                    "cameras[{i}] ({name}): mm_per_unit must be finite and > 0, got {}",
                    crate::text::num(c.mm_per_unit)
                )));
            }
            let r = if c.use_rvec != 0 {
                if let Some(x) = c.rvec.iter().find(|x| !x.is_finite()) {
                    return Err(invalid(format!(
                        "cameras[{i}] ({name}): rvec value {} is not finite",
                        crate::text::num(*x)
                    )));
                }
                let m = crate::camera::rodrigues(c.rvec);
                std::array::from_fn(|k| m[(k / 3, k % 3)])
            } else {
                c.r
            };
            parts.push(crate::calibration::CameraParts {
                name,
                width: c.width,
                height: c.height,
                k: c.k,
                dist: c.dist,
                r,
                t: c.t.map(|x| x * c.mm_per_unit),
            });
        }
        let rig = crate::calibration::rig_from_parts(&parts).map_err(|e| invalid(e.to_string()))?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_rig { inner: rig }) };
        Ok(())
    })
}

/// The name of camera `index` (rig order, which is mask order), by the
/// copy-out rule of `voxkin_sequence_bvh`.
#[no_mangle]
pub unsafe extern "C" fn voxkin_rig_camera_name(
    rig: *const voxkin_rig,
    index: usize,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let r = unsafe { rig.as_ref() }.ok_or_else(|| null("rig"))?;
        let c = r.inner.cameras.get(index).ok_or_else(|| {
            invalid(format!(
                "camera {index}: the rig has {} cameras",
                r.inner.cameras.len()
            ))
        })?;
        // SAFETY: `buf` is NULL or holds `len` bytes, `needed` is NULL (checked) or writable: the C
        // API's contract.
        unsafe { copy_text(&c.name, buf, len, needed) }
    })
}

/// Number of cameras (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_rig_camera_count(rig: *const voxkin_rig) -> usize {
    // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during the
    // call: the C API's contract.
    catch_unwind(|| unsafe { rig.as_ref() }.map_or(0, |r| r.inner.cameras.len())).unwrap_or(0)
}

/// The image size of camera `index` in pixels: the size its masks must
/// have.
#[no_mangle]
pub unsafe extern "C" fn voxkin_rig_camera_size(
    rig: *const voxkin_rig,
    index: usize,
    width: *mut u32,
    height: *mut u32,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let r = unsafe { rig.as_ref() }.ok_or_else(|| null("rig"))?;
        if width.is_null() || height.is_null() {
            return Err(null("width or height"));
        }
        let n = r.inner.cameras.len();
        let c = r
            .inner
            .cameras
            .get(index)
            .ok_or_else(|| invalid(format!("camera index {index}: the rig has {n} cameras")))?;
        // SAFETY: the out-pointer was checked non-NULL above and points to writable storage: the C
        // API's contract.
        unsafe { *width = c.width };
        // SAFETY: the out-pointer was checked non-NULL above and points to writable storage: the C
        // API's contract.
        unsafe { *height = c.height };
        Ok(())
    })
}

/// Frees a rig (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_rig_free(rig: *mut voxkin_rig) {
    // SAFETY: the pointer is NULL or a handle from its `_new`, freed once: the C API's contract.
    unsafe { free_box(rig) }
}
