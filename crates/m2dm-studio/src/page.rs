//! The page, embedded in the binary: `assets/index.html`, `studio.js` and `studio.css`, written for m2dm (no
//! third-party code, no CDN: the page works with no network beyond the server).

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

/// The page's files: name, media type, contents.
pub const ASSETS: [(&str, &str, &str); 3] = [
    ("index.html", "text/html; charset=utf-8", include_str!("../assets/index.html")),
    ("studio.js", "text/javascript; charset=utf-8", include_str!("../assets/studio.js")),
    ("studio.css", "text/css; charset=utf-8", include_str!("../assets/studio.css")),
];

/// Only the server's own scripts, styles and data run on the page.
const CONTENT_SECURITY_POLICY: &str =
    "default-src 'self'; img-src 'self' data: blob:; style-src 'self'; script-src 'self'; connect-src 'self'";

/// The response for one of [`ASSETS`], with a content security policy; 404 for another name.
pub fn asset(name: &str) -> Response {
    let Some((_, kind, body)) = ASSETS.iter().find(|(n, _, _)| *n == name) else {
        return crate::error::ApiError::not_found("no such asset").into_response();
    };
    let mut response = (StatusCode::OK, *body).into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(kind));
    headers.insert(header::CONTENT_SECURITY_POLICY, HeaderValue::from_static(CONTENT_SECURITY_POLICY));
    headers.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    response
}
