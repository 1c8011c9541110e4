#![no_main]
//! anipose / FreeMoCap / Pose2Sim TOML calibrations.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|bytes: &[u8]| {
    let text = String::from_utf8_lossy(bytes);
    for mm in [None, Some(1.0)] {
        if let Ok(rig) = voxkin::calibration::parse_toml_rig(Path::new("fuzz.toml"), &text, mm) {
            // What we read, we write and read again.
            let again = voxkin::calibration::parse_toml_rig(
                Path::new("again.toml"),
                &voxkin::calibration::to_anipose_toml(&rig.cameras),
                Some(1.0),
            );
            assert!(again.is_ok(), "{again:?}");
        }
    }
});
