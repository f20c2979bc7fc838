//! `m2dm serve` as a child process on loopback, and an HTTP client for it.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use serde_json::Value;

/// A running `m2dm serve`, killed when dropped.
pub struct Server {
    /// The process.
    pub child: Child,
    /// The `--store` of [`Server::with_store`], in a temporary folder of its own (removed when dropped).
    pub store: PathBuf,
    _tmp: Option<tempfile::TempDir>,
    /// `http://127.0.0.1:PORT/`.
    pub url: String,
    /// What the server wrote on stderr, line by line, as it comes.
    pub stderr: mpsc::Receiver<String>,
}

impl Server {
    /// Starts `m2dm serve --port 0` with `args` and waits (at most 60 s) for the URL it prints.
    pub fn start(args: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_m2dm"))
            .args(["serve", "--port", "0"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("m2dm serve starts");
        let (lines, stderr) = mpsc::channel();
        let err = BufReader::new(child.stderr.take().expect("stderr"));
        std::thread::spawn(move || {
            for line in err.lines().map_while(Result::ok) {
                eprintln!("[serve] {line}");
                if lines.send(line).is_err() {
                    break;
                }
            }
        });
        let (url_tx, url_rx) = mpsc::channel();
        let out = BufReader::new(child.stdout.take().expect("stdout"));
        std::thread::spawn(move || {
            for line in out.lines().map_while(Result::ok) {
                if let Some(url) = line.strip_prefix("m2dm studio: ") {
                    let _ = url_tx.send(url.trim().to_owned());
                }
            }
        });
        let url = url_rx.recv_timeout(Duration::from_secs(60)).expect("m2dm serve prints its URL within 60 s");
        Server { child, url, stderr, store: PathBuf::new(), _tmp: None }
    }

    /// [`start`](Self::start) with `--store` a new folder `store` in a temporary folder of the server's own.
    pub fn with_store(args: &[&str]) -> Server {
        let tmp = tempfile::tempdir().expect("a temporary folder");
        let store = tmp.path().join("store");
        let mut all = vec!["--store", store.to_str().expect("a UTF-8 path")];
        all.extend_from_slice(args);
        let mut server = Server::start(&all);
        server.store = store;
        server._tmp = Some(tmp);
        server
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The stderr lines so far.
    pub fn stderr_lines(&self) -> Vec<String> {
        self.stderr.try_iter().collect()
    }

    /// Sends `signal` (`"INT"`, `"TERM"`) to the server.
    pub fn signal(&self, signal: &str) {
        let ok =
            Command::new("kill").args([&format!("-{signal}"), &self.pid().to_string()]).status().expect("kill runs");
        assert!(ok.success(), "kill -{signal}");
    }

    /// The resident memory of the server now, bytes.
    pub fn rss_bytes(&self) -> u64 {
        rss_bytes(self.pid())
    }

    /// The peak resident memory of the server so far, bytes (`VmHWM`).
    pub fn peak_rss_bytes(&self) -> u64 {
        proc_status_bytes(self.pid(), "VmHWM")
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The resident memory of process `pid` now, bytes (`VmRSS`).
pub fn rss_bytes(pid: u32) -> u64 {
    proc_status_bytes(pid, "VmRSS")
}

/// A `kB` field of `/proc/PID/status`, bytes (0 when it cannot be read).
fn proc_status_bytes(pid: u32, field: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// An HTTP client that returns 4xx and 5xx answers instead of failing on them, with a bound on every request.
pub fn agent(timeout: Duration) -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).timeout_global(Some(timeout)).build().into()
}

/// An answer: status, headers we look at, body.
#[derive(Debug)]
pub struct Answer {
    /// HTTP status.
    pub status: u16,
    /// `Content-Type`.
    pub content_type: String,
    /// `Retry-After`.
    pub retry_after: Option<String>,
    /// The body.
    pub body: Vec<u8>,
}

impl Answer {
    /// The body as JSON.
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("{e}: not JSON: {}", String::from_utf8_lossy(&self.body)))
    }
}

fn answer(response: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> Answer {
    let mut response = response.expect("the server answers");
    let header = |name: &str| response.headers().get(name).and_then(|v| v.to_str().ok()).map(str::to_owned);
    let content_type = header("content-type").unwrap_or_default();
    let retry_after = header("retry-after");
    let status = response.status().as_u16();
    let body = response.body_mut().with_config().limit(64 << 20).read_to_vec().expect("the body");
    Answer { status, content_type, retry_after, body }
}

/// `POST url` with a raw body.
pub fn post(agent: &ureq::Agent, url: &str, body: &[u8]) -> Answer {
    answer(agent.post(url).header("content-type", "application/json").send(body))
}

/// `POST url` with JSON.
pub fn post_json(agent: &ureq::Agent, url: &str, body: &Value) -> Answer {
    post(agent, url, body.to_string().as_bytes())
}

/// `GET url`.
pub fn get(agent: &ureq::Agent, url: &str) -> Answer {
    answer(agent.get(url).call())
}

/// The joints of a motion answer, `frames × joints × 3`.
pub fn joints(motion: &Value) -> Vec<Vec<[f64; 3]>> {
    motion["joints"]
        .as_array()
        .expect("joints")
        .iter()
        .map(|pose| {
            pose.as_array()
                .expect("a pose")
                .iter()
                .map(|p| {
                    let v: Vec<f64> =
                        p.as_array().expect("xyz").iter().map(|x| x.as_f64().expect("a number")).collect();
                    [v[0], v[1], v[2]]
                })
                .collect()
        })
        .collect()
}
