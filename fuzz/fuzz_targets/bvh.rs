#![no_main]
//! BVH motion files: raw text, and hierarchies generated with fuzzer-chosen
//! channel and frame counts.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

#[derive(arbitrary::Arbitrary, Debug)]
enum Input {
    Raw(Vec<u8>),
    Structured(voxkin_fuzz::BvhSpec),
}

fuzz_target!(|input: Input| {
    let text = match input {
        Input::Raw(b) => String::from_utf8_lossy(&b).into_owned(),
        Input::Structured(s) => s.render(),
    };
    let path = Path::new("fuzz.bvh");
    if let Ok(b) = voxkin::bvh::Bvh::parse(path, &text) {
        for f in 0..b.frame_count.min(4) {
            let _ = b.world_positions(f);
        }
        let again = voxkin::bvh::Bvh::parse(path, &b.to_text()).expect("a written BVH reads back");
        assert_eq!(again.joints.len(), b.joints.len());
        assert_eq!(again.frame_count, b.frame_count);
    }
});
