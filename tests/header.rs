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

/// The header's `_set_option` docs name every key of the handle's option
/// table (the table is what the function parses; the docs must not lag).
#[test]
fn set_option_docs_name_every_key_of_their_table() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let header = std::fs::read_to_string(root.join("include/voxkin.h")).unwrap();
    for (table, function) in [
        ("solver", "voxkin_solver_set_option("),
        ("sequence", "voxkin_sequence_set_option("),
        ("carver", "voxkin_carver_set_option("),
        ("tracker", "voxkin_tracker_set_option("),
    ] {
        let at = header
            .find(function)
            .unwrap_or_else(|| panic!("{function}"));
        // The doc comment: the lines before the declaration, up to the
        // previous blank line.
        let before = &header[..at];
        let start = before.trim_end().rfind("\n\n").unwrap_or(0);
        let doc = &before[start..];
        for o in voxkin::options::describe_table(table).unwrap() {
            assert!(
                doc.contains(&format!("\"{}\"", o.key)),
                "{function} docs do not name \"{}\":\n{doc}",
                o.key
            );
        }
    }
}
