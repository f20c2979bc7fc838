//! A W3C WebDriver client for the browser tests: the handful of commands they use, over HTTP/JSON to
//! chromedriver (which drives Debian's headless Chromium).

use std::net::TcpListener;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

/// The key W3C WebDriver names an element reference by.
const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

/// A chromedriver process and one browser session, both ended when dropped.
pub struct Browser {
    driver: Child,
    base: String,
    agent: ureq::Agent,
}

/// Whether chromedriver and chromium are installed.
pub fn available() -> bool {
    ["chromedriver", "chromium"]
        .iter()
        .all(|c| Command::new(c).arg("--version").output().is_ok_and(|o| o.status.success()))
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("a free port")
}

impl Browser {
    /// Starts chromedriver on a free loopback port and a headless Chromium session with its own profile in
    /// `profile` and downloads going to `downloads`.
    pub fn start(profile: &Path, downloads: &Path) -> Browser {
        let port = free_port();
        let driver = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver starts");
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(120)))
            .build()
            .into();
        let mut browser = Browser { driver, base: format!("http://127.0.0.1:{port}"), agent };
        let started = Instant::now();
        while browser.call("GET", "/status", None).get("ready").and_then(Value::as_bool) != Some(true) {
            assert!(started.elapsed() < Duration::from_secs(30), "chromedriver is not ready after 30 s");
            std::thread::sleep(Duration::from_millis(100));
        }
        // The flags a sandboxed machine with no network needs (no background connections, no GPU).
        let args = vec![
            "--headless=new".to_owned(),
            "--no-sandbox".to_owned(),
            "--disable-gpu".to_owned(),
            "--disable-dev-shm-usage".to_owned(),
            "--disable-quic".to_owned(),
            "--no-first-run".to_owned(),
            "--disable-background-networking".to_owned(),
            "--disable-component-update".to_owned(),
            "--disable-sync".to_owned(),
            "--window-size=1280,1000".to_owned(),
            format!("--user-data-dir={}", profile.display()),
        ];
        let capabilities = json!({
            "capabilities": { "alwaysMatch": {
                "browserName": "chrome",
                "goog:chromeOptions": {
                    "binary": "/usr/bin/chromium",
                    "args": args,
                    "prefs": {
                        "download.default_directory": downloads.display().to_string(),
                        "download.prompt_for_download": false,
                    },
                },
            }},
        });
        let session = browser.call("POST", "/session", Some(capabilities));
        let id = session["sessionId"].as_str().unwrap_or_else(|| panic!("no session: {session}")).to_owned();
        browser.base = format!("{}/session/{id}", browser.base);
        browser
    }

    /// One WebDriver command; its `value`. A WebDriver error fails the test with its message.
    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let url = format!("{}{path}", self.base);
        let response = match body {
            Some(body) => {
                self.agent.post(&url).header("content-type", "application/json").send(body.to_string().as_bytes())
            }
            None if method == "DELETE" => self.agent.delete(&url).call(),
            None => self.agent.get(&url).call(),
        };
        let Ok(mut response) = response else { return Value::Null };
        let text = response.body_mut().with_config().limit(64 << 20).read_to_string().unwrap_or_default();
        let value: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        if let Some(error) = value["value"]["error"].as_str() {
            panic!("WebDriver {method} {path}: {error}: {}", value["value"]["message"]);
        }
        value.get("value").cloned().unwrap_or(Value::Null)
    }

    /// Opens `url`.
    pub fn goto(&self, url: &str) {
        self.call("POST", "/url", Some(json!({ "url": url })));
    }

    /// The element `#id`.
    pub fn element(&self, id: &str) -> String {
        let found = self.call("POST", "/element", Some(json!({ "using": "css selector", "value": format!("#{id}") })));
        found[ELEMENT].as_str().unwrap_or_else(|| panic!("no element #{id}: {found}")).to_owned()
    }

    /// Clicks `#id`.
    pub fn click(&self, id: &str) {
        let element = self.element(id);
        self.call("POST", &format!("/element/{element}/click"), Some(json!({})));
    }

    /// Empties `#id` and types `text` into it.
    pub fn type_into(&self, id: &str, text: &str) {
        let element = self.element(id);
        self.call("POST", &format!("/element/{element}/clear"), Some(json!({})));
        self.call("POST", &format!("/element/{element}/value"), Some(json!({ "text": text })));
    }

    /// Runs `script` (a function body; `arguments` are `args`) in the page; what it returns.
    pub fn script(&self, script: &str, args: Value) -> Value {
        self.call("POST", "/execute/sync", Some(json!({ "script": script, "args": args })))
    }

    /// Waits (at most `timeout`) until `condition` (a function body returning a boolean) holds in the page.
    pub fn wait_for(&self, condition: &str, timeout: Duration, what: &str) {
        let started = Instant::now();
        loop {
            if self.script(condition, json!([])).as_bool() == Some(true) {
                return;
            }
            let error = self.script("return window.studio && window.studio.lastError;", json!([]));
            assert!(error.is_null(), "{what}: the page shows the error {error}");
            assert!(started.elapsed() < timeout, "{what}: not within {timeout:?}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// A screenshot of the window, PNG bytes.
    pub fn screenshot(&self) -> Vec<u8> {
        use base64::Engine as _;
        let data = self.call("GET", "/screenshot", None);
        base64::engine::general_purpose::STANDARD.decode(data.as_str().expect("base64 PNG")).expect("PNG")
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        self.call("DELETE", "", None);
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}
