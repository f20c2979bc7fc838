//! `m2dm serve` under load on loopback: 32 concurrent clients, 1000 requests in all, each bounded in time. Every
//! request is answered, with a motion or with 503 and `Retry-After` (never a hang), and the server's memory does
//! not grow over the run.
//!
//! The full load is a heavy test; the default run has a short one (32 clients, 160 requests of 2 steps). The
//! figures (latency percentiles, throughput, peak memory) are printed, not asserted: run
//! `cargo test --release --test studio_load -- --ignored --nocapture` for README's. `M2DM_LOAD_MAX_BATCH` sets the
//! server's `--max-batch` (1: no batching), `M2DM_LOAD_STEPS` the requests' steps (default 5),
//! `M2DM_LOAD_REQUESTS` and `M2DM_LOAD_CLIENTS` the load.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use common::studio::{Server, agent, get, post_json};
use serde_json::json;

fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

#[test]
#[ignore = "heavy: 1000 requests, about 2.5 minutes in a debug build"]
fn thirty_two_clients_and_a_thousand_requests_are_all_answered_and_memory_stays_flat() {
    load(env_or("M2DM_LOAD_CLIENTS", 32), env_or("M2DM_LOAD_REQUESTS", 1000), env_or("M2DM_LOAD_STEPS", 5));
}

#[test]
fn thirty_two_clients_are_all_answered() {
    load(32, 160, 2);
}

fn load(clients: usize, total: usize, steps: usize) {
    let max_batch = env_or("M2DM_LOAD_MAX_BATCH", 16).to_string();
    let server = Server::with_store(&["--max-batch", &max_batch, "--max-motions", "100"]);
    let url = format!("{}api/generate", server.url);
    let pid = server.pid();
    let prompts = ["a person walks forward", "a person jumps", "a man waves his hand", "a person sits down"];

    let next = AtomicUsize::new(0);
    let latencies = Mutex::new(Vec::with_capacity(total));
    let statuses = Mutex::new(std::collections::BTreeMap::<u16, usize>::new());
    let rss = Mutex::new(Vec::new()); // (requests answered, bytes)
    let answered = AtomicUsize::new(0);
    let started = Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..clients {
            scope.spawn(|| {
                let http = agent(Duration::from_secs(300));
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= total {
                        break;
                    }
                    // Lengths of 1 to 5 s, and every fifth request free.
                    let length = (!i.is_multiple_of(5)).then_some(20 * (1 + i % 5));
                    let body = json!({"text": prompts[i % prompts.len()], "length": length, "seed": i, "steps": steps});
                    let t = Instant::now();
                    let answer = post_json(&http, &url, &body);
                    latencies.lock().unwrap().push(t.elapsed().as_secs_f64());
                    if answer.status == 503 {
                        assert!(answer.retry_after.is_some(), "503 without Retry-After");
                    } else {
                        assert_eq!(answer.status, 200, "{}", String::from_utf8_lossy(&answer.body));
                    }
                    *statuses.lock().unwrap().entry(answer.status).or_default() += 1;
                    let n = answered.fetch_add(1, Ordering::SeqCst) + 1;
                    if n.is_multiple_of(50) {
                        rss.lock().unwrap().push((n, common::studio::rss_bytes(pid)));
                    }
                }
            });
        }
    });
    let seconds = started.elapsed().as_secs_f64();
    let mut latencies = latencies.into_inner().unwrap();
    latencies.sort_by(f64::total_cmp);
    let statuses = statuses.into_inner().unwrap();
    let rss = rss.into_inner().unwrap();
    let health = get(&agent(Duration::from_secs(30)), &format!("{}api/health", server.url)).json();
    let calls = health["sampling_calls"].as_u64().unwrap();
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    let peak = server.peak_rss_bytes();
    eprintln!(
        "load: {clients} clients, {total} requests (steps {steps}, --max-batch {max_batch}) in {seconds:.1} s: \
         {:.1} requests/s; latency p50 {:.3} s, p99 {:.3} s, max {:.3} s; statuses {statuses:?}; {calls} sampling \
         calls ({:.1} motions each); RSS after 100 requests {:.0} MiB, at the end {:.0} MiB, peak {:.0} MiB",
        total as f64 / seconds,
        percentile(&latencies, 50.0),
        percentile(&latencies, 99.0),
        latencies[latencies.len() - 1],
        health["motions_made"].as_f64().unwrap() / calls.max(1) as f64,
        mib(rss[1].1),
        mib(rss[rss.len() - 1].1),
        mib(peak),
    );
    assert_eq!(latencies.len(), total, "every request is answered");
    assert_eq!(statuses.values().sum::<usize>(), total);
    // Memory stays flat: what the server holds after the first 100 requests (the model, the pools, the buffers of
    // a full batch) is what it holds at the end, give or take allocator slack.
    let (warm, end) = (rss[1].1, rss[rss.len() - 1].1);
    assert!(end <= warm + (warm / 4).max(48 << 20), "RSS grew from {} MiB to {} MiB", mib(warm), mib(end));
    let folders = std::fs::read_dir(&server.store).unwrap().flatten().filter(|e| e.path().is_dir()).count();
    assert!(folders <= 100, "the store holds at most --max-motions: {folders}");
}
