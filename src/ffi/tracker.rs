//! `voxkin_tracker`: live tracking of an acquired body model, one volume
//! per call (a capture rig's loop; [`crate::sequence::track::live`]).

#![allow(non_camel_case_types)]

use super::*;
use crate::options::Options;
use crate::sequence::track::live::LiveOptions;
use crate::sequence::track::live::LiveTracker;

/// A live tracker of one body model (one thread at a time).
pub struct voxkin_tracker {
    inner: LiveTracker,
    options: LiveOptions,
}

/// Fit quality of one tracked frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct voxkin_track_quality {
    /// Mean robust data cost per surface voxel (voxels squared).
    pub cost: f64,
    /// Share of the surface voxels within a voxel of the model's surface.
    pub coverage: f64,
    /// Non-zero: the fit was re-acquired (the tracked one explained too
    /// little).
    pub restarted: i32,
    /// Non-zero: the volume was empty; the pose is the prediction.
    pub predicted: i32,
}

/// A tracker of the body model in `path` (written by
/// `voxkin_sequence_write_model` or `voxkin solve --model-out`). The input
/// world is Y-up unless the "up" option says Z; poses come out Y-up.
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_new(
    path: *const c_char,
    out: *mut *mut voxkin_tracker,
) -> voxkin_status {
    run(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let p = unsafe { path_arg(path, "path") }?;
        let text = std::fs::read_to_string(&p)
            .map_err(|e| fail(VOXKIN_STATUS_IO, format!("{}: {e}", p.display())))?;
        let file = crate::sequence::track::ModelFile::parse(&text)
            .map_err(|e| fail(VOXKIN_STATUS_IO, format!("{}: {e}", p.display())))?;
        let inner = LiveTracker::new(file.model, crate::sequence::track::TrackParams::default())
            .map_err(|e| invalid(format!("{}: {e}", p.display())))?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe {
            put(
                out,
                voxkin_tracker {
                    inner,
                    options: LiveOptions::default(),
                },
            )
        };
        Ok(())
    })
}

/// Sets one option by name: "up" ("y" or "z": the input world's up
/// axis); `voxkin_options_describe("tracker", ...)` lists them.
/// Unchanged when the value is invalid.
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_set_option(
    tracker: *mut voxkin_tracker,
    key: *const c_char,
    value: *const c_char,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let t = unsafe { tracker.as_mut() }.ok_or_else(|| null("tracker"))?;
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let (k, v) = unsafe { option_args(key, value) }?;
        t.options.set_option(&k, &v)?;
        Ok(())
    })
}

/// Reads one option's current value as text, in a form `_set_option`
/// accepts, under the copy-out rule of `voxkin_last_error_message`'s
/// siblings: `*needed` gets the length, a NULL `buf` only asks for it.
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_get_option(
    tracker: *const voxkin_tracker,
    key: *const c_char,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let t = unsafe { tracker.as_ref() }.ok_or_else(|| null("tracker"))?;
        // SAFETY: `key` is NULL (checked inside) or NUL-terminated and lives during the call.
        let k = unsafe { key_arg(key) }?;
        let v = t.options.get_option(&k)?;
        // SAFETY: `buf` holds `len` bytes or is NULL, `needed` is NULL (checked) or writable.
        unsafe { copy_text(&v, buf, len, needed) }
    })
}

/// Tracks one volume and writes the pose into the caller's buffers (NULL
/// ones skipped), checked first against the model's joint count.
///
/// # Safety
/// `xyz`, `wxyz` and `quality` are NULL or hold what `voxkin_tracker_track`
/// documents.
unsafe fn track_into(
    t: &mut voxkin_tracker,
    volume: &crate::volume::PointVolume,
    xyz: *mut f64,
    wxyz: *mut f64,
    capacity: usize,
    quality: *mut voxkin_track_quality,
) -> Result<(), Failure> {
    let n = t.inner.model().joint_count();
    if capacity < n && !(xyz.is_null() && wxyz.is_null()) {
        return Err(fail(
            VOXKIN_STATUS_BUFFER_TOO_SMALL,
            format!("buffers hold {capacity} joints, the model has {n}"),
        ));
    }
    check_span("xyz", 3 * n, std::mem::size_of::<f64>())?;
    check_span("wxyz", 4 * n, std::mem::size_of::<f64>())?;
    let d = crate::sequence::frame_data(volume, t.options.up);
    let f = t.inner.track(&d);
    if !xyz.is_null() {
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let out = unsafe { std::slice::from_raw_parts_mut(xyz, 3 * n) };
        for (o, p) in out.chunks_exact_mut(3).zip(&f.positions) {
            o.copy_from_slice(p.as_slice());
        }
    }
    if !wxyz.is_null() {
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let out = unsafe { std::slice::from_raw_parts_mut(wxyz, 4 * n) };
        for (o, q) in out.chunks_exact_mut(4).zip(&f.pose.local) {
            o.copy_from_slice(&[q.w, q.i, q.j, q.k]);
        }
    }
    if !quality.is_null() {
        let q = voxkin_track_quality {
            cost: f.fit.cost,
            coverage: f.fit.coverage,
            restarted: i32::from(f.fit.restarted),
            predicted: i32::from(f.fit.no_data),
        };
        // SAFETY: the out-pointer was checked non-NULL above and points to writable storage:
        // the C API's contract.
        unsafe { *quality = q };
    }
    Ok(())
}

/// Tracks the next frame: world joint positions (mm, Y-up; `x y z` per
/// joint) into `xyz` and local rotations (unit quaternions `w x y z`,
/// relative to the parent's frame; the root's is its world rotation) into
/// `wxyz`, each holding `capacity` joints (at least the joint count);
/// either may be NULL, as may `quality`. An empty volume gets the
/// prediction from the previous frames (`quality->predicted`).
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_track(
    tracker: *mut voxkin_tracker,
    volume: *const voxkin_volume,
    xyz: *mut f64,
    wxyz: *mut f64,
    capacity: usize,
    quality: *mut voxkin_track_quality,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let t = unsafe { tracker.as_mut() }.ok_or_else(|| null("tracker"))?;
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let v = unsafe { volume.as_ref() }.ok_or_else(|| null("volume"))?;
        // SAFETY: the buffers are NULL or as documented: the C API's contract.
        unsafe { track_into(t, &v.inner, xyz, wxyz, capacity, quality) }
    })
}

/// Carves one frame's masks with `carver` (one per camera, rig order, as
/// `voxkin_carver_carve`) and tracks the volume, as
/// `voxkin_tracker_track`: masks in, the pose out, in one call. The
/// carver's world is the tracker's input world (its "up" option).
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_track_masks(
    tracker: *mut voxkin_tracker,
    carver: *const super::voxkin_carver,
    masks: *const voxkin_mask,
    count: usize,
    xyz: *mut f64,
    wxyz: *mut f64,
    capacity: usize,
    quality: *mut voxkin_track_quality,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let t = unsafe { tracker.as_mut() }.ok_or_else(|| null("tracker"))?;
        // SAFETY: as above.
        let c = unsafe { carver.as_ref() }.ok_or_else(|| null("carver"))?;
        // SAFETY: the masks are NULL or `count` live masks: the C API's contract.
        let views = unsafe { super::carver::mask_views(c, masks, count) }?;
        let v = c.inner.carve(&views)?;
        // SAFETY: the buffers are NULL or as documented: the C API's contract.
        unsafe { track_into(t, &v, xyz, wxyz, capacity, quality) }
    })
}

/// Forgets the previous frames: the next one is acquired afresh (a new
/// take, or after the subject left the volume).
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_reset(tracker: *mut voxkin_tracker) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let t = unsafe { tracker.as_mut() }.ok_or_else(|| null("tracker"))?;
        t.inner.reset();
        Ok(())
    })
}

/// Joints of the tracked model (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_joint_count(tracker: *const voxkin_tracker) -> usize {
    // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C API's
    // contract.
    catch_unwind(|| unsafe { tracker.as_ref() }.map_or(0, |t| t.inner.model().joint_count()))
        .unwrap_or(0)
}

/// The name of joint `joint`, by the copy-out rule of
/// `voxkin_sequence_bvh`.
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_joint_name(
    tracker: *const voxkin_tracker,
    joint: usize,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let t = unsafe { tracker.as_ref() }.ok_or_else(|| null("tracker"))?;
        let joints = &t.inner.model().joints;
        let j = joints.get(joint).ok_or_else(|| {
            invalid(format!(
                "joint {joint}: the model has {} joints",
                joints.len()
            ))
        })?;
        // SAFETY: `buf` is NULL or holds `len` bytes, `needed` is NULL (checked) or writable: the C
        // API's contract.
        unsafe { copy_text(&j.name, buf, len, needed) }
    })
}

/// The parent of every joint (-1 at the root) into `parents`, which holds
/// `capacity` entries (at least the joint count).
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_joint_parents(
    tracker: *const voxkin_tracker,
    parents: *mut i64,
    capacity: usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let t = unsafe { tracker.as_ref() }.ok_or_else(|| null("tracker"))?;
        if parents.is_null() {
            return Err(null("parents"));
        }
        let joints = &t.inner.model().joints;
        let n = joints.len();
        if capacity < n {
            return Err(fail(
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!("buffer holds {capacity} joints, the model has {n}"),
            ));
        }
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let out = unsafe { std::slice::from_raw_parts_mut(parents, n) };
        for (o, j) in out.iter_mut().zip(joints) {
            *o = j.parent.map_or(-1, |p| p as i64);
        }
        Ok(())
    })
}

/// Frees a tracker (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_tracker_free(tracker: *mut voxkin_tracker) {
    // SAFETY: the pointer is NULL or a handle from its `_new`, freed once: the C API's contract.
    unsafe { free_box(tracker) }
}
