//! What a request that fails gets: a status and a one-line JSON body, `{"error": "..."}`.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use m2dm_pipeline::Error;

/// A failed request: its status, the message, and for 503 how many seconds to wait.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ApiError {
    /// The HTTP status.
    pub status: StatusCode,
    /// One line saying what is wrong.
    pub message: String,
    /// `Retry-After`, seconds.
    pub retry_after: Option<u32>,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> ApiError {
        // One line: a message never carries a backtrace or a multi-line cause into a response.
        let message: String = message.into();
        let message = message.lines().map(str::trim).collect::<Vec<_>>().join(" ");
        ApiError { status, message, retry_after: None }
    }

    /// 400: the request is malformed or asks for what the model cannot make.
    pub fn bad_request(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, message)
    }

    /// 404.
    pub fn not_found(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::NOT_FOUND, message)
    }

    /// 413: the body is over the limit.
    pub fn too_large(limit: usize) -> ApiError {
        ApiError::new(StatusCode::PAYLOAD_TOO_LARGE, format!("the request body is over {limit} bytes"))
    }

    /// 503 with `Retry-After`: the queue is full.
    pub fn busy(queue: usize, retry_after: u32) -> ApiError {
        let mut e = ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            format!("the server is busy: {queue} requests are waiting; retry in {retry_after} s"),
        );
        e.retry_after = Some(retry_after);
        e
    }

    /// 500: the server failed (the message says how, without internals).
    pub fn internal(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, message)
    }

    /// A pipeline error: what the request asked for that the library refused is the client's (400, or 404 for a
    /// missing source); anything else is the server's (500).
    pub fn from_pipeline(e: &Error) -> ApiError {
        let message = e.to_string();
        match e {
            Error::EmptyText
            | Error::Length { .. }
            | Error::Span { .. }
            | Error::Segment { .. }
            | Error::EmptyTimeline
            | Error::Extend { .. }
            | Error::Source(_)
            | Error::NoTokens { .. } => ApiError::bad_request(message),
            _ => ApiError::internal(message),
        }
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.status, self.message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::json!({ "error": self.message }).to_string();
        let mut response = (self.status, [(header::CONTENT_TYPE, "application/json")], body).into_response();
        if let Some(seconds) = self.retry_after {
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        }
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_is_one_line_and_a_library_refusal_is_the_clients() {
        let e = ApiError::internal("first\n  second\n");
        assert_eq!(e.message, "first second");
        assert_eq!(ApiError::from_pipeline(&Error::EmptyText).status, StatusCode::BAD_REQUEST);
        assert_eq!(ApiError::from_pipeline(&Error::NothingToDecode).status, StatusCode::INTERNAL_SERVER_ERROR);
        let busy = ApiError::busy(64, 2).into_response();
        assert_eq!(busy.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(busy.headers()[header::RETRY_AFTER], "2");
    }
}
