//! The HTTP side: the router, its handlers, and a clean stop.
//!
//! | route | what |
//! |---|---|
//! | `GET /` | the page ([`crate::page`]) |
//! | `GET /api/health` | the model, the queue and the store |
//! | `POST /api/generate` | [`GenerateRequest`] → a motion |
//! | `POST /api/edit` | [`EditRequest`] → a motion |
//! | `POST /api/extend` | [`ExtendRequest`] → a motion |
//! | `POST /api/compose` | [`ComposeRequest`] → a motion with its `segments` |
//! | `GET /api/motions/{id}/{file}` | a stored motion as one of [`Download`]'s files |
//!
//! A motion comes back as `{"id", "kind", "text", "fps", "frames", "joints": [[[x, y, z] × J] × frames],
//! "tokens", "captions": [[first frame, caption]], "seed", "steps", "guidance", "downloads": {...}}`, plus
//! `segments` for a composed motion and `source`/`span` for an edit or a continuation. Every failure is a status with
//! `{"error": "..."}` ([`ApiError`]).

use std::future::Future;
use std::sync::Arc;

use axum::Router;
use axum::body::{Body, Bytes};
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::de::DeserializeOwned;
use serde_json::{Value, json};

use crate::api::{ComposeRequest, EditRequest, ExtendRequest, GenerateRequest, Limits, ModelInfo};
use crate::engine::{Engine, Made, Sampling, Task};
use crate::error::ApiError;
use crate::page;
use crate::store::{Download, MotionId, Store};

/// What every handler shares.
pub struct Studio {
    /// The sampling thread's queue.
    pub engine: Engine,
    /// The motions.
    pub store: Arc<Store>,
    /// The model.
    pub info: ModelInfo,
    /// What a request may ask.
    pub limits: Limits,
    /// The queue's capacity, as reported.
    pub queue: usize,
    /// When set, every `/api/` request must carry it: `Authorization: Bearer TOKEN`, or `?token=TOKEN` (for
    /// download links). The page and its files stay public.
    pub token: Option<String>,
}

/// The router of the page and the API.
pub fn router(studio: Arc<Studio>) -> Router {
    let api = Router::new()
        .route("/api/health", get(health))
        .route("/api/generate", post(generate))
        .route("/api/edit", post(edit))
        .route("/api/extend", post(extend))
        .route("/api/compose", post(compose))
        .route("/api/motions/{id}/{file}", get(download))
        .route_layer(axum::middleware::from_fn_with_state(Arc::clone(&studio), require_token));
    Router::new()
        .route("/", get(|| async { page::asset("index.html") }))
        .route("/studio.js", get(|| async { page::asset("studio.js") }))
        .route("/studio.css", get(|| async { page::asset("studio.css") }))
        .merge(api)
        .fallback(|| async { ApiError::not_found("no such page or API route") })
        .method_not_allowed_fallback(|| async {
            let mut e = ApiError::not_found("this route does not take that method");
            e.status = StatusCode::METHOD_NOT_ALLOWED;
            e
        })
        .with_state(studio)
}

/// Refuses an API request without the server's token (when it has one) with 401.
async fn require_token(
    State(studio): State<Arc<Studio>>,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    if let Some(token) = &studio.token {
        let header = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
        let bearer = header.and_then(|v| v.strip_prefix("Bearer "));
        let query = request.uri().query().unwrap_or("").split('&').find_map(|kv| kv.strip_prefix("token="));
        let given = bearer.or(query).unwrap_or("");
        if !same_secret(given.as_bytes(), token.as_bytes()) {
            let mut e = ApiError::bad_request(
                "this server needs its token: send `Authorization: Bearer TOKEN`, or open the page as /#token=TOKEN",
            );
            e.status = StatusCode::UNAUTHORIZED;
            return e.into_response();
        }
    }
    next.run(request).await
}

/// Compares two secrets in time that depends on their lengths only.
fn same_secret(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Serves `router(studio)` on `listener` until `shutdown` completes, then finishes the requests in flight.
///
/// # Errors
/// What the listener reports.
pub async fn serve(
    listener: tokio::net::TcpListener,
    studio: Arc<Studio>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, router(studio)).with_graceful_shutdown(shutdown).await
}

/// A future that completes on SIGINT (Ctrl-C) or SIGTERM. The handlers are installed now, within a tokio runtime,
/// not when the future is first polled: a signal that comes at once (a test, a supervisor) already finds them and
/// stops the server cleanly instead of killing the process.
///
/// # Errors
/// The handlers cannot be installed.
#[cfg(unix)]
pub fn shutdown_signal() -> std::io::Result<impl Future<Output = ()> + Send + 'static> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut interrupt = signal(SignalKind::interrupt())?;
    let mut terminate = signal(SignalKind::terminate())?;
    Ok(async move {
        tokio::select! {
            _ = interrupt.recv() => {},
            _ = terminate.recv() => {},
        }
    })
}

/// A future that completes on Ctrl-C.
///
/// # Errors
/// None here; the signature is the Unix one's.
#[cfg(not(unix))]
pub fn shutdown_signal() -> std::io::Result<impl Future<Output = ()> + Send + 'static> {
    Ok(async {
        let _ = tokio::signal::ctrl_c().await;
    })
}

async fn health(State(studio): State<Arc<Studio>>) -> Response {
    let (batches, sampled) = studio.engine.batches();
    let limits = &studio.limits;
    axum::Json(json!({
        "status": "ok",
        "model": studio.info,
        "queue": { "waiting": studio.engine.waiting(), "capacity": studio.queue },
        "motions": studio.store.len(),
        "sampling_calls": batches,
        "motions_made": sampled,
        "limits": {
            "max_body_bytes": limits.max_body_bytes,
            "max_text_chars": limits.max_text_chars,
            "max_segments": limits.max_segments,
            "max_compose_frames": limits.max_compose_frames,
            "max_guidance": limits.max_guidance,
        },
    }))
    .into_response()
}

/// Bodies up to this size are read to their end even when over the limit, so the 413 reaches the client: a
/// server that closes a connection with unread data resets it, and the client loses the answer.
const DRAIN_BYTES: usize = 1 << 20;

/// The body as a request of type `T`: 413 past the limit, 400 for what is not such a JSON object.
async fn read_json<T: DeserializeOwned>(headers: &HeaderMap, body: Body, limit: usize) -> Result<T, ApiError> {
    let declared = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).and_then(|v| v.parse().ok());
    let read_to = if declared.is_some_and(|n: usize| n > DRAIN_BYTES) { limit } else { DRAIN_BYTES };
    let bytes: Bytes = axum::body::to_bytes(body, read_to).await.map_err(|_| ApiError::too_large(limit))?;
    if bytes.len() > limit {
        return Err(ApiError::too_large(limit));
    }
    let invalid = |e: serde_json::Error| ApiError::bad_request(format!("the body is not a valid request: {e}"));
    let value: Value = serde_json::from_slice(&bytes).map_err(invalid)?;
    // serde would read a struct from an array of its fields too; a request is an object.
    if !value.is_object() {
        return Err(ApiError::bad_request("the body is not a valid request: it must be a JSON object"));
    }
    T::deserialize(value).map_err(invalid)
}

async fn run(studio: &Studio, (task, sampling): (Task, Sampling)) -> Result<Response, ApiError> {
    let receiver =
        studio.engine.submit(task, sampling).map_err(|busy| ApiError::busy(busy.waiting, busy.retry_after))?;
    let made = receiver.await.map_err(|_| ApiError::internal("the sampling thread stopped"))??;
    Ok(axum::Json(motion_json(&made, &studio.info)).into_response())
}

async fn generate(State(studio): State<Arc<Studio>>, headers: HeaderMap, body: Body) -> Result<Response, ApiError> {
    let request: GenerateRequest = read_json(&headers, body, studio.limits.max_body_bytes).await?;
    run(&studio, request.check(&studio.info, &studio.limits)?).await
}

async fn edit(State(studio): State<Arc<Studio>>, headers: HeaderMap, body: Body) -> Result<Response, ApiError> {
    let request: EditRequest = read_json(&headers, body, studio.limits.max_body_bytes).await?;
    let checked = request.check(&studio.info, &studio.limits)?;
    run_on_source(&studio, checked).await
}

async fn extend(State(studio): State<Arc<Studio>>, headers: HeaderMap, body: Body) -> Result<Response, ApiError> {
    let request: ExtendRequest = read_json(&headers, body, studio.limits.max_body_bytes).await?;
    let checked = request.check(&studio.info, &studio.limits)?;
    run_on_source(&studio, checked).await
}

/// [`run`] for a task on a stored motion: 404 before queueing when the motion is not stored.
async fn run_on_source(studio: &Studio, checked: (Task, Sampling)) -> Result<Response, ApiError> {
    if let Task::Edit { source, .. } | Task::Extend { source, .. } = &checked.0
        && !studio.store.contains(*source)
    {
        return Err(ApiError::not_found(format!("no motion {source}: it never existed or was removed to make room")));
    }
    run(studio, checked).await
}

async fn compose(State(studio): State<Arc<Studio>>, headers: HeaderMap, body: Body) -> Result<Response, ApiError> {
    let request: ComposeRequest = read_json(&headers, body, studio.limits.max_body_bytes).await?;
    run(&studio, request.check(&studio.info, &studio.limits)?).await
}

async fn download(
    State(studio): State<Arc<Studio>>,
    Path((id, file)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let id = MotionId::parse(&id).ok_or_else(|| ApiError::bad_request("not a motion id"))?;
    let file = Download::from_name(&file).ok_or_else(|| {
        let names: Vec<&str> = Download::ALL.iter().map(|d| d.name()).collect();
        ApiError::not_found(format!("no such file; a motion has {}", names.join(", ")))
    })?;
    let store = Arc::clone(&studio.store);
    let (fps, joints) = (studio.info.fps, studio.info.joints);
    let bytes = tokio::task::spawn_blocking(move || {
        let path = store.file(id, file, fps, joints)?;
        std::fs::read(&path).map_err(|e| ApiError::internal(format!("cannot read {}: {e}", file.name())))
    })
    .await
    .map_err(|_| ApiError::internal("making the file failed"))??;
    let disposition = format!("attachment; filename=\"m2dm-{}-{}\"", &id.to_string()[..8], file.name());
    let mut response = (StatusCode::OK, bytes).into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(file.content_type()));
    if let Ok(value) = HeaderValue::from_str(&disposition) {
        headers.insert(header::CONTENT_DISPOSITION, value);
    }
    Ok(response)
}

/// A motion as the API returns it.
pub fn motion_json(made: &Made, info: &ModelInfo) -> Value {
    let joints = &made.motion.joints;
    let frames: Vec<&[[f32; 3]]> = joints.positions.chunks(joints.joints.max(1)).collect();
    let id = made.id.to_string();
    let downloads: serde_json::Map<String, Value> = Download::ALL
        .iter()
        .map(|d| (d.name().to_owned(), Value::String(format!("/api/motions/{id}/{}", d.name()))))
        .collect();
    let p = &made.params;
    let mut out = json!({
        "id": id,
        "kind": p.kind,
        "text": p.text,
        "fps": info.fps,
        "frames": made.motion.frames(),
        "joints": frames,
        "tokens": made.motion.sampled.tokens,
        "captions": p.captions,
        "seed": p.seed,
        "steps": p.steps,
        "guidance": p.guidance,
        "downloads": downloads,
    });
    if let Some(segments) = &made.segments {
        out["segments"] = json!(segments);
    }
    if let (Some(source), Some(span)) = (&p.source, p.span) {
        out["source"] = json!(source);
        out["span"] = json!(span);
    }
    out
}
