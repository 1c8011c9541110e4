//! Real data for the integration tests: `../shared/data` when it is beside
//! the checkout, else the excerpts under `tests/data` (see its README), else
//! a skip that says so. With `VOXKIN_REQUIRE_SHARED=1` (CI) a missing
//! `../shared` file is a failure, not a skip.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// `../shared/data/<rel>`, when present.
pub fn shared(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel);
    if p.exists() {
        return Some(p);
    }
    if std::env::var_os("VOXKIN_REQUIRE_SHARED").is_some_and(|v| v == "1") {
        panic!(
            "{} is required (VOXKIN_REQUIRE_SHARED=1) but missing",
            p.display()
        );
    }
    None
}

/// `../shared/data/<rel>`, else the excerpt `tests/data/<rel>`, else `None`
/// after printing why the caller skips.
pub fn data(rel: &str) -> Option<PathBuf> {
    if let Some(p) = shared(rel) {
        return Some(p);
    }
    let excerpt = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(rel);
    if excerpt.exists() {
        return Some(excerpt);
    }
    eprintln!("skipped: {rel} is in neither ../shared/data nor tests/data");
    None
}

/// True when `path` is the full `../shared` file rather than an excerpt.
pub fn is_full(path: &Path) -> bool {
    !path.starts_with(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data"))
}

/// Every real motion: all of `../shared/data/motions`, else the excerpts.
pub fn motion_files() -> Vec<PathBuf> {
    let dir = match shared("motions") {
        Some(d) => d,
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/motions"),
    };
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "bvh"))
        .collect();
    v.sort();
    v
}
