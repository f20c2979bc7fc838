//! m2dm studio in a real browser (Debian's Chromium, headless, driven by chromedriver over WebDriver): open the
//! page, type a prompt, Generate, see the skeleton play on the canvas, compose two prompts, edit a span, continue
//! the motion, and download a BVH that parses.
//!
//! Without chromium and chromedriver the test prints a `SKIPPED` line and checks nothing;
//! `M2DM_REQUIRE_BROWSER=1` (set by CI, which installs them) makes that a failure. `M2DM_SCREENSHOT=FILE` saves a
//! screenshot of the page with a motion playing (README's).

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::io::Write as _;
use std::time::{Duration, Instant};

use common::studio::Server;
use common::webdriver::{self, Browser};
use serde_json::{Value, json};

/// Set to 1, a missing browser fails the test instead of skipping it.
const REQUIRE_ENV: &str = "M2DM_REQUIRE_BROWSER";

const WAIT: Duration = Duration::from_secs(90);

/// Pixels of the canvas that are not its background, and a hash of them all.
const CANVAS_PIXELS: &str = r#"
    const canvas = document.getElementById("viewer");
    const data = canvas.getContext("2d").getImageData(0, 0, canvas.width, canvas.height).data;
    let drawn = 0, bright = 0, hash = 0;
    for (let i = 0; i < data.length; i += 4) {
        const [r, g, b] = [data[i], data[i + 1], data[i + 2]];
        if (Math.abs(r - 0x1e) + Math.abs(g - 0x1e) + Math.abs(b - 0x24) > 24) drawn++;
        if (r + g + b > 600) bright++;
        hash = (hash * 31 + r * 7 + g * 3 + b) % 1000000007;
    }
    return { drawn, bright, hash, frame: window.studio.frame, renders: window.studio.renders };
"#;

fn studio(browser: &Browser, what: &str) -> Value {
    browser.script(&format!("return window.studio.{what};"), json!([]))
}

/// Clicks `#button` and waits for a motion other than the one shown (`what` names it in a failure).
fn click_for_new_motion(browser: &Browser, button: &str, what: &str) {
    let before = studio(browser, "motion.id");
    browser.click(button);
    browser.wait_for(&format!("return window.studio.motion.id !== {before} && !window.studio.busy;"), WAIT, what);
}

#[test]
fn a_person_generates_watches_composes_edits_and_downloads_in_chromium() {
    if !webdriver::available() {
        let why = "SKIPPED: chromium and chromedriver were not found (Debian: apt-get install chromium \
                   chromium-driver; .ci/run does)";
        assert!(std::env::var(REQUIRE_ENV).as_deref() != Ok("1"), "{why}, and {REQUIRE_ENV}=1");
        let _ = writeln!(std::io::stderr(), "{why}");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let store = tmp.path().join("store");
    let downloads = tmp.path().join("downloads");
    std::fs::create_dir_all(&downloads).unwrap();
    let server = Server::start(&["--store", store.to_str().unwrap()]);
    let browser = Browser::start(&tmp.path().join("profile"), &downloads);
    browser.goto(&server.url);
    browser.wait_for("return window.studio && window.studio.info !== null;", WAIT, "the page reads /api/health");

    // Generate: a prompt, a fixed length, few steps.
    browser.type_into("prompt", "a person walks forward and waves");
    browser.click("free-length");
    browser.type_into("length", "3");
    browser.type_into("steps", "10");
    browser.click("generate");
    browser.wait_for("return window.studio.motion !== null && !window.studio.busy;", WAIT, "a motion arrives");
    assert_eq!(studio(&browser, "motion.frames"), 60);
    assert_eq!(studio(&browser, "motion.text"), "a person walks forward and waves");
    assert_eq!(studio(&browser, "playing"), true);

    // The viewer plays: the skeleton is drawn, and the picture changes as the frames go by.
    browser.wait_for("return window.studio.renders > 5;", WAIT, "the viewer draws");
    let first = browser.script(CANVAS_PIXELS, json!([]));
    let started = Instant::now();
    let later = loop {
        std::thread::sleep(Duration::from_millis(300));
        let now = browser.script(CANVAS_PIXELS, json!([]));
        if now["hash"] != first["hash"] || started.elapsed() > Duration::from_secs(10) {
            break now;
        }
    };
    assert!(first["drawn"].as_u64().unwrap() > 2000, "floor, path and skeleton are drawn: {first}");
    assert!(first["bright"].as_u64().unwrap() > 30, "the joints (white) are drawn: {first}");
    assert_ne!(first["hash"], later["hash"], "the picture changes between frames: {first} {later}");
    assert_ne!(first["frame"], later["frame"], "the frames advance");
    if let Ok(path) = std::env::var("M2DM_SCREENSHOT") {
        std::fs::write(&path, browser.screenshot()).unwrap();
        let _ = writeln!(std::io::stderr(), "screenshot written to {path}");
    }

    // Pause and scrub.
    browser.click("play");
    assert_eq!(studio(&browser, "playing"), false);
    let paused = studio(&browser, "frame");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(studio(&browser, "frame"), paused, "paused, the frame stays");
    browser.script(
        "const s = document.getElementById('scrub'); s.value = 30; s.dispatchEvent(new Event('input')); return 0;",
        json!([]),
    );
    assert_eq!(studio(&browser, "frame"), 30);

    // Compose the two prompts the timeline starts with (3 s and 2 s).
    click_for_new_motion(&browser, "compose", "a composed motion arrives");
    assert_eq!(studio(&browser, "motion.kind"), "compose");
    assert_eq!(studio(&browser, "motion.frames"), 100);
    let segments = studio(&browser, "motion.segments");
    assert_eq!(segments.as_array().unwrap().len(), 2, "{segments}");
    let bar = browser.script("return document.getElementById('timeline-bar').children.length;", json!([]));
    assert_eq!(bar, 2, "the timeline bar shows both prompts");

    // Edit a span of it: 1 s to 2 s.
    let composed = studio(&browser, "motion.id");
    browser.type_into("span-start", "1");
    browser.type_into("span-end", "2");
    browser.type_into("edit-prompt", "a person jumps high");
    click_for_new_motion(&browser, "edit", "an edited motion arrives");
    assert_eq!(studio(&browser, "motion.kind"), "edit");
    assert_eq!(studio(&browser, "motion.source"), composed);
    assert_eq!(studio(&browser, "motion.span"), json!([20, 40]));

    // Continue the edited motion to 7 s.
    browser.type_into("extend-to", "7");
    browser.type_into("extend-prompt", "a person runs forward");
    click_for_new_motion(&browser, "extend", "a continued motion arrives");
    assert_eq!(studio(&browser, "motion.kind"), "extend");
    assert_eq!(studio(&browser, "motion.frames"), 140);

    // Download the BVH by its link, as a person clicks it.
    browser.click("download-motion-bvh");
    let started = Instant::now();
    let file = loop {
        let done: Vec<_> = std::fs::read_dir(&downloads)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "bvh"))
            .collect();
        if let Some(file) = done.first() {
            break file.clone();
        }
        assert!(started.elapsed() < WAIT, "the BVH download did not arrive");
        std::thread::sleep(Duration::from_millis(100));
    };
    let bvh = bvh_anim::from_bytes(std::fs::read(&file).unwrap()).expect("the downloaded BVH parses");
    assert_eq!(bvh.frames().count(), 140);
    let name = file.file_name().unwrap().to_string_lossy().into_owned();
    assert!(name.starts_with("m2dm-") && name.ends_with("motion.bvh"), "{name}");
    assert!(studio(&browser, "lastError").is_null());

    // A server with a token: the page opened as /#token=... sends it, and its download links carry it.
    let guarded = Server::start(&["--store", tmp.path().join("guarded").to_str().unwrap(), "--token", "t0ken"]);
    browser.goto(&format!("{}#token=t0ken", guarded.url));
    browser.wait_for("return window.studio && window.studio.info !== null;", WAIT, "the page reads /api/health");
    browser.type_into("steps", "2");
    browser.click("generate");
    browser.wait_for("return window.studio.motion !== null && !window.studio.busy;", WAIT, "a motion arrives");
    let href = browser.script("return document.getElementById('download-motion-bvh').href;", json!([]));
    assert!(href.as_str().unwrap().ends_with("motion.bvh?token=t0ken"), "{href}");
    let hash = browser.script("return location.hash;", json!([]));
    assert_eq!(hash, "", "the token leaves the address bar");
}
