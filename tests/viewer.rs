//! `voxkin view`: the page plays a real BVH in headless Chromium with no
//! network and no script error, shows the BVH's frame count, and draws
//! different pictures at different frames.
//!
//! Needs Chromium (`chromium`, `chromium-browser`, `google-chrome` or
//! `VOXKIN_CHROMIUM`); without one the tests skip, saying so, unless
//! `VOXKIN_REQUIRE_BROWSER=1` (CI), where that is a failure.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn chromium() -> Option<PathBuf> {
    let mut names: Vec<PathBuf> = std::env::var_os("VOXKIN_CHROMIUM")
        .map(PathBuf::from)
        .into_iter()
        .collect();
    names.extend(
        [
            "chromium",
            "chromium-browser",
            "google-chrome",
            "chromium-headless-shell",
        ]
        .map(PathBuf::from),
    );
    let found = names.into_iter().find(|n| {
        Command::new(n)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success())
    });
    if found.is_none() {
        if std::env::var_os("VOXKIN_REQUIRE_BROWSER").is_some_and(|v| v == "1") {
            panic!("no Chromium found, and VOXKIN_REQUIRE_BROWSER=1");
        }
        println!("skipped: no Chromium (set VOXKIN_CHROMIUM to one)");
    }
    found
}

/// Runs headless Chromium on `page` (with `#frame=N`) and returns its
/// stdout and stderr.
fn headless(browser: &Path, page: &Path, frame: usize, extra: &[&str]) -> (String, String) {
    let profile = tempfile::tempdir().unwrap();
    let url = format!("file://{}#frame={frame}", page.display());
    let out = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
            "--virtual-time-budget=2000",
            "--window-size=800,600",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .args(extra)
        .arg(url)
        .output()
        .unwrap();
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_viewer_plays_a_real_motion_in_headless_chromium() {
    let Some(browser) = chromium() else { return };
    let Some(bvh_path) = common::data("motions/cmu_02_01_walk.bvh") else {
        return;
    };
    let bvh = voxkin::bvh::Bvh::read(&bvh_path).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let page = dir.path().join("walk.html");
    let run = Command::new(env!("CARGO_BIN_EXE_voxkin"))
        .arg("view")
        .arg(&bvh_path)
        .args(["--no-open", "--out"])
        .arg(&page)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(
        !html.contains("src=\"http") && !html.contains("href=\"http"),
        "the page loads nothing from the network"
    );

    let (dom, log) = headless(&browser, &page, 0, &["--dump-dom"]);
    assert!(
        dom.contains(&format!("data-frames=\"{}\"", bvh.frame_count)),
        "the page reports the BVH's {} frames: {}",
        bvh.frame_count,
        &dom[..dom.len().min(400)]
    );
    assert!(
        dom.contains("data-ready=\"yes\""),
        "the script ran to its end"
    );
    assert!(
        dom.contains(&format!("id=\"frames\">{}<", bvh.frame_count)),
        "the frame count is shown"
    );
    assert!(
        dom.contains("<pre id=\"errors\"></pre>"),
        "no script error shown"
    );
    let console_errors: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("CONSOLE") || l.contains("Uncaught"))
        .collect();
    assert!(console_errors.is_empty(), "console: {console_errors:?}");

    let shot = |frame: usize| {
        let png = dir.path().join(format!("shot{frame}.png"));
        headless(
            &browser,
            &page,
            frame,
            &[&format!("--screenshot={}", png.display())],
        );
        image::open(&png).unwrap().to_rgb8()
    };
    let a = shot(0);
    let b = shot(bvh.frame_count / 2);
    assert_eq!(a.dimensions(), (800, 600));
    let differing = a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count();
    assert!(
        differing > 200,
        "frames 0 and {} look the same ({differing} pixels differ)",
        bvh.frame_count / 2
    );
}

#[test]
fn view_refuses_what_it_cannot_play() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.bvh");
    std::fs::write(&bad, "HIERARCHY\nROOT a {\n").unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_voxkin"))
        .arg("view")
        .arg(&bad)
        .arg("--no-open")
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("bad.bvh"), "{err}");
    assert!(
        !dir.path().join("bad.html").exists(),
        "no page for a bad file"
    );
}
