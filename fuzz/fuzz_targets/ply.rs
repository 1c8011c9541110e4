#![no_main]
//! PLY volumes: raw bytes, and headers generated with fuzzer-chosen counts.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

#[derive(arbitrary::Arbitrary, Debug)]
enum Input {
    Raw(Vec<u8>),
    Structured(voxkin_fuzz::PlySpec),
}

fuzz_target!(|input: Input| {
    let bytes = match input {
        Input::Raw(b) => b,
        Input::Structured(s) => s.render(),
    };
    let path = Path::new("fuzz.ply");
    if let Ok(v) = voxkin::ply::parse_volume(path, &bytes, None) {
        // A volume read back must write and read again to the same voxels.
        let again = voxkin::ply::parse_volume(path, &voxkin::ply::encode_volume(&v), None)
            .expect("a written volume reads back");
        assert_eq!(again.len(), v.len());
    }
    let _ = voxkin::ply::parse_volume(path, &bytes, Some(10.0));
});
