//! `voxkin_mask` and `voxkin_carver`: the calibrated carver.

#![allow(non_camel_case_types)]

use super::*;
use crate::options::Options;

/// A borrowed 8-bit mask: row `y` starts at `data + y * stride`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct voxkin_mask {
    /// Pixel bytes.
    pub data: *const u8,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Bytes between row starts (>= width), e.g. `cv::Mat::step`.
    pub stride: usize,
}

/// The carver of one rig and grid (look-up tables built once; immutable).
pub struct voxkin_carver {
    pub(super) inner: Carver,
}

/// A carver over `bounds` = {x0, y0, z0, x1, y1, z1} (mm) with `voxel_size`
/// mm voxels; a voxel needs `min_views` silhouette votes (0 = every camera
/// that sees it); mask values above `threshold` are foreground.
#[no_mangle]
pub unsafe extern "C" fn voxkin_carver_new(
    rig: *const voxkin_rig,
    bounds: *const f64,
    voxel_size: f64,
    min_views: u32,
    threshold: u8,
    out: *mut *mut voxkin_carver,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let r = unsafe { rig.as_ref() }.ok_or_else(|| null("rig"))?;
        if bounds.is_null() || out.is_null() {
            return Err(null("bounds or out"));
        }
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let b = unsafe { std::slice::from_raw_parts(bounds, 6) };
        let grid = VoxelGrid::from_bounds([b[0], b[1], b[2]], [b[3], b[4], b[5]], voxel_size)?;
        let params = CarveParams {
            min_views: (min_views > 0).then_some(min_views as usize),
            threshold,
            ..CarveParams::default()
        };
        let c = Carver::new(&r.inner.cameras, grid, params)?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_carver { inner: c }) };
        Ok(())
    })
}

/// Carves one frame from `count` masks, one per camera in rig order.
#[no_mangle]
pub unsafe extern "C" fn voxkin_carver_carve(
    carver: *const voxkin_carver,
    masks: *const voxkin_mask,
    count: usize,
    out: *mut *mut voxkin_volume,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let c = unsafe { carver.as_ref() }.ok_or_else(|| null("carver"))?;
        if out.is_null() {
            return Err(null("out"));
        }
        // SAFETY: the masks' pointers and sizes are the caller's contract, checked inside.
        let views = unsafe { mask_views(c, masks, count) }?;
        let v = c.inner.carve(&views)?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_volume { inner: v }) };
        Ok(())
    })
}

/// The caller's `count` masks as views, checked against the carver's
/// camera count and each mask's size.
///
/// # Safety
/// `masks` is NULL or holds `count` masks whose buffers live while the
/// views are used (for the call that made them).
pub(super) unsafe fn mask_views<'a>(
    c: &voxkin_carver,
    masks: *const voxkin_mask,
    count: usize,
) -> Result<Vec<MaskView<'a>>, Failure> {
    if masks.is_null() {
        return Err(null("masks"));
    }
    let cameras = c.inner.cameras().len();
    if count != cameras {
        return Err(invalid(format!("got {count} masks for {cameras} cameras")));
    }
    // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
    // checked non-NULL and its span against isize::MAX above.
    let ms = unsafe { std::slice::from_raw_parts(masks, count) };
    let mut views = Vec::with_capacity(count);
    for (i, m) in ms.iter().enumerate() {
        if m.data.is_null() {
            return Err(null(&format!("masks[{i}].data")));
        }
        if m.height == 0 || m.stride < m.width {
            return Err(invalid(format!(
                "masks[{i}]: height must be > 0 and stride >= width"
            )));
        }
        let len = (m.height - 1)
            .checked_mul(m.stride)
            .and_then(|v| v.checked_add(m.width))
            .ok_or_else(|| invalid(format!("masks[{i}]: size overflows")))?;
        check_span(&format!("masks[{i}]"), len, 1)?;
        views.push(MaskView {
            // SAFETY: the caller's buffer holds the documented number of elements; its pointer
            // was checked non-NULL and its span against isize::MAX above.
            data: unsafe { std::slice::from_raw_parts(m.data, len) },
            width: m.width,
            height: m.height,
            stride: m.stride,
        });
    }
    Ok(views)
}

/// Sets one carve-time option by name: "threshold" (0..=255: mask values
/// above it are foreground), "min_views" (silhouette votes a voxel needs;
/// "all" or 0 = every camera that sees it), "min_seen" (>= 1: a voxel
/// fewer cameras see stays empty; default 2), "exhaustive" ("on": test
/// every voxel, "off": skip cells the cameras prove empty; same result);
/// `voxkin_options_describe("carver", ...)` lists them. The look-up
/// tables are kept. Not to be called while another thread carves with the
/// carver; unchanged when the value is invalid.
#[no_mangle]
pub unsafe extern "C" fn voxkin_carver_set_option(
    carver: *mut voxkin_carver,
    key: *const c_char,
    value: *const c_char,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let c = unsafe { carver.as_mut() }.ok_or_else(|| null("carver"))?;
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let (k, v) = unsafe { option_args(key, value) }?;
        let mut p = c.inner.params().clone();
        p.set_option(&k, &v)?;
        c.inner
            .set_params(p)
            .map_err(|e| invalid(format!("option {k}: {e}")))?;
        Ok(())
    })
}

/// Reads one option's current value as text, in a form `_set_option`
/// accepts, under the copy-out rule of `voxkin_last_error_message`'s
/// siblings: `*needed` gets the length, a NULL `buf` only asks for it.
#[no_mangle]
pub unsafe extern "C" fn voxkin_carver_get_option(
    carver: *const voxkin_carver,
    key: *const c_char,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let c = unsafe { carver.as_ref() }.ok_or_else(|| null("carver"))?;
        // SAFETY: `key` is NULL (checked inside) or NUL-terminated and lives during the call.
        let k = unsafe { key_arg(key) }?;
        let v = c.inner.params().get_option(&k)?;
        // SAFETY: `buf` holds `len` bytes or is NULL, `needed` is NULL (checked) or writable.
        unsafe { copy_text(&v, buf, len, needed) }
    })
}

/// Frees a carver (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_carver_free(carver: *mut voxkin_carver) {
    // SAFETY: the pointer is NULL or a handle from its `_new`, freed once: the C API's contract.
    unsafe { free_box(carver) }
}
