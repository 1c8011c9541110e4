//! The process-wide memory limit through the C ABI (its own test binary:
//! the limit is global to the process).

use voxkin::ffi::*;

#[test]
fn a_call_over_the_memory_limit_fails_with_the_estimate() {
    unsafe {
        assert_eq!(
            voxkin_set_memory_limit(0),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        assert_eq!(
            voxkin_set_memory_limit(1000),
            voxkin_status::VOXKIN_STATUS_OK
        );
        let pts = vec![0.0f64; 3 * 100];
        let mut v = std::ptr::null_mut();
        assert_eq!(
            voxkin_volume_from_points(pts.as_ptr(), 100, 3, 10.0, &mut v),
            voxkin_status::VOXKIN_STATUS_INVALID_ARGUMENT
        );
        let mut buf = vec![0u8; 512];
        let n = voxkin_last_error(buf.as_mut_ptr() as *mut _, buf.len());
        let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
        assert!(
            msg.contains("would need about 2.3 KiB, more than the memory limit of 1000 bytes"),
            "{msg}"
        );
        assert!(v.is_null());
        assert_eq!(
            voxkin_set_memory_limit(1 << 30),
            voxkin_status::VOXKIN_STATUS_OK
        );
        assert_eq!(
            voxkin_volume_from_points(pts.as_ptr(), 100, 3, 10.0, &mut v),
            voxkin_status::VOXKIN_STATUS_OK
        );
        voxkin_volume_free(v);
    }
}
