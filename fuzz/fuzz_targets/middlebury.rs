#![no_main]
//! Middlebury `*_par.txt` calibrations; every image is 640 x 480 except
//! those whose name the fuzzer makes unreadable.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|bytes: &[u8]| {
    let text = String::from_utf8_lossy(bytes);
    let _ =
        voxkin::calibration::parse_middlebury_rig(Path::new("x_par.txt"), &text, None, |name| {
            if name.len() % 7 == 3 {
                Err(format!("{name}: no such image"))
            } else {
                Ok((640, 480))
            }
        });
});
