//! three.js loads what `m2dm motion gltf` writes as the motion: its `GLTFLoader` parses the GLB in headless
//! Chromium, an `AnimationMixer` plays the clip, and at every keyframe the world position of each joint node is the
//! joint of `joints.npy`, within 0.1 mm, for the t2m and the Mixamo rig (whose `mixamorig:` names three.js
//! turns into `mixamorig...`: a `:` is reserved in its property bindings).
//!
//! It needs chromium, chromedriver and npm's `three` (scripts/test.sh installs it into `$HOME/.cache/m2dm-npm`,
//! or set `M2DM_THREE` to a `node_modules/three` folder). Without them the test prints a `SKIPPED` line and
//! checks nothing; `M2DM_REQUIRE_BROWSER=1` (set by CI) makes that a failure.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::PathBuf;
use std::time::Duration;

use common::cli::{fixture, m2dm, s, stderr};
use common::webdriver::{self, Browser};
use m2dm_core::{Skeleton, npy};
use m2dm_motion_io::export::names::RigNames;
use serde_json::json;

/// Set to 1, a missing browser or three.js fails the test instead of skipping it.
const REQUIRE_ENV: &str = "M2DM_REQUIRE_BROWSER";

fn three_dir() -> PathBuf {
    std::env::var_os("M2DM_THREE").map_or_else(
        || PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/m2dm-npm/node_modules/three"),
        PathBuf::from,
    )
}

/// Serves `/` and `/motion.glb` from `site` and `/three/...` from `three` on a loopback port, for the rest of the
/// test process. Paths with `..` are refused.
fn serve(site: PathBuf, three: PathBuf) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let mut line = String::new();
            if reader.read_line(&mut line).is_err() {
                continue;
            }
            let path = line.split_whitespace().nth(1).unwrap_or("/").to_owned();
            let file = match path.as_str() {
                "/" => Some(site.join("index.html")),
                "/motion.glb" => Some(site.join("motion.glb")),
                p if p.starts_with("/three/") && !p.contains("..") => Some(three.join(&p["/three/".len()..])),
                _ => None,
            };
            let mut stream = stream;
            let body = file.and_then(|f| std::fs::read(&f).ok().map(|b| (f, b)));
            let head = match &body {
                Some((f, b)) => {
                    let kind = match f.extension().and_then(|e| e.to_str()) {
                        Some("html") => "text/html",
                        Some("js") => "text/javascript",
                        _ => "application/octet-stream",
                    };
                    format!(
                        "HTTP/1.1 200 OK\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                        b.len()
                    )
                }
                None => "HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n".to_owned(),
            };
            let _ = stream.write_all(head.as_bytes());
            if let Some((_, b)) = body {
                let _ = stream.write_all(&b);
            }
        }
    });
    url
}

/// The page: three.js from `/three/`, the GLB parsed, the clip played once, every joint's world position at every
/// keyframe into `window.result`.
const PAGE: &str = r#"<!doctype html>
<script type="importmap">{"imports": {"three": "/three/build/three.module.js", "three/addons/": "/three/examples/jsm/"}}</script>
<script type="module">
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
const names = NAMES;
try {
  const bytes = await (await fetch("/motion.glb")).arrayBuffer();
  new GLTFLoader().parse(bytes, "", (gltf) => {
    const clip = gltf.animations[0];
    const mixer = new THREE.AnimationMixer(gltf.scene);
    const action = mixer.clipAction(clip);
    action.setLoop(THREE.LoopOnce, 1);
    action.clampWhenFinished = true;
    action.play();
    const times = clip.tracks[0].times;
    // three.js renames nodes for its property bindings ("mixamorig:Hips" is "mixamorigHips"), tracks included.
    const nodes = names.map((n) => gltf.scene.getObjectByName(THREE.PropertyBinding.sanitizeNodeName(n)));
    const missing = names.filter((n, i) => !nodes[i]);
    const frames = [];
    for (const t of times) {
      mixer.setTime(t);
      gltf.scene.updateMatrixWorld(true);
      frames.push(nodes.map((o) => (o ? o.getWorldPosition(new THREE.Vector3()).toArray() : null)));
    }
    window.result = { clip: clip.name, tracks: clip.tracks.length, duration: clip.duration, missing, frames };
  }, (e) => { window.result = { error: String(e) }; });
} catch (e) {
  window.result = { error: String(e) };
}
</script>"#;

#[test]
fn threejs_plays_our_glb_as_the_motion() {
    let three = three_dir();
    if !webdriver::available() || !three.join("examples/jsm/loaders/GLTFLoader.js").is_file() {
        let why = format!(
            "SKIPPED: needs chromium, chromedriver and npm's three in {} (scripts/test.sh installs three; Debian: \
             apt-get install chromium chromium-driver)",
            three.display()
        );
        assert!(std::env::var(REQUIRE_ENV).as_deref() != Ok("1"), "{why}, and {REQUIRE_ENV}=1");
        let _ = writeln!(std::io::stderr(), "{why}");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let site = tmp.path().join("site");
    std::fs::create_dir_all(&site).unwrap();
    let url = serve(site.clone(), three);
    let browser = Browser::start(&tmp.path().join("profile"), tmp.path());
    let joints_file = fixture("012314_joints.npy");
    let joints = npy::read_joints(&joints_file, 22).unwrap();
    let want = joints.to_frames_f64();
    let skeleton = Skeleton::t2m();
    for (rig, name) in [(RigNames::T2m, "t2m"), (RigNames::Mixamo, "mixamo")] {
        let glb = site.join("motion.glb");
        let o = m2dm(&["motion", "gltf", "--joints", s(&joints_file), "--out", s(&glb), "--rig", name]);
        assert!(o.status.success(), "{}", stderr(&o));
        let names: Vec<String> = (0..skeleton.len()).map(|j| rig.joint(&skeleton, j)).collect();
        std::fs::write(site.join("index.html"), PAGE.replace("NAMES", &json!(names).to_string())).unwrap();
        browser.goto(&url);
        let started = std::time::Instant::now();
        let result = loop {
            let r = browser.script("return window.result || null;", json!([]));
            if !r.is_null() {
                break r;
            }
            assert!(started.elapsed() < Duration::from_secs(60), "three.js gave no result within 60 s");
            std::thread::sleep(Duration::from_millis(100));
        };
        assert!(result["error"].is_null(), "{name}: three.js failed: {}", result["error"]);
        assert_eq!(result["missing"], json!([]), "{name}: every joint is a node three.js finds by name");
        assert_eq!(result["clip"], "motion");
        let frames = result["frames"].as_array().unwrap();
        assert_eq!(frames.len(), want.len(), "{name}: one keyframe per frame");
        let mut worst = 0.0f64;
        for (k, pose) in frames.iter().enumerate() {
            for (j, p) in pose.as_array().unwrap().iter().enumerate() {
                let p: Vec<f64> = p.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
                let d = (0..3).map(|i| (p[i] - want[k][j][i]).powi(2)).sum::<f64>().sqrt();
                worst = worst.max(d);
            }
        }
        eprintln!("three.js, {name} rig: {} keyframes, every joint within {worst:.1e} m", frames.len());
        assert!(worst < 1e-4, "{name}: a joint is {worst} m from joints.npy");
    }
}
