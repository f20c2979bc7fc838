//! `m2dm serve` over loopback with the shipped model: the API does what README says, every bad request is a 4xx
//! with a one-line JSON error, downloads stay inside the store, a full queue answers 503 with Retry-After, the store
//! is bounded, and SIGINT/SIGTERM finish what is in flight and exit cleanly.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::time::{Duration, Instant};

use common::studio::{Server, agent, get, joints, post, post_json};
use serde_json::{Value, json};

const TIMEOUT: Duration = Duration::from_secs(120);

fn max_abs_diff(a: &[Vec<[f64; 3]>], b: &[Vec<[f64; 3]>]) -> f64 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs()))
        .fold(0.0, f64::max)
}

#[test]
fn the_api_generates_edits_composes_and_downloads() {
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::with_store(&[]);
    let store = &server.store;
    let http = agent(TIMEOUT);
    let url = |path: &str| format!("{}{path}", server.url);

    let health = get(&http, &url("api/health"));
    assert_eq!(health.status, 200);
    let health = health.json();
    assert_eq!(health["status"], "ok");
    assert_eq!(health["model"]["joints"], 22);
    assert_eq!(health["model"]["parents"][0], Value::Null);

    // Generate: the shape README gives, and the same motion for the same seed.
    let request = json!({"text": "a person walks forward", "length": 40, "seed": 3, "steps": 10});
    let first = post_json(&http, &url("api/generate"), &request);
    assert_eq!(first.status, 200, "{}", String::from_utf8_lossy(&first.body));
    assert!(first.content_type.starts_with("application/json"));
    let first = first.json();
    assert_eq!(first["frames"], 40);
    assert_eq!(first["fps"], 20.0);
    assert_eq!(first["tokens"].as_array().unwrap().len(), 10);
    let poses = joints(&first);
    assert_eq!((poses.len(), poses[0].len()), (40, 22));
    let id = first["id"].as_str().unwrap().to_owned();
    assert_eq!(id.len(), 32);
    let again = post_json(&http, &url("api/generate"), &request).json();
    assert_ne!(again["id"], first["id"], "every motion has its own id");
    assert_eq!(again["joints"], first["joints"], "a seed gives the same motion");
    // ... and the motion `m2dm generate` makes with that seed.
    let cli = tmp.path().join("cli");
    let o = common::cli::m2dm(&[
        "generate",
        "--text",
        "a person walks forward",
        "--length",
        "40",
        "--seed",
        "3",
        "--steps",
        "10",
        "--no-render",
        "--out",
        cli.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", common::cli::stderr(&o));
    let written = m2dm_core::npy::read_joints(&cli.join("joints.npy"), 22).unwrap();
    // JSON carries each f32 in its shortest form, which reads back as that f32.
    let api: Vec<f32> = poses.iter().flatten().flat_map(|p| p.map(|v| v as f32)).collect();
    let cli: Vec<f32> = written.positions.iter().flatten().copied().collect();
    assert!(api == cli, "the API's motion is the CLI's for the same request");
    let free = post_json(&http, &url("api/generate"), &json!({"text": "a person jumps", "steps": 5})).json();
    assert!(free["frames"].as_u64().unwrap().is_multiple_of(4) && free["frames"].as_u64().unwrap() > 0);

    // Edit: frames outside the span are the source's.
    let source = post_json(&http, &url("api/generate"), &json!({"text": "a person walks", "length": 80, "steps": 10}));
    let source = source.json();
    let edit = json!({"source": source["id"], "span": [32, 56], "text": "a person jumps", "seed": 1, "steps": 10});
    let edited = post_json(&http, &url("api/edit"), &edit);
    assert_eq!(edited.status, 200, "{}", String::from_utf8_lossy(&edited.body));
    let edited = edited.json();
    assert_eq!(edited["frames"], 80);
    assert_eq!(edited["span"], json!([32, 56]));
    assert_eq!(edited["source"], source["id"]);
    let (a, b) = (joints(&source), joints(&edited));
    assert!(max_abs_diff(&a[..32], &b[..32]) <= 1e-5, "frames before the span are kept");
    assert!(max_abs_diff(&a[56..], &b[56..]) <= 1e-4, "frames after the span are kept");
    assert!(max_abs_diff(&a[32..56], &b[32..56]) > 1e-3, "the span is regenerated");
    assert_eq!(edited["captions"], json!([[0, "a person walks"], [32, "a person jumps"], [56, "a person walks"]]));

    // Continue: the source's frames kept, up to a length longer than one prompt makes.
    let extend = json!({"source": source["id"], "length": 240, "text": "a person runs", "steps": 10});
    let extended = post_json(&http, &url("api/extend"), &extend);
    assert_eq!(extended.status, 200, "{}", String::from_utf8_lossy(&extended.body));
    let extended = extended.json();
    assert_eq!((extended["frames"].clone(), extended["kind"].clone()), (json!(240), json!("extend")));
    assert_eq!(extended["span"], json!([80, 240]));
    assert!(max_abs_diff(&a, &joints(&extended)[..80]) <= 1e-5, "the source's frames are kept");
    assert_eq!(extended["captions"], json!([[0, "a person walks"], [80, "a person runs"]]));

    // Compose: one motion with its timeline.
    let compose = json!({"segments": [{"text": "a person walks", "length": "3s"}, {"text": "a person jumps", "length": 40}],
                         "steps": 10});
    let composed = post_json(&http, &url("api/compose"), &compose);
    assert_eq!(composed.status, 200, "{}", String::from_utf8_lossy(&composed.body));
    let composed = composed.json();
    assert_eq!(composed["frames"], 100);
    assert_eq!(
        composed["segments"],
        json!([{"text": "a person walks", "start": 0, "end": 60}, {"text": "a person jumps", "start": 60, "end": 100}])
    );
    assert_eq!(joints(&composed).len(), 100);

    // Downloads: each file is what it says.
    let file = |name: &str| get(&http, &url(&format!("api/motions/{id}/{name}")));
    let bvh = file("motion.bvh");
    assert_eq!(bvh.status, 200);
    let parsed = bvh_anim::from_bytes(&bvh.body[..]).expect("the BVH parses");
    assert_eq!(parsed.frames().count(), 40);
    let names: Vec<String> = parsed.joints().map(|j| j.data().name().to_string()).collect();
    assert!(names.len() >= 22 && names[0] == "Pelvis", "{names:?}");
    let glb = file("motion.glb");
    assert_eq!((glb.status, &glb.body[..4]), (200, &b"glTF"[..]));
    assert_eq!(glb.content_type, "model/gltf-binary");
    let gif = file("motion.gif");
    assert_eq!((gif.status, &gif.body[..6]), (200, &b"GIF89a"[..]));
    let features = file("features.npy");
    let path = tmp.path().join("features.npy");
    std::fs::write(&path, &features.body).unwrap();
    assert_eq!(m2dm_core::npy::read_features(&path, 263).unwrap().frames(), 40);
    let joints_npy = file("joints.npy");
    assert_eq!(&joints_npy.body[..6], b"\x93NUMPY");
    assert!(store.join(&id).join("motion.bvh").is_file(), "an export is kept once made");

    let health = get(&http, &url("api/health")).json();
    assert_eq!(health["motions"], 7);
    assert!(health["motions_made"].as_u64().unwrap() >= 7);
}

#[test]
fn bad_requests_are_4xx_with_a_one_line_json_error_and_downloads_stay_in_the_store() {
    let server = Server::with_store(&[]);
    let http = agent(TIMEOUT);
    let url = |path: &str| format!("{}{path}", server.url);
    let made = post_json(&http, &url("api/generate"), &json!({"text": "a person walks", "length": 40, "steps": 2}));
    assert_eq!(made.status, 200);
    let id = made.json()["id"].as_str().unwrap().to_owned();
    // A file beside the store that no download may reach.
    std::fs::write(server.store.parent().unwrap().join("secret.txt"), b"secret").unwrap();

    let long = "a".repeat(1001);
    let big = vec![b' '; 70_000];
    let posts: Vec<(&str, Vec<u8>, u16, &str)> = vec![
        ("api/generate", b"".to_vec(), 400, "not a valid request"),
        ("api/generate", b"{\"text\": ".to_vec(), 400, "not a valid request"),
        ("api/generate", b"not json".to_vec(), 400, "not a valid request"),
        ("api/generate", br#"["a person walks"]"#.to_vec(), 400, "not a valid request"),
        ("api/generate", br#"{"text": 7}"#.to_vec(), 400, "not a valid request"),
        ("api/generate", br#"{"text": "a", "seed": -1}"#.to_vec(), 400, "not a valid request"),
        ("api/generate", br#"{"text": "a", "lenght": 40}"#.to_vec(), 400, "unknown field"),
        ("api/generate", br#"{"text": ""}"#.to_vec(), 400, "text is empty"),
        ("api/generate", format!(r#"{{"text": "{long}"}}"#).into_bytes(), 400, "1001 characters"),
        ("api/generate", br#"{"text": "a", "length": 42}"#.to_vec(), 400, "length is 42 frames"),
        ("api/generate", br#"{"text": "a", "length": 100000000000}"#.to_vec(), 400, "length is"),
        ("api/generate", br#"{"text": "a", "steps": 0}"#.to_vec(), 400, "steps is 0"),
        ("api/generate", br#"{"text": "a", "steps": 1000000}"#.to_vec(), 400, "steps is"),
        ("api/generate", br#"{"text": "a", "guidance": 1e30}"#.to_vec(), 400, "guidance"),
        ("api/generate", big, 413, "over 65536 bytes"),
        (
            "api/edit",
            br#"{"source": "../../etc/passwd", "span": [0, 4], "text": "a"}"#.to_vec(),
            400,
            "not a motion id",
        ),
        (
            "api/edit",
            br#"{"source": "0123456789abcdef0123456789abcdef", "span": [0, 4], "text": "a"}"#.to_vec(),
            404,
            "no motion",
        ),
        ("api/compose", br#"{"segments": []}"#.to_vec(), 400, "segments is empty"),
        ("api/compose", br#"{"segments": [{"text": "a", "length": "4m"}]}"#.to_vec(), 400, "unknown unit"),
        ("api/compose", br#"{"segments": [{"text": "a", "length": 0}]}"#.to_vec(), 400, "segments[0].length"),
        ("api/health", b"{}".to_vec(), 405, "method"),
    ];
    let edit = |span: &str| format!(r#"{{"source": "{id}", "span": {span}, "text": "a person jumps", "steps": 2}}"#);
    let mut posts = posts;
    posts.push(("api/edit", edit("[0, 40]").into_bytes(), 400, "covers the whole source"));
    posts.push(("api/edit", edit("[20, 80]").into_bytes(), 400, "ends past the source"));
    posts.push(("api/edit", edit("[8, 8]").into_bytes(), 400, "is empty"));
    posts.push(("api/edit", edit("[2, 8]").into_bytes(), 400, "multiples"));
    let extend = |length: usize| format!(r#"{{"source": "{id}", "length": {length}, "text": "a person runs"}}"#);
    posts.push(("api/extend", extend(40).into_bytes(), 400, "cannot continue a prefix of 40 frames to 40"));
    posts.push(("api/extend", extend(42).into_bytes(), 400, "length is 42 frames"));
    posts.push(("api/extend", extend(1204).into_bytes(), 400, "length is 1204 frames"));
    for (path, body, status, says) in posts {
        let answer = post(&http, &url(path), &body);
        let shown = String::from_utf8_lossy(&answer.body[..answer.body.len().min(300)]).into_owned();
        assert_eq!(
            answer.status,
            status,
            "POST {path} {}: {shown}",
            String::from_utf8_lossy(&body[..body.len().min(80)])
        );
        let error = answer.json()["error"].as_str().unwrap_or_else(|| panic!("no error string: {shown}")).to_owned();
        assert!(error.contains(says), "POST {path}: {error:?} does not say {says:?}");
        assert!(!error.contains('\n'), "one line: {error:?}");
        assert!(answer.content_type.starts_with("application/json"), "{}", answer.content_type);
    }

    let gets = [
        "api/motions/../../etc/passwd",
        "api/motions/..%2F..%2Fetc%2Fpasswd/motion.bvh",
        "api/motions/%2e%2e/%2e%2e/secret.txt",
        "api/motions/%2e%2e%2f%2e%2e%2fsecret.txt/motion.bvh",
        "api/motions/0123456789ABCDEF0123456789ABCDEF/motion.bvh",
        "api/motions/0123456789abcdef0123456789abcdef/motion.bvh",
        "api/nothing",
        "secret.txt",
        "../secret.txt",
        "%2e%2e/secret.txt",
    ];
    let mut gets: Vec<String> = gets.iter().map(|s| (*s).to_owned()).collect();
    for file in [
        "params.json",
        "..%2fparams.json",
        "..%2F..%2Fsecret.txt",
        "%2e%2e%2f%2e%2e%2fsecret.txt",
        "..%5c..%5csecret.txt",
        ".",
        "%2e",
        "motion.bvh%00",
    ] {
        gets.push(format!("api/motions/{id}/{file}"));
    }
    gets.push(format!("api/motions/{id}/../../secret.txt"));
    gets.push(format!("api/motions/{id}"));
    for path in &gets {
        let answer = get(&http, &url(path));
        assert!((400..500).contains(&answer.status), "GET {path}: {}", answer.status);
        assert!(!answer.body.windows(6).any(|w| w == b"secret"), "GET {path} reached the file outside the store");
        let body = answer.json();
        assert!(body["error"].is_string(), "GET {path}: {body}");
    }
    assert!(server.stderr_lines().iter().all(|l| !l.contains("panicked")), "no request panicked");
    assert_eq!(get(&http, &url("api/health")).status, 200, "the server is still up");
}

#[test]
fn a_full_queue_answers_503_with_retry_after_and_never_hangs() {
    let server = Server::with_store(&["--queue", "1", "--max-batch", "1"]);
    let url = format!("{}api/generate", server.url);
    let started = Instant::now();
    let answers: Vec<(u16, Option<String>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..6)
            .map(|i| {
                let url = url.clone();
                scope.spawn(move || {
                    let http = agent(TIMEOUT);
                    let body = json!({"text": "a person walks", "length": 80, "steps": 60, "seed": i});
                    let a = post_json(&http, &url, &body);
                    (a.status, a.retry_after)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(started.elapsed() < TIMEOUT, "every request is answered");
    let busy: Vec<_> = answers.iter().filter(|(s, _)| *s == 503).collect();
    let done = answers.iter().filter(|(s, _)| *s == 200).count();
    assert!(!busy.is_empty(), "six at once overflow a queue of one: {answers:?}");
    assert!(done >= 1, "{answers:?}");
    assert_eq!(busy.len() + done, answers.len(), "only 200 or 503: {answers:?}");
    for (_, retry) in busy {
        let seconds: u32 = retry.as_deref().expect("503 has Retry-After").parse().unwrap();
        assert!(seconds >= 1);
    }
}

#[test]
fn the_store_keeps_the_newest_motions_and_a_folder_of_the_users_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let store = tmp.path().join("store");
    let server = Server::start(&["--store", store.to_str().unwrap(), "--max-motions", "3"]);
    let http = agent(TIMEOUT);
    let mut ids = Vec::new();
    for seed in 0..5 {
        let body = json!({"text": "a person walks", "length": 20, "steps": 2, "seed": seed});
        ids.push(
            post_json(&http, &format!("{}api/generate", server.url), &body).json()["id"].as_str().unwrap().to_owned(),
        );
    }
    let folders = std::fs::read_dir(&store).unwrap().flatten().filter(|e| e.path().is_dir()).count();
    assert_eq!(folders, 3, "at most --max-motions folders");
    let old = get(&http, &format!("{}api/motions/{}/motion.bvh", server.url, ids[0]));
    assert_eq!(old.status, 404);
    assert!(old.json()["error"].as_str().unwrap().contains("removed to make room"));
    assert_eq!(get(&http, &format!("{}api/motions/{}/motion.bvh", server.url, ids[4])).status, 200);
    drop(server);

    // A later server takes the store up again.
    let server = Server::start(&["--store", store.to_str().unwrap(), "--max-motions", "3"]);
    assert_eq!(get(&http, &format!("{}api/motions/{}/joints.npy", server.url, ids[4])).status, 200);
    drop(server);

    let theirs = tmp.path().join("theirs");
    std::fs::create_dir_all(&theirs).unwrap();
    std::fs::write(theirs.join("notes.txt"), b"mine").unwrap();
    let o = common::cli::m2dm(&["serve", "--port", "0", "--store", theirs.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(common::cli::stderr(&o).contains("did not write"), "{}", common::cli::stderr(&o));
    assert_eq!(std::fs::read(theirs.join("notes.txt")).unwrap(), b"mine");
}

fn wait_exit(server: &mut Server, within: Duration) -> std::process::ExitStatus {
    let started = Instant::now();
    loop {
        if let Some(status) = server.child.try_wait().unwrap() {
            return status;
        }
        assert!(started.elapsed() < within, "the server did not exit within {within:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sigint_and_sigterm_finish_the_requests_in_flight_and_exit_cleanly() {
    for signal in ["INT", "TERM"] {
        let mut server = Server::start(&[]);
        let http = agent(TIMEOUT);
        let url = format!("{}api/generate", server.url);
        let in_flight = std::thread::spawn(move || {
            post_json(&http, &url, &json!({"text": "a person walks", "length": 120, "steps": 100})).status
        });
        // Wait until the request is with the model.
        let started = Instant::now();
        let health = format!("{}api/health", server.url);
        while get(&agent(TIMEOUT), &health).json()["queue"]["waiting"] == 0 {
            assert!(started.elapsed() < Duration::from_secs(30), "the request never arrived");
            std::thread::sleep(Duration::from_millis(10));
        }
        server.signal(signal);
        assert_eq!(in_flight.join().unwrap(), 200, "SIG{signal}: the request in flight is answered");
        let status = wait_exit(&mut server, Duration::from_secs(60));
        assert!(status.success(), "SIG{signal}: exit {status:?}");
        let lines = server.stderr_lines();
        assert!(lines.iter().any(|l| l.contains("stopped cleanly")), "{lines:?}");
        let store = lines.iter().find_map(|l| l.split("motions in ").nth(1)).expect("the store is named");
        assert!(!std::path::Path::new(store.trim()).exists(), "the server's own store is removed: {store}");
    }
}

#[test]
fn a_host_other_than_loopback_is_warned_about() {
    let server = Server::with_store(&["--host", "0.0.0.0"]);
    let started = Instant::now();
    let mut lines = Vec::new();
    while !lines.iter().any(|l: &String| l.contains("no authentication")) {
        assert!(started.elapsed() < Duration::from_secs(10), "no warning: {lines:?}");
        lines.extend(server.stderr_lines());
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(server.url.starts_with("http://0.0.0.0:"), "{}", server.url);
}

#[test]
fn a_token_guards_the_api_and_not_the_page() {
    let server = Server::with_store(&["--token", "s3cret-Token"]);
    let http = agent(TIMEOUT);
    let url = |path: &str| format!("{}{path}", server.url);
    assert_eq!(get(&http, &url("")).status, 200, "the page is public");
    let denied = get(&http, &url("api/health"));
    assert_eq!(denied.status, 401);
    assert!(denied.json()["error"].as_str().unwrap().contains("token"));
    let body = json!({"text": "a person walks", "length": 20, "steps": 2}).to_string();
    let with = |token: &str| {
        let r = http.post(url("api/generate")).header("authorization", format!("Bearer {token}")).send(body.as_bytes());
        r.unwrap().status().as_u16()
    };
    assert_eq!(with("wrong-Token"), 401);
    assert_eq!(with("s3cret-Toke"), 401, "a prefix is not the token");
    assert_eq!(post(&http, &url("api/generate"), body.as_bytes()).status, 401);
    let mut made =
        http.post(url("api/generate")).header("authorization", "Bearer s3cret-Token").send(body.as_bytes()).unwrap();
    assert_eq!(made.status().as_u16(), 200);
    let made: Value = serde_json::from_str(&made.body_mut().read_to_string().unwrap()).unwrap();
    let id = made["id"].as_str().unwrap();
    let file = format!("api/motions/{id}/motion.bvh");
    assert_eq!(get(&http, &url(&file)).status, 401);
    assert_eq!(get(&http, &url(&format!("{file}?token=s3cret-Token"))).status, 200, "download links carry it");
    assert!(server.stderr_lines().iter().any(|l| l.contains("#token=TOKEN")));
}
