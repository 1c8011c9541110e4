//! `voxkin_volume`: one frame's occupied voxels, from points or a PLY file.

#![allow(non_camel_case_types)]

use super::*;

/// The occupied voxels of one frame.
pub struct voxkin_volume {
    pub(super) inner: PointVolume,
}

/// A volume from `count` world points (mm) at `xyz`, `stride` doubles
/// apart (>= 3), snapped to a lattice of `voxel_size` mm.
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_from_points(
    xyz: *const f64,
    count: usize,
    stride: usize,
    voxel_size: f64,
    out: *mut *mut voxkin_volume,
) -> voxkin_status {
    run(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        if xyz.is_null() && count > 0 {
            return Err(null("xyz"));
        }
        if stride < 3 {
            return Err(invalid(format!(
                "stride must be >= 3 doubles, got {stride}"
            )));
        }
        let total = count
            .checked_sub(1)
            .map_or(Some(0), |c| {
                c.checked_mul(stride).and_then(|v| v.checked_add(3))
            })
            .ok_or_else(|| invalid("count * stride overflows"))?;
        check_span("xyz", total, std::mem::size_of::<f64>())?;
        let data = if count == 0 {
            &[][..]
        } else {
            // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
            // checked non-NULL and its span against isize::MAX above.
            unsafe { std::slice::from_raw_parts(xyz, total) }
        };
        let mut pts: Vec<[f64; 3]> = crate::limits::try_vec("the volume's points", count)?;
        pts.extend(
            (0..count).map(|i| [data[i * stride], data[i * stride + 1], data[i * stride + 2]]),
        );
        let v = PointVolume::from_world_points(&pts, voxel_size, None)?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_volume { inner: v }) };
        Ok(())
    })
}

/// Reads a PLY volume; `voxel_size` <= 0 takes it from the header or the
/// point spacing. A file with no points (a frame the subject left) is an
/// empty volume, as `voxkin solve` reads it (its voxel size must then be
/// in the header or given); solving it fails with `VOXKIN_STATUS_SOLVE`,
/// and such a frame is pushed as NULL.
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_read_ply(
    path: *const c_char,
    voxel_size: f64,
    out: *mut *mut voxkin_volume,
) -> voxkin_status {
    run(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let p = unsafe { path_arg(path, "path") }?;
        let v = crate::ply::read_volume_allow_empty(&p, (voxel_size > 0.0).then_some(voxel_size))?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_volume { inner: v }) };
        Ok(())
    })
}

/// Records the optical centres (mm, the volume's frame) of the `count`
/// cameras that carved `volume`, as `x y z` triples at `xyz` (`count` 0
/// clears them). Volumes from `voxkin_carver_carve` carry them already; a
/// volume carved by the caller's own carver gets them here. The sequence
/// stage then fits each frame to its cameras' rays instead of to every
/// surface voxel, so that the visual hull's phantom volume does not pull
/// the limbs. Non-finite centres are refused and leave the volume as it
/// was.
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_set_viewpoints(
    volume: *mut voxkin_volume,
    xyz: *const f64,
    count: usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed or used elsewhere during
        // the call: the C API's contract.
        let v = unsafe { volume.as_mut() }.ok_or_else(|| null("volume"))?;
        if xyz.is_null() && count > 0 {
            return Err(null("xyz"));
        }
        let total = count
            .checked_mul(3)
            .ok_or_else(|| invalid("count * 3 overflows"))?;
        check_span("xyz", total, std::mem::size_of::<f64>())?;
        let data = if count == 0 {
            &[][..]
        } else {
            // SAFETY: the caller's buffer holds `3 * count` doubles; its pointer was checked
            // non-NULL and its span against isize::MAX above.
            unsafe { std::slice::from_raw_parts(xyz, total) }
        };
        let centres: Vec<[f64; 3]> = data.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        if let Some(i) = centres
            .iter()
            .position(|c| !c.iter().all(|x| x.is_finite()))
        {
            return Err(invalid(format!(
                "viewpoint {i} is not finite: {:?}",
                centres[i]
            )));
        }
        v.inner
            .set_viewpoints(centres)
            .map_err(|e| invalid(e.to_string()))
    })
}

/// Number of camera centres recorded on `volume` (0 for NULL or a scan).
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_viewpoint_count(volume: *const voxkin_volume) -> usize {
    // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during the
    // call: the C API's contract.
    catch_unwind(|| unsafe { volume.as_ref() }.map_or(0, |v| v.inner.viewpoints().len()))
        .unwrap_or(0)
}

/// Number of occupied voxels (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_len(volume: *const voxkin_volume) -> usize {
    // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during the
    // call: the C API's contract.
    catch_unwind(|| unsafe { volume.as_ref() }.map_or(0, |v| v.inner.len())).unwrap_or(0)
}

/// Copies the voxel centres (mm) as `x y z` triples into `xyz`, which holds
/// `capacity` points; `written` receives the number of points.
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_centres(
    volume: *const voxkin_volume,
    xyz: *mut f64,
    capacity: usize,
    written: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let v = unsafe { volume.as_ref() }.ok_or_else(|| null("volume"))?;
        if xyz.is_null() || written.is_null() {
            return Err(null("xyz or written"));
        }
        if capacity < v.inner.len() {
            return Err(fail(
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!(
                    "buffer holds {capacity} points, the volume has {}",
                    v.inner.len()
                ),
            ));
        }
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let out = unsafe { std::slice::from_raw_parts_mut(xyz, 3 * v.inner.len()) };
        for (o, c) in out.chunks_mut(3).zip(v.inner.centres()) {
            o.copy_from_slice(&c);
        }
        // SAFETY: the out-pointer was checked non-NULL above and points to writable storage: the C
        // API's contract.
        unsafe { *written = v.inner.len() };
        Ok(())
    })
}

/// Frees a volume (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_free(volume: *mut voxkin_volume) {
    // SAFETY: the pointer is NULL or a handle from its `_new`, freed once: the C API's contract.
    unsafe { free_box(volume) }
}
