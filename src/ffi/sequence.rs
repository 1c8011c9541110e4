//! `voxkin_sequence`: the sequence normaliser, motion and tracking (passes 2–4),
//! the BVH and the motion in memory.

#![allow(non_camel_case_types)]

use super::*;
use crate::sequence::{Sequence, SequenceFrame};

/// The sequence normaliser and motion (one thread at a time).
pub struct voxkin_sequence {
    /// The pushed frames and the parameters.
    inner: Sequence,
    /// The progress callback and its user data (as an address).
    progress: Option<(ProgressCallback, usize)>,
    /// The result of `voxkin_sequence_finish` (cleared by a push or an
    /// option).
    finished: Option<crate::sequence::ModelAndMotion>,
}

/// The callback of `voxkin_sequence_set_progress` (non-NULL).
type ProgressCallback =
    unsafe extern "C" fn(*mut std::ffi::c_void, *const c_char, usize, usize) -> i32;

/// Progress of a long call: `stage` ("normalise", "motion", then
/// "acquire" once per tracking sweep over the frames sampled for
/// acquiring the model, on sequences longer than that sample, and "track"
/// once per sweep over every frame), `done` of `total` steps. Return 0 to go on,
/// non-zero to cancel (the call then fails with `VOXKIN_STATUS_CANCELLED`
/// and keeps or writes nothing). Called from the calling thread or one of
/// voxkin's worker threads, never two calls at once.
pub type voxkin_progress_fn = Option<
    unsafe extern "C" fn(
        user_data: *mut std::ffi::c_void,
        stage: *const c_char,
        done: usize,
        total: usize,
    ) -> i32,
>;

/// A sequence at `fps` frames per second, low-pass filtered at `cutoff_hz`
/// (<= 0 turns filtering off). The input world is Y-up unless the "up"
/// option (`voxkin_sequence_set_option`) says Z.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_new(
    fps: f64,
    cutoff_hz: f64,
    out: *mut *mut voxkin_sequence,
) -> voxkin_status {
    run(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        if cutoff_hz.is_nan() {
            return Err(invalid("cutoff_hz is NaN"));
        }
        let params = SequenceParams {
            fps,
            cutoff_hz: (cutoff_hz > 0.0).then_some(cutoff_hz),
            ..SequenceParams::default()
        };
        // One rule set for every parameter: the same as set_option's.
        let inner = Sequence::new(params).map_err(|e| invalid(e.to_string()))?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe {
            put(
                out,
                voxkin_sequence {
                    inner,
                    progress: None,
                    finished: None,
                },
            )
        };
        Ok(())
    })
}

/// Sets one option of the sequence passes by name: "fps", "cutoff_hz" (a
/// number below fps/2, or "off"), "up" ("y" or "z": the input world's up
/// axis), "track" ("on" or "off", default on: pass 4, model-based
/// tracking of the frames' voxels), "body_model" (the path of a body
/// model written by `voxkin_sequence_write_model` or `voxkin solve
/// --model-out`, tracked instead of acquiring one; "none" drops it),
/// "names" ("humanoid", the default: humanoid joint names when the tree
/// is one, or "structural"), "rest_pose" ("reference", the default: the
/// reference frame's posture, or "mean": every segment at its mean
/// orientation), pass 2's "new_track_cost", "min_support",
/// "bandwidth", "min_peak_mass", "min_joint_rotation_deg", and pass 4's
/// "track_sigma", "track_ray_tolerance", "track_min_limb_share",
/// "track_grow_limbs", "track_split_bends", "track_persistent_share",
/// "track_refine_persistent_share", "track_grow_persistent_share"
/// (refused while "track" is off); `voxkin_options_describe("sequence", ...)` lists them with their
/// values, defaults and help. An unreadable body model is
/// `VOXKIN_STATUS_IO`. The sequence is unchanged when the value is
/// invalid.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_set_option(
    seq: *mut voxkin_sequence,
    key: *const c_char,
    value: *const c_char,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_mut() }.ok_or_else(|| null("seq"))?;
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let (k, v) = unsafe { option_args(key, value) }?;
        s.inner.set_option(&k, &v)?;
        s.finished = None;
        Ok(())
    })
}

/// Reads one option's current value as text, in a form `_set_option`
/// accepts, under the copy-out rule of `voxkin_last_error_message`'s
/// siblings: `*needed` gets the length, a NULL `buf` only asks for it.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_get_option(
    seq: *const voxkin_sequence,
    key: *const c_char,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        // SAFETY: `key` is NULL (checked inside) or NUL-terminated and lives during the call.
        let k = unsafe { key_arg(key) }?;
        let v = s.inner.get_option(&k)?;
        // SAFETY: `buf` holds `len` bytes or is NULL, `needed` is NULL (checked) or writable.
        unsafe { copy_text(&v, buf, len, needed) }
    })
}

/// Appends a solved frame (copied), or an unsolved one when `frame` is NULL
/// (it will be interpolated and flagged).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_push(
    seq: *mut voxkin_sequence,
    frame: *const voxkin_frame,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_mut() }.ok_or_else(|| null("seq"))?;
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let f = unsafe { frame.as_ref() };
        let name = format!("frame_{:04}", s.inner.len());
        let pushed = match f {
            Some(f) => SequenceFrame::solved(name, &f.inner),
            None => SequenceFrame::unsolved(name, "unsolved (pushed as NULL)"),
        };
        s.inner.push(pushed)?;
        s.finished = None;
        Ok(())
    })
}

/// Number of frames pushed (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_frame_count(seq: *const voxkin_sequence) -> usize {
    // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during the
    // call: the C API's contract.
    catch_unwind(|| unsafe { seq.as_ref() }.map_or(0, |s| s.inner.len())).unwrap_or(0)
}

/// Runs passes 2–4 on the pushed frames, reporting to the sequence's
/// progress callback.
fn passes(s: &voxkin_sequence) -> Result<crate::sequence::ModelAndMotion, Failure> {
    let observer = s.progress.map(|(callback, user)| {
        move |stage: &str, done: usize, total: usize| -> bool {
            let stage = std::ffi::CString::new(stage).unwrap_or_default();
            // SAFETY: the caller registered `callback` with `user` for this
            // sequence and keeps both valid while it is used (the
            // documented contract of voxkin_sequence_set_progress);
            // `Progress` never calls it twice at once.
            unsafe { callback(user as *mut std::ffi::c_void, stage.as_ptr(), done, total) == 0 }
        }
    });
    let progress = match &observer {
        Some(f) => crate::progress::Progress::new(f),
        None => crate::progress::Progress::none(),
    };
    Ok(s.inner.finish(&progress)?)
}

/// Sets the progress callback of the calls that run passes 2–4
/// (`voxkin_sequence_finish`, `_write_bvh`, `_write_model`), with
/// `user_data` handed back to it; NULL removes it. The callback must stay
/// callable, and `user_data` valid, while those calls run.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_set_progress(
    seq: *mut voxkin_sequence,
    callback: voxkin_progress_fn,
    user_data: *mut std::ffi::c_void,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_mut() }.ok_or_else(|| null("seq"))?;
        s.progress = callback.map(|c| (c as ProgressCallback, user_data as usize));
        Ok(())
    })
}

/// Runs the normaliser, motion and tracking passes and writes the BVH to `path`
/// atomically, lengths in units of `mm_per_unit` mm (1 mm, 10 cm, 1000 m).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_write_bvh(
    seq: *const voxkin_sequence,
    path: *const c_char,
    mm_per_unit: f64,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let p = unsafe { path_arg(path, "path") }?;
        if !(mm_per_unit.is_finite() && mm_per_unit > 0.0) {
            return Err(invalid(format!(
                "mm_per_unit must be finite and > 0, got {}",
                crate::text::num(mm_per_unit)
            )));
        }
        let motion = passes(s)?.motion;
        let text = crate::bvh::Bvh::from_motion(&motion, mm_per_unit).to_text();
        crate::fsutil::write_atomic(&p, text.as_bytes())
            .map_err(|e| fail(VOXKIN_STATUS_IO, format!("{}: {e}", p.display())))?;
        Ok(())
    })
}

/// Runs the passes and writes the acquired body model (JSON) to `path`
/// atomically, to track other takes of the same subject with the
/// "body_model" option. Fails when tracking is off.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_write_model(
    seq: *const voxkin_sequence,
    path: *const c_char,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let p = unsafe { path_arg(path, "path") }?;
        if s.inner.params().track.is_none() {
            return Err(invalid(
                "tracking is off (option track): no body model to write",
            ));
        }
        let out = passes(s)?;
        let model = out.body_model().expect("tracking is on");
        let voxel = s.inner.voxel_size().unwrap_or(1.0);
        let bytes =
            serde_json::to_vec_pretty(&crate::sequence::track::ModelFile::new(model, voxel))
                .map_err(|e| fail(VOXKIN_STATUS_IO, e.to_string()))?;
        crate::fsutil::write_atomic(&p, &bytes)
            .map_err(|e| fail(VOXKIN_STATUS_IO, format!("{}: {e}", p.display())))?;
        Ok(())
    })
}

/// Runs the normaliser, motion and tracking passes on the frames pushed so
/// far and keeps the result in the sequence, for `voxkin_sequence_bvh`,
/// `_joint_count`, `_joint_name`, `_joint_parents` and `_pose`. A later
/// push or option clears it.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_finish(seq: *mut voxkin_sequence) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_mut() }.ok_or_else(|| null("seq"))?;
        s.finished = None;
        s.finished = Some(passes(s)?);
        Ok(())
    })
}

/// The finished result, or an error saying `voxkin_sequence_finish` is due.
fn finished(s: &voxkin_sequence) -> Result<&crate::sequence::ModelAndMotion, Failure> {
    s.finished.as_ref().ok_or_else(|| {
        invalid("the sequence is not finished (call voxkin_sequence_finish after the last push)")
    })
}

/// The finished motion as BVH text (lengths in units of `mm_per_unit`
/// mm), copied into `buf` by the copy-out rule: `*needed` gets the length
/// (without the NUL); a NULL `buf` only asks for it; a `buf` of `len <=
/// *needed` bytes fails with `VOXKIN_STATUS_BUFFER_TOO_SMALL`.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_bvh(
    seq: *const voxkin_sequence,
    mm_per_unit: f64,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        if !(mm_per_unit.is_finite() && mm_per_unit > 0.0) {
            return Err(invalid(format!(
                "mm_per_unit must be finite and > 0, got {}",
                crate::text::num(mm_per_unit)
            )));
        }
        let text = crate::bvh::Bvh::from_motion(&finished(s)?.motion, mm_per_unit).to_text();
        // SAFETY: `buf` is NULL or holds `len` bytes, `needed` is NULL (checked) or writable: the C
        // API's contract.
        unsafe { copy_text(&text, buf, len, needed) }
    })
}

/// The sidecar JSON of the finished sequence (the derived skeleton,
/// branch identities, per-frame skeleton curves, flags, tracking quality
/// and world joint positions in mm; what `voxkin solve` writes beside the
/// BVH), `mm_per_unit` being the BVH's length unit it records, copied by
/// the copy-out rule of `voxkin_sequence_bvh`.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_sidecar(
    seq: *const voxkin_sequence,
    mm_per_unit: f64,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        let text = sidecar_text(s, mm_per_unit)?;
        // SAFETY: `buf` is NULL or holds `len` bytes, `needed` is NULL (checked) or writable: the C
        // API's contract.
        unsafe { copy_text(&text, buf, len, needed) }
    })
}

/// Writes the sidecar JSON of the finished sequence (as
/// `voxkin_sequence_sidecar`) to `path` atomically.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_write_sidecar(
    seq: *const voxkin_sequence,
    path: *const c_char,
    mm_per_unit: f64,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let p = unsafe { path_arg(path, "path") }?;
        let text = sidecar_text(s, mm_per_unit)?;
        crate::fsutil::write_atomic(&p, text.as_bytes())
            .map_err(|e| fail(VOXKIN_STATUS_IO, format!("{}: {e}", p.display())))
    })
}

fn sidecar_text(s: &voxkin_sequence, mm_per_unit: f64) -> Result<String, Failure> {
    if !(mm_per_unit.is_finite() && mm_per_unit > 0.0) {
        return Err(invalid(format!(
            "mm_per_unit must be finite and > 0, got {}",
            crate::text::num(mm_per_unit)
        )));
    }
    let out = finished(s)?;
    let meta = crate::sequence::report::SidecarMeta {
        fps: s.inner.params().fps,
        bvh_mm_per_unit: mm_per_unit,
        up: s.inner.params().up,
        cutoff_hz: s.inner.params().cutoff_hz,
        rest_pose: s.inner.params().rest_pose,
        timings: serde_json::json!({
            "pass2_normalise": out.timings.normalise,
            "pass3_motion": out.timings.motion,
            "pass4_track": out.timings.track,
        }),
    };
    serde_json::to_string_pretty(&crate::sequence::report::sidecar(
        &s.inner.records(),
        out,
        &meta,
    ))
    .map_err(|e| fail(VOXKIN_STATUS_IO, e.to_string()))
}

/// Joints of the finished motion (0 for NULL or before
/// `voxkin_sequence_finish`).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_joint_count(seq: *const voxkin_sequence) -> usize {
    catch_unwind(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        unsafe { seq.as_ref() }
            .and_then(|s| s.finished.as_ref())
            .map_or(0, |f| f.motion.joints.len())
    })
    .unwrap_or(0)
}

/// The name of joint `joint` of the finished motion, by the copy-out rule
/// of `voxkin_sequence_bvh`.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_joint_name(
    seq: *const voxkin_sequence,
    joint: usize,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        let m = &finished(s)?.motion;
        let j = m.joints.get(joint).ok_or_else(|| {
            invalid(format!(
                "joint {joint}: the motion has {} joints",
                m.joints.len()
            ))
        })?;
        // SAFETY: `buf` is NULL or holds `len` bytes, `needed` is NULL (checked) or writable: the C
        // API's contract.
        unsafe { copy_text(&j.name, buf, len, needed) }
    })
}

/// The parent of every joint of the finished motion (-1 at the root) into
/// `parents`, which holds `capacity` entries (at least the joint count).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_joint_parents(
    seq: *const voxkin_sequence,
    parents: *mut i64,
    capacity: usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        if parents.is_null() {
            return Err(null("parents"));
        }
        let m = &finished(s)?.motion;
        let n = m.joints.len();
        if capacity < n {
            return Err(fail(
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!("buffer holds {capacity} joints, the motion has {n}"),
            ));
        }
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let out = unsafe { std::slice::from_raw_parts_mut(parents, n) };
        for (o, j) in out.iter_mut().zip(&m.joints) {
            *o = j.parent.map_or(-1, |p| p as i64);
        }
        Ok(())
    })
}

/// Frame `frame` of the finished (filtered) motion: world joint positions
/// (mm, Y-up; `x y z` per joint) into `xyz` and local joint rotations
/// (unit quaternions `w x y z` per joint, relative to the parent's frame;
/// the root's is its world rotation) into `wxyz`; either may be NULL. Each
/// holds `capacity` joints (at least the joint count).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_pose(
    seq: *const voxkin_sequence,
    frame: usize,
    xyz: *mut f64,
    wxyz: *mut f64,
    capacity: usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { seq.as_ref() }.ok_or_else(|| null("seq"))?;
        let m = &finished(s)?.motion;
        let (n, frames) = (m.joints.len(), m.frame_count());
        if frame >= frames {
            return Err(invalid(format!(
                "frame {frame}: the motion has {frames} frames"
            )));
        }
        if capacity < n {
            return Err(fail(
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!("buffers hold {capacity} joints, the motion has {n}"),
            ));
        }
        if !xyz.is_null() {
            // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
            // checked non-NULL and its span against isize::MAX above.
            let out = unsafe { std::slice::from_raw_parts_mut(xyz, 3 * n) };
            for (o, p) in out.chunks_mut(3).zip(m.world_positions(frame).0) {
                o.copy_from_slice(&p);
            }
        }
        if !wxyz.is_null() {
            // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
            // checked non-NULL and its span against isize::MAX above.
            let out = unsafe { std::slice::from_raw_parts_mut(wxyz, 4 * n) };
            for (o, q) in out.chunks_mut(4).zip(&m.rotations[frame]) {
                o.copy_from_slice(&[q.w, q.i, q.j, q.k]);
            }
        }
        Ok(())
    })
}

/// Frees a sequence (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_free(seq: *mut voxkin_sequence) {
    // SAFETY: the pointer is NULL or a handle from its `_new`, freed once: the C API's contract.
    unsafe { free_box(seq) }
}
