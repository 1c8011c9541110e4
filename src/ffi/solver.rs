//! `voxkin_solver` and `voxkin_frame`: the per-frame NSS solver and its result.

#![allow(non_camel_case_types)]

use super::*;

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
/// count), "min_branch_shells", "min_branch_voxels", "skew_threshold",
/// "bridge_gap_voxels", "limb_bridge_gap_voxels", "neighbours" ("6", "18",
/// "26" or "knn:K"). The solver is unchanged when the value is invalid.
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
        let num = |v: &str| option_number(&k, v);
        let int = |v: &str| {
            v.trim()
                .parse::<usize>()
                .map_err(|_| invalid(format!("option {k}: '{v}' is not a whole number")))
        };
        match k.as_str() {
            "shells" => p.shells = int(&v)?,
            "landmarks" => {
                p.isomap = match v.as_str() {
                    "auto" => IsomapMethod::Auto,
                    "exact" => IsomapMethod::Exact,
                    n => IsomapMethod::Landmark(int(n)?),
                }
            }
            "min_branch_shells" => p.min_branch_shells = int(&v)?,
            "min_branch_voxels" => p.min_branch_voxels = int(&v)?,
            "skew_threshold" => p.skew_threshold = num(&v)?,
            "bridge_gap_voxels" => p.bridge_gap_voxels = num(&v)?,
            "limb_bridge_gap_voxels" => p.limb_bridge_gap_voxels = num(&v)?,
            "neighbours" => {
                p.connectivity = Connectivity::parse(&v).ok_or_else(|| {
                    invalid(format!(
                        "option neighbours: '{v}' is not 6, 18, 26 or knn:K (K in 1..=64)"
                    ))
                })?
            }
            _ => return Err(invalid(format!("unknown option '{k}'"))),
        }
        let inner = p.clone().validate().map_err(|e| invalid(e.to_string()))?;
        s.params = p;
        s.inner = inner;
        Ok(())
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

/// Frees a frame (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_free(frame: *mut voxkin_frame) {
    // SAFETY: the pointer is NULL or a handle from its `_new`, freed once: the C API's contract.
    unsafe { free_box(frame) }
}
