//! `voxkin_solver` and `voxkin_frame`: the per-frame NSS solver and its result.

#![allow(non_camel_case_types)]

use super::*;
use crate::options::Options;

/// The per-frame NSS solver (immutable; shareable across threads).
pub struct voxkin_solver {
    params: NssParams,
    pub(super) inner: NssSolver,
}

/// A solver with the documented defaults.
#[no_mangle]
pub unsafe extern "C" fn voxkin_solver_new(out: *mut *mut voxkin_solver) -> voxkin_status {
    run(|| {
        if out.is_null() {
            return Err(null("out"));
        }
        let params = NssParams::default();
        let inner = params
            .clone()
            .validate()
            .map_err(|e| invalid(e.to_string()))?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_solver { params, inner }) };
        Ok(())
    })
}

/// Sets one option by name: "shells", "landmarks" ("auto", "exact" or a
/// count), "neighbours" ("6", "18", "26" or "knn:K"),
/// "min_branch_shells", "min_branch_voxels", "skew_threshold",
/// "bridge_gap_voxels", "limb_bridge_gap_voxels";
/// `voxkin_options_describe("solver", ...)` lists them with their values,
/// defaults and help. The solver is unchanged when the value is invalid.
#[no_mangle]
pub unsafe extern "C" fn voxkin_solver_set_option(
    solver: *mut voxkin_solver,
    key: *const c_char,
    value: *const c_char,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { solver.as_mut() }.ok_or_else(|| null("solver"))?;
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        let (k, v) = unsafe { option_args(key, value) }?;
        let mut p = s.params.clone();
        p.set_option(&k, &v)?;
        s.inner = p.clone().validate()?;
        s.params = p;
        Ok(())
    })
}

/// Reads one option's current value as text, in a form `_set_option`
/// accepts, under the copy-out rule of `voxkin_last_error_message`'s
/// siblings: `*needed` gets the length, a NULL `buf` only asks for it.
#[no_mangle]
pub unsafe extern "C" fn voxkin_solver_get_option(
    solver: *const voxkin_solver,
    key: *const c_char,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let s = unsafe { solver.as_ref() }.ok_or_else(|| null("solver"))?;
        // SAFETY: `key` is NULL (checked inside) or NUL-terminated and lives during the call.
        let k = unsafe { key_arg(key) }?;
        let v = s.params.get_option(&k)?;
        // SAFETY: `buf` holds `len` bytes or is NULL, `needed` is NULL (checked) or writable.
        unsafe { copy_text(&v, buf, len, needed) }
    })
}

/// One solved frame: skeleton curve and frame model.
pub struct voxkin_frame {
    pub(super) inner: FrameSolution,
}

/// Solves one volume.
#[no_mangle]
pub unsafe extern "C" fn voxkin_solver_solve(
    solver: *const voxkin_solver,
    volume: *const voxkin_volume,
    out: *mut *mut voxkin_frame,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let s = unsafe { solver.as_ref() }.ok_or_else(|| null("solver"))?;
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let v = unsafe { volume.as_ref() }.ok_or_else(|| null("volume"))?;
        if out.is_null() {
            return Err(null("out"));
        }
        let f = s.inner.solve(&v.inner)?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_frame { inner: f }) };
        Ok(())
    })
}

/// Frees a solver (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_solver_free(solver: *mut voxkin_solver) {
    // SAFETY: the pointer is NULL or a handle from its `_new`, freed once: the C API's contract.
    unsafe { free_box(solver) }
}

/// Number of leaves of the frame's skeleton curve (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_leaf_count(frame: *const voxkin_frame) -> usize {
    catch_unwind(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        unsafe { frame.as_ref() }.map_or(0, |f| f.inner.skeleton.leaves().len())
    })
    .unwrap_or(0)
}

/// Number of skeleton-curve nodes (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_node_count(frame: *const voxkin_frame) -> usize {
    // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during the
    // call: the C API's contract.
    catch_unwind(|| unsafe { frame.as_ref() }.map_or(0, |f| f.inner.skeleton.nodes.len()))
        .unwrap_or(0)
}

/// Copies the skeleton curve: node positions (`x y z`, mm) into `xyz` and
/// parent indices into `parents` (-1 for the root); both hold `capacity`
/// nodes.
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_nodes(
    frame: *const voxkin_frame,
    xyz: *mut f64,
    parents: *mut i64,
    capacity: usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle (or caller object) not freed during
        // the call: the C API's contract.
        let f = unsafe { frame.as_ref() }.ok_or_else(|| null("frame"))?;
        if xyz.is_null() || parents.is_null() {
            return Err(null("xyz or parents"));
        }
        let nodes = &f.inner.skeleton.nodes;
        if capacity < nodes.len() {
            return Err(fail(
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!(
                    "buffers hold {capacity} nodes, the curve has {}",
                    nodes.len()
                ),
            ));
        }
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let pos = unsafe { std::slice::from_raw_parts_mut(xyz, 3 * nodes.len()) };
        // SAFETY: the caller's buffer holds the documented number of elements; its pointer was
        // checked non-NULL and its span against isize::MAX above.
        let par = unsafe { std::slice::from_raw_parts_mut(parents, nodes.len()) };
        for (i, n) in nodes.iter().enumerate() {
            pos[3 * i..3 * i + 3].copy_from_slice(&n.position);
            par[i] = n.parent.map_or(-1, |p| p as i64);
        }
        Ok(())
    })
}

/// The frame as JSON text (format "voxkin-frame", version 1): what the
/// sequence passes read of it (voxels, skeleton curve, frame model, counts
/// and timings), numbers exactly, under the copy-out rule of
/// `voxkin_sequence_bvh` (`*needed` gets the length; a NULL `buf` only
/// asks for it). Pass 1 on one process, passes 2-4 on another: a frame
/// read back by `voxkin_frame_deserialize` and pushed gives the same
/// sequence as the frame itself.
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_serialize(
    frame: *const voxkin_frame,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        // SAFETY: the pointer is NULL or a live voxkin handle not freed during the call: the C
        // API's contract.
        let f = unsafe { frame.as_ref() }.ok_or_else(|| null("frame"))?;
        let text = crate::frame_codec::encode(&f.inner);
        // SAFETY: `buf` holds `len` bytes or is NULL, `needed` is NULL (checked) or writable.
        unsafe { copy_text(&text, buf, len, needed) }
    })
}

/// A frame from `len` bytes of `voxkin_frame_serialize`'s text (no NUL
/// needed), every index and number checked; a text that is not one is
/// `VOXKIN_STATUS_INVALID_ARGUMENT` with what is wrong.
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_deserialize(
    text: *const c_char,
    len: usize,
    out: *mut *mut voxkin_frame,
) -> voxkin_status {
    run(|| {
        if text.is_null() {
            return Err(null("text"));
        }
        if out.is_null() {
            return Err(null("out"));
        }
        check_span("text", len, 1)?;
        // SAFETY: `text` is non-NULL (checked) and holds `len` readable bytes: the C API's
        // contract; its span was checked against isize::MAX above.
        let bytes = unsafe { std::slice::from_raw_parts(text as *const u8, len) };
        let s = std::str::from_utf8(bytes).map_err(|_| invalid("the frame text is not UTF-8"))?;
        let inner = crate::frame_codec::decode(s).map_err(|e| invalid(e.to_string()))?;
        // SAFETY: `out` was checked non-NULL above and points to storage for one pointer: the C
        // API's contract.
        unsafe { put(out, voxkin_frame { inner }) };
        Ok(())
    })
}

/// Frees a frame (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_free(frame: *mut voxkin_frame) {
    // SAFETY: the pointer is NULL or a handle from its `_new`, freed once: the C API's contract.
    unsafe { free_box(frame) }
}
