//! `include/voxkin.h` must equal what the pinned cbindgen generates from
//! `src/ffi`. Run with `VOXKIN_BLESS_HEADER=1` to regenerate it.

use std::path::Path;

#[test]
fn committed_header_is_up_to_date() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut config = cbindgen::Config::from_file(root.join("cbindgen.toml")).unwrap();
    // Version macros from Cargo.toml.
    let v: Vec<&str> = env!("CARGO_PKG_VERSION").split('.').collect();
    config.after_includes = Some(format!(
        "\n#define VOXKIN_VERSION \"{}\"\n#define VOXKIN_VERSION_MAJOR {}\n#define VOXKIN_VERSION_MINOR {}\n#define VOXKIN_VERSION_PATCH {}\n",
        env!("CARGO_PKG_VERSION"),
        v[0],
        v[1],
        v[2].split('-').next().unwrap()
    ));
    let mut out = Vec::new();
    cbindgen::Builder::new()
        .with_crate(root)
        .with_config(config)
        .generate()
        .expect("cbindgen generates the header")
        .write(&mut out);
    let generated = String::from_utf8(out).unwrap();
    let path = root.join("include/voxkin.h");
    if std::env::var_os("VOXKIN_BLESS_HEADER").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(committed == generated, "include/voxkin.h is stale: regenerate with VOXKIN_BLESS_HEADER=1 cargo test --release --test header");
    assert!(generated.contains(&format!(
        "#define VOXKIN_VERSION \"{}\"",
        env!("CARGO_PKG_VERSION")
    )));
    assert!(
        !generated.contains("EXACT_LIMIT"),
        "only the C API is exported"
    );
    for f in [
        "voxkin_solver_solve",
        "voxkin_carver_carve",
        "voxkin_sequence_write_bvh",
        "voxkin_last_error",
        "VOXKIN_STATUS_PANIC",
    ] {
        assert!(generated.contains(f), "header lacks {f}");
    }
}
