//! Gives the shared library a versioned SONAME on Linux (`libvoxkin.so.0`
//! for 0.x), so programs linked with `-lvoxkin` find it the way they find
//! any installed C library.

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux") {
        let major = std::env::var("CARGO_PKG_VERSION_MAJOR").unwrap_or_else(|_| "0".into());
        println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libvoxkin.so.{major}");
    }
}
