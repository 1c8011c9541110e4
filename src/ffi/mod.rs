//! The C ABI: opaque handles over the safe core, plain data in and out.
//!
//! Conventions (`include/voxkin.h` is generated from this file by cbindgen):
//! * Handles are `voxkin_<type>`, created by `voxkin_<type>_new` / `_load` /
//!   `_read` and released by `voxkin_<type>_free`; `_free(NULL)` is a no-op.
//!   All handles are Box-owned.
//! * Every function returns a `voxkin_status`; on failure a readable message
//!   is kept per thread, copied out by `voxkin_last_error`. Out-parameters
//!   are written only on success.
//! * Threads: a handle passed as `const` may be shared by threads at once
//!   (rig, carver, solver, volume, frame are immutable); a non-const handle
//!   (sequence) is used by one thread at a time.
//! * No panic crosses the boundary: each entry point catches it and returns
//!   `VOXKIN_STATUS_PANIC`.
//! * Lengths are mm; arrays of points are `xyz` doubles with a stride in
//!   doubles between consecutive points (>= 3).

#![allow(non_camel_case_types)]
#![allow(clippy::missing_safety_doc)]

use crate::calibration::{load_rig, Rig};
use crate::carve::{CarveParams, Carver, MaskView};
use crate::graph::Connectivity;
use crate::grid::VoxelGrid;
use crate::model::FrameModel;
use crate::sequence::{model_and_motion, SequenceParams};
use crate::solver::{FrameSolution, IsomapMethod, NssParams, NssSolver};
use crate::track::fit::FrameData;
use crate::volume::PointVolume;
use std::cell::RefCell;
use std::ffi::{c_char, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// Result of every voxkin call. Values are stable and never reused.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum voxkin_status {
    /// Success.
    VOXKIN_STATUS_OK = 0,
    /// A required pointer was NULL.
    VOXKIN_STATUS_NULL_POINTER = 1,
    /// An argument broke its rule (see the message).
    VOXKIN_STATUS_INVALID_ARGUMENT = 2,
    /// A file could not be read, parsed or written.
    VOXKIN_STATUS_IO = 3,
    /// The volume could not be solved.
    VOXKIN_STATUS_SOLVE = 4,
    /// An output buffer is too small.
    VOXKIN_STATUS_BUFFER_TOO_SMALL = 5,
    /// An internal error (a bug); the handle involved should be freed.
    VOXKIN_STATUS_PANIC = 6,
}
use voxkin_status::*;

thread_local! {
    static LAST_ERROR: RefCell<String> = const { RefCell::new(String::new()) };
    /// Set while this thread runs inside a voxkin entry point: a panic there
    /// becomes a status and a message, and prints nothing on the host's stderr.
    static IN_CALL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    /// Where the last contained panic happened.
    static PANIC_AT: RefCell<String> = const { RefCell::new(String::new()) };
}

/// Installs (once) a panic hook that stays silent for panics inside voxkin
/// calls and hands every other panic to the hook that was there before, so a
/// Rust host keeps its own reporting.
fn install_quiet_panic_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if IN_CALL.with(|c| c.get()) {
                let at = info
                    .location()
                    .map(|l| format!(" at {}:{}", l.file(), l.line()))
                    .unwrap_or_default();
                PANIC_AT.with(|p| *p.borrow_mut() = at);
            } else {
                previous(info);
            }
        }));
    });
}

type Failure = (voxkin_status, String);

fn run(f: impl FnOnce() -> Result<(), Failure>) -> voxkin_status {
    install_quiet_panic_hook();
    let outer = IN_CALL.with(|c| c.replace(true));
    let result = catch_unwind(AssertUnwindSafe(f));
    IN_CALL.with(|c| c.set(outer));
    match result {
        Ok(Ok(())) => VOXKIN_STATUS_OK,
        Ok(Err((code, msg))) => {
            // Messages quote file contents: control bytes are escaped.
            LAST_ERROR.with(|e| *e.borrow_mut() = crate::text::escape_message(&msg));
            code
        }
        Err(p) => {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            let at = PANIC_AT.with(|p| std::mem::take(&mut *p.borrow_mut()));
            LAST_ERROR.with(|e| {
                *e.borrow_mut() = crate::text::escape_message(&format!("internal error: {msg}{at}"))
            });
            VOXKIN_STATUS_PANIC
        }
    }
}

/// `count` items of `size` bytes from a caller's pointer: refused when the
/// span could not be a real buffer (over `isize::MAX` bytes), as
/// `slice::from_raw_parts` requires.
fn check_span(what: &str, count: usize, size: usize) -> Result<(), Failure> {
    match count.checked_mul(size) {
        Some(b) if b <= isize::MAX as usize => Ok(()),
        _ => Err(invalid(format!(
            "{what}: {count} items cannot be a buffer in memory"
        ))),
    }
}

fn limit_error(e: crate::limits::LimitError) -> Failure {
    (VOXKIN_STATUS_INVALID_ARGUMENT, e.to_string())
}

/// Sets the process-wide memory limit in bytes (> 0): a call whose estimated
/// allocation is larger fails with a message giving both figures instead of
/// allocating. The default is 8 GiB or the VOXKIN_MEMORY_LIMIT environment
/// variable.
#[no_mangle]
pub extern "C" fn voxkin_set_memory_limit(bytes: u64) -> voxkin_status {
    run(|| {
        if bytes == 0 {
            return Err(invalid("the memory limit must be > 0 bytes"));
        }
        crate::limits::set_memory_limit(bytes);
        Ok(())
    })
}

fn null(what: &str) -> Failure {
    (VOXKIN_STATUS_NULL_POINTER, format!("{what} is NULL"))
}

fn invalid(msg: impl Into<String>) -> Failure {
    (VOXKIN_STATUS_INVALID_ARGUMENT, msg.into())
}

unsafe fn path_arg(p: *const c_char, what: &str) -> Result<std::path::PathBuf, Failure> {
    if p.is_null() {
        return Err(null(what));
    }
    let s = CStr::from_ptr(p)
        .to_str()
        .map_err(|_| invalid(format!("{what} is not UTF-8")))?;
    Ok(std::path::PathBuf::from(s))
}

/// The key and value of a `_set_option` call, as strings.
unsafe fn option_args(
    key: *const c_char,
    value: *const c_char,
) -> Result<(String, String), Failure> {
    if key.is_null() || value.is_null() {
        return Err(null("key or value"));
    }
    Ok((
        CStr::from_ptr(key).to_string_lossy().into_owned(),
        CStr::from_ptr(value).to_string_lossy().into_owned(),
    ))
}

/// An option's value as a number, or an error naming the option.
fn option_number(key: &str, v: &str) -> Result<f64, Failure> {
    v.trim()
        .parse::<f64>()
        .map_err(|_| invalid(format!("option {key}: '{v}' is not a number")))
}

/// Drops a Box-owned handle; NULL is a no-op; a panicking destructor is
/// contained.
unsafe fn free_box<T>(p: *mut T) {
    if !p.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(p))));
    }
}

unsafe fn put<T>(out: *mut *mut T, value: T) {
    *out = Box::into_raw(Box::new(value));
}

/// The copy-out rule for text: `*needed` receives the text's length in
/// bytes (without the NUL); a NULL `buf` only asks for it; otherwise the
/// text is copied NUL-terminated when `len > *needed`, and the call fails
/// with `VOXKIN_STATUS_BUFFER_TOO_SMALL` (writing nothing to `buf`) when not.
unsafe fn copy_text(
    text: &str,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> Result<(), Failure> {
    if needed.is_null() {
        return Err(null("needed"));
    }
    *needed = text.len();
    if buf.is_null() {
        return Ok(());
    }
    if len <= text.len() {
        return Err((
            VOXKIN_STATUS_BUFFER_TOO_SMALL,
            format!(
                "buffer holds {len} bytes, the text needs {} and a NUL",
                text.len()
            ),
        ));
    }
    check_span("buf", len, 1)?;
    std::ptr::copy_nonoverlapping(text.as_ptr(), buf as *mut u8, text.len());
    *buf.add(text.len()) = 0;
    Ok(())
}

/// Copies the calling thread's last error message (NUL-terminated, cut to
/// fit) into `buf` of `len` bytes, and returns the full message length
/// (without the NUL). `buf` may be NULL to ask for the length.
#[no_mangle]
pub unsafe extern "C" fn voxkin_last_error(buf: *mut c_char, len: usize) -> usize {
    catch_unwind(|| {
        LAST_ERROR.with(|e| {
            let msg = e.borrow();
            let bytes = msg.as_bytes();
            if !buf.is_null() && len > 0 {
                let n = bytes.len().min(len - 1);
                std::ptr::copy_nonoverlapping(bytes.as_ptr(), buf as *mut u8, n);
                *buf.add(n) = 0;
            }
            bytes.len()
        })
    })
    .unwrap_or(0)
}

/// The library version, e.g. "0.1.0" (static string).
#[no_mangle]
pub extern "C" fn voxkin_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr() as *const c_char
}

// ---------------------------------------------------------------- volumes

/// The occupied voxels of one frame.
pub struct voxkin_volume {
    inner: PointVolume,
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
            std::slice::from_raw_parts(xyz, total)
        };
        let mut pts: Vec<[f64; 3]> =
            crate::limits::try_vec("the volume's points", count).map_err(limit_error)?;
        pts.extend(
            (0..count).map(|i| [data[i * stride], data[i * stride + 1], data[i * stride + 2]]),
        );
        let v = PointVolume::from_world_points(&pts, voxel_size, None)
            .map_err(|e| invalid(e.to_string()))?;
        put(out, voxkin_volume { inner: v });
        Ok(())
    })
}

/// Reads a PLY volume; `voxel_size` <= 0 takes it from the header or the
/// point spacing.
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
        let p = path_arg(path, "path")?;
        let v = crate::ply::read_volume(&p, (voxel_size > 0.0).then_some(voxel_size))
            .map_err(|e| (VOXKIN_STATUS_IO, e.to_string()))?;
        put(out, voxkin_volume { inner: v });
        Ok(())
    })
}

/// Number of occupied voxels (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_len(volume: *const voxkin_volume) -> usize {
    catch_unwind(|| volume.as_ref().map_or(0, |v| v.inner.len())).unwrap_or(0)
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
        let v = volume.as_ref().ok_or_else(|| null("volume"))?;
        if xyz.is_null() || written.is_null() {
            return Err(null("xyz or written"));
        }
        if capacity < v.inner.len() {
            return Err((
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!(
                    "buffer holds {capacity} points, the volume has {}",
                    v.inner.len()
                ),
            ));
        }
        let out = std::slice::from_raw_parts_mut(xyz, 3 * v.inner.len());
        for (o, c) in out.chunks_mut(3).zip(v.inner.centres()) {
            o.copy_from_slice(&c);
        }
        *written = v.inner.len();
        Ok(())
    })
}

/// Frees a volume (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_volume_free(volume: *mut voxkin_volume) {
    free_box(volume)
}

// ---------------------------------------------------------------- solver

/// The per-frame NSS solver (immutable; shareable across threads).
pub struct voxkin_solver {
    params: NssParams,
    inner: NssSolver,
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
        put(out, voxkin_solver { params, inner });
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
        let s = solver.as_mut().ok_or_else(|| null("solver"))?;
        let (k, v) = option_args(key, value)?;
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
    inner: FrameSolution,
}

/// Solves one volume.
#[no_mangle]
pub unsafe extern "C" fn voxkin_solver_solve(
    solver: *const voxkin_solver,
    volume: *const voxkin_volume,
    out: *mut *mut voxkin_frame,
) -> voxkin_status {
    run(|| {
        let s = solver.as_ref().ok_or_else(|| null("solver"))?;
        let v = volume.as_ref().ok_or_else(|| null("volume"))?;
        if out.is_null() {
            return Err(null("out"));
        }
        let f = s
            .inner
            .solve(&v.inner)
            .map_err(|e| (VOXKIN_STATUS_SOLVE, e.to_string()))?;
        put(out, voxkin_frame { inner: f });
        Ok(())
    })
}

/// Frees a solver (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_solver_free(solver: *mut voxkin_solver) {
    free_box(solver)
}

/// Number of leaves of the frame's skeleton curve (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_leaf_count(frame: *const voxkin_frame) -> usize {
    catch_unwind(|| {
        frame
            .as_ref()
            .map_or(0, |f| f.inner.skeleton.leaves().len())
    })
    .unwrap_or(0)
}

/// Number of skeleton-curve nodes (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_frame_node_count(frame: *const voxkin_frame) -> usize {
    catch_unwind(|| frame.as_ref().map_or(0, |f| f.inner.skeleton.nodes.len())).unwrap_or(0)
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
        let f = frame.as_ref().ok_or_else(|| null("frame"))?;
        if xyz.is_null() || parents.is_null() {
            return Err(null("xyz or parents"));
        }
        let nodes = &f.inner.skeleton.nodes;
        if capacity < nodes.len() {
            return Err((
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!(
                    "buffers hold {capacity} nodes, the curve has {}",
                    nodes.len()
                ),
            ));
        }
        let pos = std::slice::from_raw_parts_mut(xyz, 3 * nodes.len());
        let par = std::slice::from_raw_parts_mut(parents, nodes.len());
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
    free_box(frame)
}

// ---------------------------------------------------------------- sequence

/// The sequence normaliser and motion (one thread at a time).
pub struct voxkin_sequence {
    params: SequenceParams,
    frames: Vec<Option<FrameModel>>,
    /// Surface voxels of every frame in the input world (for tracking).
    data: Vec<Option<FrameData>>,
    /// The result of `voxkin_sequence_finish` (cleared by a push or an
    /// option).
    finished: Option<crate::sequence::ModelAndMotion>,
}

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
        params.validate().map_err(|e| invalid(e.to_string()))?;
        put(
            out,
            voxkin_sequence {
                params,
                frames: Vec::new(),
                data: Vec::new(),
                finished: None,
            },
        );
        Ok(())
    })
}

/// Sets one option of the sequence passes by name: "cutoff_hz" (a number,
/// or "off"), "up" ("y" or "z": the input world's up axis), and the
/// normaliser's "new_track_cost", "min_support", "bandwidth",
/// "min_peak_mass", "min_joint_rotation_deg" (see `NormaliseParams`), and
/// "track" ("on" or "off", default on: pass 4, model-based tracking of
/// the frames' voxels), and "body_model" (the path of a body model written
/// by `voxkin_sequence_write_model` or `voxkin solve --model-out`, tracked
/// instead of acquiring one; "none" drops it), and "names" ("humanoid",
/// the default: humanoid joint names when the tree is one, or
/// "structural"), and "rest_pose" ("reference", the default: the
/// reference frame's posture, or "mean": every segment at its mean
/// orientation). The sequence is unchanged when the
/// value is invalid.
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_set_option(
    seq: *mut voxkin_sequence,
    key: *const c_char,
    value: *const c_char,
) -> voxkin_status {
    run(|| {
        let s = seq.as_mut().ok_or_else(|| null("seq"))?;
        let (k, v) = option_args(key, value)?;
        let num = |v: &str| option_number(&k, v);
        let mut p = s.params.clone();
        match k.as_str() {
            "cutoff_hz" => {
                p.cutoff_hz = match v.trim() {
                    "off" => None,
                    x => {
                        let c = num(x)?;
                        if !(c.is_finite() && c > 0.0) {
                            return Err(invalid(format!(
                                "option cutoff_hz: must be finite and > 0 (or off), got {v}"
                            )));
                        }
                        Some(c)
                    }
                }
            }
            "up" => {
                p.up = match v.trim() {
                    "y" | "Y" => crate::synth::Up::Y,
                    "z" | "Z" => crate::synth::Up::Z,
                    _ => return Err(invalid(format!("option up: '{v}' is not y or z"))),
                }
            }
            "new_track_cost" => p.normalise.new_track_cost = num(&v)?,
            "min_support" => p.normalise.min_support = num(&v)?,
            "bandwidth" => p.normalise.bandwidth = num(&v)?,
            "min_peak_mass" => p.normalise.min_peak_mass = num(&v)?,
            "min_joint_rotation_deg" => p.normalise.min_joint_rotation_deg = num(&v)?,
            "body_model" => {
                p.body_model = match v.trim() {
                    "none" | "" => None,
                    path => {
                        let text = std::fs::read_to_string(path).map_err(|e| {
                            (VOXKIN_STATUS_IO, format!("option body_model: {path}: {e}"))
                        })?;
                        let f = crate::track::ModelFile::parse(&text)
                            .map_err(|e| invalid(format!("option body_model: {path}: {e}")))?;
                        Some(f.model)
                    }
                }
            }
            "names" => {
                p.naming = match v.trim() {
                    "humanoid" => crate::naming::Naming::Humanoid,
                    "structural" => crate::naming::Naming::Structural,
                    _ => {
                        return Err(invalid(format!(
                            "option names: '{v}' is not humanoid or structural"
                        )))
                    }
                }
            }
            "rest_pose" => {
                p.rest_pose = match v.trim() {
                    "reference" => crate::motion::RestPose::Reference,
                    "mean" => crate::motion::RestPose::Mean,
                    _ => {
                        return Err(invalid(format!(
                            "option rest_pose: '{v}' is not reference or mean"
                        )))
                    }
                }
            }
            "track" => {
                p.track = match v.trim() {
                    "on" | "1" | "true" => Some(p.track.unwrap_or_default()),
                    "off" | "0" | "false" => None,
                    _ => return Err(invalid(format!("option track: '{v}' is not on or off"))),
                }
            }
            _ => return Err(invalid(format!("unknown option '{k}'"))),
        }
        p.validate().map_err(|e| invalid(e.to_string()))?;
        s.params = p;
        s.finished = None;
        Ok(())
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
        let s = seq.as_mut().ok_or_else(|| null("seq"))?;
        let f = frame.as_ref();
        if let (Some(f), Some(first)) = (f, s.data.iter().flatten().next()) {
            let (e, g) = (first.voxel_size, f.inner.volume.voxel_size());
            if (e - g).abs() > 1e-9 * e {
                return Err(invalid(format!(
                    "frame {}: voxel size {} mm differs from {} mm of the first frame",
                    s.frames.len(),
                    crate::text::num(g),
                    crate::text::num(e)
                )));
            }
        }
        s.frames
            .try_reserve(1)
            .map_err(|_| invalid("out of memory"))?;
        s.data
            .try_reserve(1)
            .map_err(|_| invalid("out of memory"))?;
        s.frames.push(f.map(|f| f.inner.model.clone()));
        s.data
            .push(f.map(|f| crate::track::surface_data(&f.inner.volume, |p| p)));
        s.finished = None;
        Ok(())
    })
}

/// Number of frames pushed (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_frame_count(seq: *const voxkin_sequence) -> usize {
    catch_unwind(|| seq.as_ref().map_or(0, |s| s.frames.len())).unwrap_or(0)
}

/// Frame models and surface voxels of a sequence, Y-up.
type SequenceInputs = (Vec<Option<FrameModel>>, Vec<Option<FrameData>>);

/// The pushed frames' models and surface voxels in the Y-up world; an
/// error when no frame was solved.
fn sequence_inputs(s: &voxkin_sequence) -> Result<SequenceInputs, (voxkin_status, String)> {
    if s.frames.iter().all(|f| f.is_none()) {
        return Err((
            VOXKIN_STATUS_SOLVE,
            "the sequence has no solved frame".into(),
        ));
    }
    let up = s.params.up;
    let frames: Vec<Option<FrameModel>> = s
        .frames
        .iter()
        .map(|f| {
            f.as_ref()
                .map(|m| m.mapped(|p| crate::sequence::to_y_up(up, p)))
        })
        .collect();
    let data: Vec<Option<FrameData>> = s
        .data
        .iter()
        .map(|d| {
            d.as_ref().map(|d| FrameData {
                points: d
                    .points
                    .iter()
                    .map(|p| crate::sequence::to_y_up(up, (*p).into()).into())
                    .collect(),
                voxel_size: d.voxel_size,
            })
        })
        .collect();
    Ok((frames, data))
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
        let s = seq.as_ref().ok_or_else(|| null("seq"))?;
        let p = path_arg(path, "path")?;
        if !(mm_per_unit.is_finite() && mm_per_unit > 0.0) {
            return Err(invalid(format!(
                "mm_per_unit must be finite and > 0, got {}",
                crate::text::num(mm_per_unit)
            )));
        }
        let (frames, data) = sequence_inputs(s)?;
        let motion = model_and_motion(&frames, &data, &s.params)
            .map_err(|e| (VOXKIN_STATUS_SOLVE, e.to_string()))?
            .motion;
        let text = crate::bvh::Bvh::from_motion(&motion, mm_per_unit).to_text();
        crate::fsutil::write_atomic(&p, text.as_bytes())
            .map_err(|e| (VOXKIN_STATUS_IO, format!("{}: {e}", p.display())))?;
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
        let s = seq.as_ref().ok_or_else(|| null("seq"))?;
        let p = path_arg(path, "path")?;
        if s.params.track.is_none() {
            return Err(invalid(
                "tracking is off (option track): no body model to write",
            ));
        }
        let (frames, data) = sequence_inputs(s)?;
        let out = model_and_motion(&frames, &data, &s.params)
            .map_err(|e| (VOXKIN_STATUS_SOLVE, e.to_string()))?;
        let tr = out.tracked.expect("tracking is on");
        let voxel = data
            .iter()
            .flatten()
            .map(|d| d.voxel_size)
            .next()
            .unwrap_or(1.0);
        let bytes = serde_json::to_vec_pretty(&crate::track::ModelFile::new(tr.model, voxel))
            .map_err(|e| (VOXKIN_STATUS_IO, e.to_string()))?;
        crate::fsutil::write_atomic(&p, &bytes)
            .map_err(|e| (VOXKIN_STATUS_IO, format!("{}: {e}", p.display())))?;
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
        let s = seq.as_mut().ok_or_else(|| null("seq"))?;
        let (frames, data) = sequence_inputs(s)?;
        let out = model_and_motion(&frames, &data, &s.params)
            .map_err(|e| (VOXKIN_STATUS_SOLVE, e.to_string()))?;
        s.finished = Some(out);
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
        let s = seq.as_ref().ok_or_else(|| null("seq"))?;
        if !(mm_per_unit.is_finite() && mm_per_unit > 0.0) {
            return Err(invalid(format!(
                "mm_per_unit must be finite and > 0, got {}",
                crate::text::num(mm_per_unit)
            )));
        }
        let text = crate::bvh::Bvh::from_motion(&finished(s)?.motion, mm_per_unit).to_text();
        copy_text(&text, buf, len, needed)
    })
}

/// Joints of the finished motion (0 for NULL or before
/// `voxkin_sequence_finish`).
#[no_mangle]
pub unsafe extern "C" fn voxkin_sequence_joint_count(seq: *const voxkin_sequence) -> usize {
    catch_unwind(|| {
        seq.as_ref()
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
        let s = seq.as_ref().ok_or_else(|| null("seq"))?;
        let m = &finished(s)?.motion;
        let j = m.joints.get(joint).ok_or_else(|| {
            invalid(format!(
                "joint {joint}: the motion has {} joints",
                m.joints.len()
            ))
        })?;
        copy_text(&j.name, buf, len, needed)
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
        let s = seq.as_ref().ok_or_else(|| null("seq"))?;
        if parents.is_null() {
            return Err(null("parents"));
        }
        let m = &finished(s)?.motion;
        let n = m.joints.len();
        if capacity < n {
            return Err((
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!("buffer holds {capacity} joints, the motion has {n}"),
            ));
        }
        let out = std::slice::from_raw_parts_mut(parents, n);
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
        let s = seq.as_ref().ok_or_else(|| null("seq"))?;
        let m = &finished(s)?.motion;
        let (n, frames) = (m.joints.len(), m.frame_count());
        if frame >= frames {
            return Err(invalid(format!(
                "frame {frame}: the motion has {frames} frames"
            )));
        }
        if capacity < n {
            return Err((
                VOXKIN_STATUS_BUFFER_TOO_SMALL,
                format!("buffers hold {capacity} joints, the motion has {n}"),
            ));
        }
        if !xyz.is_null() {
            let out = std::slice::from_raw_parts_mut(xyz, 3 * n);
            for (o, p) in out.chunks_mut(3).zip(m.world_positions(frame).0) {
                o.copy_from_slice(&p);
            }
        }
        if !wxyz.is_null() {
            let out = std::slice::from_raw_parts_mut(wxyz, 4 * n);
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
    free_box(seq)
}

// ---------------------------------------------------------------- carver

/// A calibrated rig (immutable; shareable across threads).
pub struct voxkin_rig {
    inner: Rig,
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
        let p = path_arg(path, "path")?;
        if mm_per_unit.is_nan() || mm_per_unit == f64::INFINITY {
            return Err(invalid(format!(
                "mm_per_unit must be finite (or <= 0 for the format's unit), got {}",
                crate::text::num(mm_per_unit)
            )));
        }
        let rig = load_rig(&p, (mm_per_unit > 0.0).then_some(mm_per_unit))
            .map_err(|e| (VOXKIN_STATUS_IO, e.to_string()))?;
        put(out, voxkin_rig { inner: rig });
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
        let cams = std::slice::from_raw_parts(cameras, count);
        let mut parts = Vec::with_capacity(count);
        for (i, c) in cams.iter().enumerate() {
            if c.name.is_null() {
                return Err(null(&format!("cameras[{i}].name")));
            }
            let name = CStr::from_ptr(c.name)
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
        put(out, voxkin_rig { inner: rig });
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
        let r = rig.as_ref().ok_or_else(|| null("rig"))?;
        let c = r.inner.cameras.get(index).ok_or_else(|| {
            invalid(format!(
                "camera {index}: the rig has {} cameras",
                r.inner.cameras.len()
            ))
        })?;
        copy_text(&c.name, buf, len, needed)
    })
}

/// Number of cameras (0 for NULL).
#[no_mangle]
pub unsafe extern "C" fn voxkin_rig_camera_count(rig: *const voxkin_rig) -> usize {
    catch_unwind(|| rig.as_ref().map_or(0, |r| r.inner.cameras.len())).unwrap_or(0)
}

/// Frees a rig (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_rig_free(rig: *mut voxkin_rig) {
    free_box(rig)
}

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
    inner: Carver,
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
        let r = rig.as_ref().ok_or_else(|| null("rig"))?;
        if bounds.is_null() || out.is_null() {
            return Err(null("bounds or out"));
        }
        let b = std::slice::from_raw_parts(bounds, 6);
        let grid = VoxelGrid::from_bounds([b[0], b[1], b[2]], [b[3], b[4], b[5]], voxel_size)
            .map_err(|e| invalid(e.to_string()))?;
        let params = CarveParams {
            min_views: (min_views > 0).then_some(min_views as usize),
            threshold,
            ..CarveParams::default()
        };
        let c = Carver::new(&r.inner.cameras, grid, params).map_err(|e| invalid(e.to_string()))?;
        put(out, voxkin_carver { inner: c });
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
        let c = carver.as_ref().ok_or_else(|| null("carver"))?;
        if masks.is_null() || out.is_null() {
            return Err(null("masks or out"));
        }
        let cameras = c.inner.cameras().len();
        if count != cameras {
            return Err(invalid(format!("got {count} masks for {cameras} cameras")));
        }
        let ms = std::slice::from_raw_parts(masks, count);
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
                data: std::slice::from_raw_parts(m.data, len),
                width: m.width,
                height: m.height,
                stride: m.stride,
            });
        }
        let v = c.inner.carve(&views).map_err(|e| invalid(e.to_string()))?;
        put(out, voxkin_volume { inner: v });
        Ok(())
    })
}

/// Sets one carve-time option by name: "threshold" (0..=255: mask values
/// above it are foreground), "min_views" (silhouette votes a voxel needs;
/// 0 = every camera that sees it), "min_seen" (>= 1: a voxel fewer cameras
/// see stays empty; default 2), "exhaustive" ("on": test every voxel,
/// "off": skip cells the cameras prove empty; same result). The look-up
/// tables are kept. Not to be called while another thread carves with the
/// carver; unchanged when the value is invalid.
#[no_mangle]
pub unsafe extern "C" fn voxkin_carver_set_option(
    carver: *mut voxkin_carver,
    key: *const c_char,
    value: *const c_char,
) -> voxkin_status {
    run(|| {
        let c = carver.as_mut().ok_or_else(|| null("carver"))?;
        let (k, v) = option_args(key, value)?;
        let mut p = c.inner.params().clone();
        let whole = |v: &str| -> Result<usize, Failure> {
            let x = option_number(&k, v)?;
            if !(x >= 0.0 && x.fract() == 0.0 && x <= u32::MAX as f64) {
                return Err(invalid(format!(
                    "option {k}: '{v}' is not a whole number >= 0"
                )));
            }
            Ok(x as usize)
        };
        match k.as_str() {
            "threshold" => {
                let t = whole(&v)?;
                if t > 255 {
                    return Err(invalid(format!("option threshold: {t} is above 255")));
                }
                p.threshold = t as u8;
            }
            "min_views" => p.min_views = Some(whole(&v)?).filter(|&x| x > 0),
            "min_seen" => p.min_seen = whole(&v)?,
            "exhaustive" => {
                p.coarse_to_fine = match v.trim() {
                    "on" | "1" | "true" => false,
                    "off" | "0" | "false" => true,
                    _ => {
                        return Err(invalid(format!(
                            "option exhaustive: '{v}' is not on or off"
                        )))
                    }
                }
            }
            _ => return Err(invalid(format!("unknown option '{k}'"))),
        }
        c.inner
            .set_params(p)
            .map_err(|e| invalid(format!("option {k}: {e}")))?;
        Ok(())
    })
}

/// Frees a carver (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn voxkin_carver_free(carver: *mut voxkin_carver) {
    free_box(carver)
}

/// Tests of the pointer handling itself: small enough to run under Miri
/// (`cargo +nightly miri test --lib ffi::tests`), which checks every raw
/// read and write against the buffers' real bounds.
#[cfg(test)]
mod tests {
    use super::*;
    use std::ptr::{null, null_mut};

    fn message() -> String {
        let mut buf = [0 as c_char; 96];
        let n = unsafe { voxkin_last_error(buf.as_mut_ptr(), buf.len()) };
        let bytes: Vec<u8> = buf
            .iter()
            .take_while(|&&b| b != 0)
            .map(|&b| b as u8)
            .collect();
        assert!(bytes.len() <= n);
        String::from_utf8(bytes).unwrap()
    }

    #[test]
    fn last_error_cuts_to_the_buffer_and_reports_the_full_length() {
        unsafe {
            assert_eq!(voxkin_volume_len(null()), 0);
            assert_eq!(
                voxkin_volume_from_points(null(), 2, 3, 1.0, null_mut()),
                VOXKIN_STATUS_NULL_POINTER
            );
            let full = voxkin_last_error(null_mut(), 0);
            assert_eq!(full, "out is NULL".len());
            let mut tiny = [1 as c_char; 4];
            assert_eq!(voxkin_last_error(tiny.as_mut_ptr(), tiny.len()), full);
            assert_eq!(tiny[3], 0, "NUL-terminated within the buffer");
            assert_eq!(message(), "out is NULL");
        }
    }

    #[test]
    fn a_panic_inside_a_call_is_a_status_and_prints_nothing() {
        let line = line!() + 1;
        let st = run(|| panic!("boom"));
        assert_eq!(st, VOXKIN_STATUS_PANIC);
        // The message names the panic and where it happened: both were
        // recorded by the quiet branch of the hook, which prints nothing.
        let mut buf = [0 as c_char; 200];
        let n = unsafe { voxkin_last_error(buf.as_mut_ptr(), buf.len()) };
        let msg: String = buf[..n.min(199)].iter().map(|&b| b as u8 as char).collect();
        assert_eq!(
            msg,
            format!("internal error: boom at src/ffi/mod.rs:{line}")
        );
        // Outside a call, panics reach the previous hook again.
        assert!(!IN_CALL.with(|c| c.get()));
    }

    #[test]
    fn strided_points_are_read_within_the_buffer() {
        unsafe {
            // Three points, stride 5, the buffer exactly as long as the span.
            let xyz = [
                0.0, 0.0, 0.0, 9.0, 9.0, 10.0, 0.0, 0.0, 9.0, 9.0, 20.0, 0.0, 0.0,
            ];
            let mut v = null_mut();
            assert_eq!(
                voxkin_volume_from_points(xyz.as_ptr(), 3, 5, 10.0, &mut v),
                VOXKIN_STATUS_OK
            );
            assert_eq!(voxkin_volume_len(v), 3);
            let mut out = [0.0f64; 9];
            let mut written = 0usize;
            assert_eq!(
                voxkin_volume_centres(v, out.as_mut_ptr(), 2, &mut written),
                VOXKIN_STATUS_BUFFER_TOO_SMALL
            );
            assert_eq!(
                voxkin_volume_centres(v, out.as_mut_ptr(), 3, &mut written),
                VOXKIN_STATUS_OK
            );
            assert_eq!(written, 3);
            assert!(out.iter().all(|x| x.is_finite()));
            voxkin_volume_free(v);
            // A span that cannot be a buffer is refused before it is read.
            let mut v = null_mut();
            assert_eq!(
                voxkin_volume_from_points(xyz.as_ptr(), usize::MAX / 4, 3, 10.0, &mut v),
                VOXKIN_STATUS_INVALID_ARGUMENT
            );
            assert!(v.is_null());
        }
    }

    #[test]
    fn padded_masks_are_read_within_their_strides() {
        unsafe {
            let cams = crate::synth::render::RingRig {
                cameras: 2,
                radius: 2000.0,
                height: 0.0,
                target: [0.0; 3],
                focal: 20.0,
                width: 8,
                image_height: 6,
                k1: 0.0,
            }
            .build();
            let rig = Box::into_raw(Box::new(voxkin_rig {
                inner: Rig {
                    cameras: cams,
                    format: crate::calibration::CalibFormat::Anipose,
                    mm_per_unit: 1.0,
                },
            }));
            assert_eq!(voxkin_rig_camera_count(rig), 2);
            let bounds = [-100.0, -100.0, -100.0, 100.0, 100.0, 100.0];
            let mut carver = null_mut();
            assert_eq!(
                voxkin_carver_new(rig, bounds.as_ptr(), 50.0, 0, 127, &mut carver),
                VOXKIN_STATUS_OK
            );
            // Rows of 8 pixels, 3 bytes of padding: the last row has none.
            let stride = 11;
            let buf = vec![255u8; stride * 5 + 8];
            let m = voxkin_mask {
                data: buf.as_ptr(),
                width: 8,
                height: 6,
                stride,
            };
            let masks = [m, m];
            let mut v = null_mut();
            assert_eq!(
                voxkin_carver_carve(carver, masks.as_ptr(), 2, &mut v),
                VOXKIN_STATUS_OK
            );
            assert!(voxkin_volume_len(v) > 0);
            voxkin_volume_free(v);
            let bad = [voxkin_mask { stride: 4, ..m }, m];
            assert_eq!(
                voxkin_carver_carve(carver, bad.as_ptr(), 2, &mut v),
                VOXKIN_STATUS_INVALID_ARGUMENT
            );
            assert!(message().contains("stride >= width"));
            voxkin_carver_free(carver);
            voxkin_rig_free(rig);
        }
    }

    #[test]
    fn options_take_strings_and_report_bad_ones() {
        unsafe {
            let mut s = null_mut();
            assert_eq!(voxkin_sequence_new(30.0, 6.0, &mut s), VOXKIN_STATUS_OK);
            let k = c"cutoff_hz";
            let bad = c"14.9999";
            assert_eq!(
                voxkin_sequence_set_option(s, k.as_ptr(), bad.as_ptr()),
                VOXKIN_STATUS_OK
            );
            let too_high = c"15";
            assert_eq!(
                voxkin_sequence_set_option(s, k.as_ptr(), too_high.as_ptr()),
                VOXKIN_STATUS_INVALID_ARGUMENT
            );
            assert_eq!(
                voxkin_sequence_set_option(s, null(), too_high.as_ptr()),
                VOXKIN_STATUS_NULL_POINTER
            );
            assert_eq!(voxkin_sequence_push(s, null()), VOXKIN_STATUS_OK);
            assert_eq!(voxkin_sequence_frame_count(s), 1);
            voxkin_sequence_free(s);
        }
    }
}
