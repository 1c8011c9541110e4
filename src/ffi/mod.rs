//! The C ABI: opaque handles over the safe core, plain data in and out.
//!
//! Conventions (`include/voxkin.h` is generated from `src/ffi/` by cbindgen;
//! one file per C type: `volume.rs`, `solver.rs` (solver and frame),
//! `sequence.rs`, `rig.rs` (rig and camera), `carver.rs` (mask and carver),
//! `tracker.rs` (live tracker)):
//! * Handles are `voxkin_<type>`, created by `voxkin_<type>_new` / `_load` /
//!   `_read` and released by `voxkin_<type>_free`; `_free(NULL)` is a no-op.
//!   All handles are Box-owned.
//! * Every function returns a `voxkin_status`; on failure a readable message
//!   is kept per thread, copied out by `voxkin_last_error`. Out-parameters
//!   are written only on success.
//! * Threads: a handle passed as `const` may be shared by threads at once
//!   (rig, carver, solver, volume, frame are immutable); a non-const handle
//!   (sequence, tracker) is used by one thread at a time.
//! * No panic crosses the boundary: each entry point catches it and returns
//!   `VOXKIN_STATUS_PANIC`.
//! * Lengths are mm; arrays of points are `xyz` doubles with a stride in
//!   doubles between consecutive points (>= 3).
//! * Every raw-pointer use is an `unsafe {}` block with a `// SAFETY:`
//!   note saying which part of the contract makes it sound
//!   (`unsafe_op_in_unsafe_fn` and clippy's `undocumented_unsafe_blocks`
//!   are denied here).

#![allow(non_camel_case_types)]
#![allow(clippy::missing_safety_doc)]
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]

use crate::calibration::{load_rig, Rig};
use crate::carve::{CarveParams, Carver, MaskView};
use crate::grid::VoxelGrid;
use crate::sequence::SequenceParams;
use crate::solver::{FrameSolution, NssParams, NssSolver};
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
    /// The progress callback asked to stop; nothing was kept or written.
    VOXKIN_STATUS_CANCELLED = 7,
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

/// A failed call: the status it returns and the message
/// `voxkin_last_error` gives. Core errors become one through the `From`
/// impls below (one mapping per error type), so entry points use `?`.
struct Failure {
    status: voxkin_status,
    message: String,
}

fn fail(status: voxkin_status, message: impl Into<String>) -> Failure {
    Failure {
        status,
        message: message.into(),
    }
}

impl From<crate::sequence::SequenceError> for Failure {
    fn from(e: crate::sequence::SequenceError) -> Self {
        use crate::sequence::SequenceError as E;
        let status = match &e {
            E::BadParameter(_) | E::VoxelSizeMismatch { .. } | E::OutOfMemory(_) => {
                VOXKIN_STATUS_INVALID_ARGUMENT
            }
            E::Cancelled => VOXKIN_STATUS_CANCELLED,
            E::NoFrames | E::NothingSolved { .. } | E::Normalise(_) => VOXKIN_STATUS_SOLVE,
        };
        fail(status, e.to_string())
    }
}

impl From<crate::solver::SolveError> for Failure {
    fn from(e: crate::solver::SolveError) -> Self {
        let status = match &e {
            crate::solver::SolveError::BadParameter(_) => VOXKIN_STATUS_INVALID_ARGUMENT,
            _ => VOXKIN_STATUS_SOLVE,
        };
        fail(status, e.to_string())
    }
}

/// A calibration file that cannot be read or parsed, or has a bad field
/// (a rig given in memory maps its field errors to an invalid argument).
impl From<crate::calibration::CalibError> for Failure {
    fn from(e: crate::calibration::CalibError) -> Self {
        fail(VOXKIN_STATUS_IO, e.to_string())
    }
}

impl From<crate::ply::PlyError> for Failure {
    fn from(e: crate::ply::PlyError) -> Self {
        fail(VOXKIN_STATUS_IO, e.to_string())
    }
}

impl From<crate::limits::LimitError> for Failure {
    fn from(e: crate::limits::LimitError) -> Self {
        fail(VOXKIN_STATUS_INVALID_ARGUMENT, e.to_string())
    }
}

impl From<crate::carve::CarveError> for Failure {
    fn from(e: crate::carve::CarveError) -> Self {
        fail(VOXKIN_STATUS_INVALID_ARGUMENT, e.to_string())
    }
}

impl From<crate::grid::GridError> for Failure {
    fn from(e: crate::grid::GridError) -> Self {
        fail(VOXKIN_STATUS_INVALID_ARGUMENT, e.to_string())
    }
}

impl From<crate::volume::VolumeError> for Failure {
    fn from(e: crate::volume::VolumeError) -> Self {
        fail(VOXKIN_STATUS_INVALID_ARGUMENT, e.to_string())
    }
}

fn run(f: impl FnOnce() -> Result<(), Failure>) -> voxkin_status {
    install_quiet_panic_hook();
    let outer = IN_CALL.with(|c| c.replace(true));
    let result = catch_unwind(AssertUnwindSafe(f));
    IN_CALL.with(|c| c.set(outer));
    match result {
        Ok(Ok(())) => VOXKIN_STATUS_OK,
        Ok(Err(Failure {
            status: code,
            message: msg,
        })) => {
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
    fail(VOXKIN_STATUS_NULL_POINTER, format!("{what} is NULL"))
}

fn invalid(msg: impl Into<String>) -> Failure {
    fail(VOXKIN_STATUS_INVALID_ARGUMENT, msg)
}

unsafe fn path_arg(p: *const c_char, what: &str) -> Result<std::path::PathBuf, Failure> {
    if p.is_null() {
        return Err(null(what));
    }
    // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
    // API's contract.
    let s = unsafe { CStr::from_ptr(p) }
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
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        unsafe { CStr::from_ptr(key) }
            .to_string_lossy()
            .into_owned(),
        // SAFETY: the strings are NULL (checked) or NUL-terminated and live during the call: the C
        // API's contract.
        unsafe { CStr::from_ptr(value) }
            .to_string_lossy()
            .into_owned(),
    ))
}

/// An option key as a string.
unsafe fn key_arg(key: *const c_char) -> Result<String, Failure> {
    if key.is_null() {
        return Err(null("key"));
    }
    // SAFETY: the string is NULL (checked) or NUL-terminated and lives during the call: the C
    // API's contract.
    Ok(unsafe { CStr::from_ptr(key) }
        .to_string_lossy()
        .into_owned())
}

impl From<crate::options::OptionError> for Failure {
    fn from(e: crate::options::OptionError) -> Self {
        let status = match &e {
            crate::options::OptionError::Io { .. } => VOXKIN_STATUS_IO,
            _ => VOXKIN_STATUS_INVALID_ARGUMENT,
        };
        fail(status, e.to_string())
    }
}

/// The options of one table ("solver", "sequence", "carver" or
/// "tracker") as JSON text: an array of `{"key", "values", "default",
/// "help"}` objects, in the order of the handle's `_set_option` docs,
/// under the copy-out rule of `voxkin_last_error_message`'s siblings
/// (`*needed` gets the length, a NULL `buf` only asks for it). What the
/// command line's flags and the Python binding's keyword arguments are
/// made from.
#[no_mangle]
pub unsafe extern "C" fn voxkin_options_describe(
    table: *const c_char,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> voxkin_status {
    run(|| {
        if table.is_null() {
            return Err(null("table"));
        }
        // SAFETY: the string is NULL (checked) or NUL-terminated and lives during the call.
        let t = unsafe { CStr::from_ptr(table) }.to_string_lossy();
        let d = crate::options::describe_table(&t).ok_or_else(|| {
            invalid(format!(
                "no option table '{t}' (tables: {})",
                crate::options::TABLES.join(", ")
            ))
        })?;
        let text = serde_json::to_string(&d).map_err(|e| invalid(e.to_string()))?;
        // SAFETY: `buf` holds `len` bytes or is NULL, `needed` is NULL (checked) or writable.
        unsafe { copy_text(&text, buf, len, needed) }
    })
}

/// Drops a Box-owned handle; NULL is a no-op; a panicking destructor is
/// contained.
unsafe fn free_box<T>(p: *mut T) {
    if !p.is_null() {
        // SAFETY: the pointer came from `Box::into_raw` in `put` and is freed once.
        let _ = catch_unwind(AssertUnwindSafe(|| drop(unsafe { Box::from_raw(p) })));
    }
}

unsafe fn put<T>(out: *mut *mut T, value: T) {
    // SAFETY: the out-pointer was checked non-NULL above and points to writable storage: the C
    // API's contract.
    unsafe { *out = Box::into_raw(Box::new(value)) };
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
    // SAFETY: the out-pointer was checked non-NULL above and points to writable storage: the C
    // API's contract.
    unsafe { *needed = text.len() };
    if buf.is_null() {
        return Ok(());
    }
    if len <= text.len() {
        return Err(fail(
            VOXKIN_STATUS_BUFFER_TOO_SMALL,
            format!(
                "buffer holds {len} bytes, the text needs {} and a NUL",
                text.len()
            ),
        ));
    }
    check_span("buf", len, 1)?;
    // SAFETY: `buf` holds `len > text.len()` bytes (checked above) and cannot overlap the Rust
    // string.
    unsafe { std::ptr::copy_nonoverlapping(text.as_ptr(), buf as *mut u8, text.len()) };
    // SAFETY: the out-pointer was checked non-NULL above and points to writable storage: the C
    // API's contract.
    unsafe { *buf.add(text.len()) = 0 };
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
                // SAFETY: `buf` holds `len > text.len()` bytes (checked above) and cannot overlap
                // the Rust string.
                unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), buf as *mut u8, n) };
                // SAFETY: the out-pointer was checked non-NULL above and points to writable
                // storage: the C API's contract.
                unsafe { *buf.add(n) = 0 };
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

mod carver;
mod rig;
mod sequence;
mod solver;
mod tracker;
mod volume;

pub use carver::*;
pub use rig::*;
pub use sequence::*;
pub use solver::*;
pub use tracker::*;
pub use volume::*;

/// Tests of the pointer handling itself: small enough to run under Miri
/// (`cargo +nightly miri test --lib ffi::tests`), which checks every raw
/// read and write against the buffers' real bounds.
#[cfg(test)]
// The tests call the C API with pointers they own.
#[allow(clippy::undocumented_unsafe_blocks)]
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
