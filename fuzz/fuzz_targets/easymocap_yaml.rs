#![no_main]
//! EasyMocap intri.yml / extri.yml pairs (OpenCV FileStorage YAML): raw, and
//! generated with fuzzer-chosen matrix sizes and data.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

#[derive(arbitrary::Arbitrary, Debug)]
enum Input {
    /// intri.yml, a line `===`, extri.yml.
    Raw(Vec<u8>),
    Structured(voxkin_fuzz::EasyMocapSpec),
}

fuzz_target!(|input: Input| {
    let (intri, extri) = match input {
        Input::Raw(raw) => {
            let text = String::from_utf8_lossy(&raw).into_owned();
            let (a, b) = text.split_once("\n===\n").unwrap_or((&text, ""));
            (a.to_string(), b.to_string())
        }
        Input::Structured(s) => s.render(),
    };
    let _ = voxkin::calibration::parse_easymocap_rig(
        (Path::new("intri.yml"), &intri),
        (Path::new("extri.yml"), &extri),
        None,
    );
});
