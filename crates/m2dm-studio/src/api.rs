//! The JSON API's requests, checked against the model and the server's [`Limits`] before anything is queued.
//!
//! Every field a request may carry is named here (unknown fields are refused, so a typo is an error, not a
//! silently ignored setting); every check's message names the field.

use m2dm_pipeline::{Segment, Span, parse_length};
use serde::{Deserialize, Serialize};

use crate::engine::{Sampling, Task};
use crate::error::ApiError;
use crate::store::MotionId;

/// What one request may ask for.
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    /// Largest request body, bytes.
    pub max_body_bytes: usize,
    /// Longest prompt, characters.
    pub max_text_chars: usize,
    /// Most segments of a composed timeline.
    pub max_segments: usize,
    /// Longest composed motion, frames.
    pub max_compose_frames: usize,
    /// Largest classifier-free guidance scale.
    pub max_guidance: f32,
}

impl Default for Limits {
    /// 64 kB bodies, 1000-character prompts, 16 segments, 60 s of composed motion at 20 fps, guidance ≤ 20.
    fn default() -> Self {
        Limits {
            max_body_bytes: 64 * 1024,
            max_text_chars: 1000,
            max_segments: 16,
            max_compose_frames: 1200,
            max_guidance: 20.0,
        }
    }
}

/// What the server knows of its model, for checking requests and for the page (`GET /api/health`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModelInfo {
    /// The model's directory name.
    pub name: String,
    /// Frames per second.
    pub fps: f32,
    /// Frames per token.
    pub rate: usize,
    /// Longest motion one prompt makes, frames.
    pub max_frames: usize,
    /// The diffusion steps `T` (the most reverse steps a request may ask for).
    pub diffusion_steps: usize,
    /// Reverse steps when a request names none.
    pub default_steps: usize,
    /// Joints per frame.
    pub joints: usize,
    /// Each joint's parent (`null` for the root), for drawing the skeleton.
    pub parents: Vec<Option<usize>>,
}

/// `POST /api/generate`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenerateRequest {
    /// What the motion should show.
    pub text: String,
    /// Frames (a multiple of the rate); absent or `null`: the model chooses.
    #[serde(default)]
    pub length: Option<usize>,
    /// Seed of the request's random stream (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Reverse steps (default: the server's).
    #[serde(default)]
    pub steps: Option<usize>,
    /// Classifier-free guidance scale (default 1: none).
    #[serde(default)]
    pub guidance: Option<f32>,
}

/// `POST /api/edit`: frames `span` of a stored motion regenerated from `text`, the others kept.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EditRequest {
    /// The id of the motion to edit (from an earlier response).
    pub source: String,
    /// `[start, end]` frames, multiples of the rate, end exclusive.
    pub span: [usize; 2],
    /// What the span should show.
    pub text: String,
    /// Seed (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Reverse steps.
    #[serde(default)]
    pub steps: Option<usize>,
    /// Guidance scale.
    #[serde(default)]
    pub guidance: Option<f32>,
}

/// `POST /api/extend`: a stored motion continued to `length` frames with motion from `text`, its frames kept.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtendRequest {
    /// The id of the motion to continue.
    pub source: String,
    /// Frames of the whole continued motion (a multiple of the rate, longer than the source; at most the
    /// composed-motion limit).
    pub length: usize,
    /// What the new frames should show.
    pub text: String,
    /// Seed (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Reverse steps.
    #[serde(default)]
    pub steps: Option<usize>,
    /// Guidance scale.
    #[serde(default)]
    pub guidance: Option<f32>,
}

/// `POST /api/compose`: one motion from prompts one after another.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComposeRequest {
    /// The timeline, in order.
    pub segments: Vec<SegmentRequest>,
    /// Seed (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Reverse steps.
    #[serde(default)]
    pub steps: Option<usize>,
    /// Guidance scale.
    #[serde(default)]
    pub guidance: Option<f32>,
}

/// One prompt of a timeline.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentRequest {
    /// The prompt.
    pub text: String,
    /// Frames (`80`) or a length as `m2dm compose` reads it (`"4s"`, `"80f"`).
    pub length: LengthValue,
}

/// A segment's length: frames, or text with a unit.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum LengthValue {
    /// Frames.
    Frames(usize),
    /// `"4s"`, `"2.5s"`, `"80f"`.
    Text(String),
}

impl ModelInfo {
    /// What the server reports of `generator`'s model, `name` for its directory, `default_steps` for requests that
    /// name none (at most the model's `T`).
    pub fn of<B: burn::tensor::backend::Backend>(
        generator: &m2dm_pipeline::Generator<B>,
        name: &str,
        default_steps: usize,
    ) -> ModelInfo {
        let layout = generator.layout();
        let skeleton = m2dm_core::skeleton::Skeleton::for_kind(layout.kind);
        ModelInfo {
            name: name.to_owned(),
            fps: layout.fps,
            rate: generator.rate(),
            max_frames: generator.max_frames(),
            diffusion_steps: generator.diffusion_steps(),
            default_steps: default_steps.clamp(1, generator.diffusion_steps()),
            joints: skeleton.len(),
            parents: skeleton.parents.clone(),
        }
    }
}

fn bad(message: impl Into<String>) -> ApiError {
    ApiError::bad_request(message)
}

impl ModelInfo {
    fn text(&self, field: &str, text: &str, limits: &Limits) -> Result<String, ApiError> {
        if text.trim().is_empty() {
            return Err(bad(format!("{field} is empty: say what the motion should show")));
        }
        let chars = text.chars().count();
        if chars > limits.max_text_chars {
            return Err(bad(format!("{field} has {chars} characters; at most {} are allowed", limits.max_text_chars)));
        }
        Ok(text.trim().to_owned())
    }

    fn frames(&self, field: &str, frames: usize, max: usize) -> Result<usize, ApiError> {
        if frames == 0 || frames > max || !frames.is_multiple_of(self.rate) {
            return Err(bad(format!(
                "{field} is {frames} frames: it must be a multiple of {rate} in {rate}..={max}",
                rate = self.rate
            )));
        }
        Ok(frames)
    }

    fn sampling(&self, steps: Option<usize>, guidance: Option<f32>, limits: &Limits) -> Result<Sampling, ApiError> {
        let steps = steps.unwrap_or(self.default_steps);
        if !(1..=self.diffusion_steps).contains(&steps) {
            return Err(bad(format!("steps is {steps}: it must be in 1..={}", self.diffusion_steps)));
        }
        let guidance = guidance.unwrap_or(1.0);
        if !(guidance.is_finite() && (0.0..=limits.max_guidance).contains(&guidance)) {
            return Err(bad(format!("guidance is {guidance}: it must be in 0..={}", limits.max_guidance)));
        }
        Ok(Sampling { steps, guidance })
    }
}

impl GenerateRequest {
    /// The task and its sampling settings.
    ///
    /// # Errors
    /// A 400 naming the field: an empty or too long text, a length the model cannot make, steps or guidance out of
    /// range.
    pub fn check(self, info: &ModelInfo, limits: &Limits) -> Result<(Task, Sampling), ApiError> {
        let text = info.text("text", &self.text, limits)?;
        let frames = self.length.map(|f| info.frames("length", f, info.max_frames)).transpose()?;
        let sampling = info.sampling(self.steps, self.guidance, limits)?;
        Ok((Task::Generate { text, frames, seed: self.seed.unwrap_or(0) }, sampling))
    }
}

impl EditRequest {
    /// The task and its sampling settings. Whether the span fits the source is the library's check, when the
    /// source is read.
    ///
    /// # Errors
    /// A 400 naming the field: a source that is not a motion id, an empty or reversed span, text, steps or guidance.
    pub fn check(self, info: &ModelInfo, limits: &Limits) -> Result<(Task, Sampling), ApiError> {
        let source = MotionId::parse(&self.source).ok_or_else(|| bad("source is not a motion id"))?;
        let [start, end] = self.span;
        if start >= end {
            return Err(bad(format!("span [{start}, {end}] is empty: end must be after start")));
        }
        if !start.is_multiple_of(info.rate) || !end.is_multiple_of(info.rate) {
            return Err(bad(format!("span [{start}, {end}] must start and end on multiples of {} frames", info.rate)));
        }
        let text = info.text("text", &self.text, limits)?;
        let sampling = info.sampling(self.steps, self.guidance, limits)?;
        Ok((Task::Edit { source, span: Span { start, end }, text, seed: self.seed.unwrap_or(0) }, sampling))
    }
}

impl ExtendRequest {
    /// The task and its sampling settings. Whether the length is past the source's is the library's check, when
    /// the source is read.
    ///
    /// # Errors
    /// A 400 naming the field: a source that is not a motion id, a length off the rate or past the limit, text,
    /// steps or guidance.
    pub fn check(self, info: &ModelInfo, limits: &Limits) -> Result<(Task, Sampling), ApiError> {
        let source = MotionId::parse(&self.source).ok_or_else(|| bad("source is not a motion id"))?;
        let frames = info.frames("length", self.length, limits.max_compose_frames)?;
        let text = info.text("text", &self.text, limits)?;
        let sampling = info.sampling(self.steps, self.guidance, limits)?;
        Ok((Task::Extend { source, frames, text, seed: self.seed.unwrap_or(0) }, sampling))
    }
}

impl ComposeRequest {
    /// The task and its sampling settings.
    ///
    /// # Errors
    /// A 400 naming the segment and field: no segment or too many, a text, a length below one token or with an
    /// unknown unit, a total past the limit; steps or guidance.
    pub fn check(self, info: &ModelInfo, limits: &Limits) -> Result<(Task, Sampling), ApiError> {
        if self.segments.is_empty() {
            return Err(bad("segments is empty: give at least one {\"text\", \"length\"}"));
        }
        if self.segments.len() > limits.max_segments {
            return Err(bad(format!(
                "segments has {} entries; at most {} are allowed",
                self.segments.len(),
                limits.max_segments
            )));
        }
        let mut segments = Vec::with_capacity(self.segments.len());
        let mut total = 0;
        for (i, s) in self.segments.into_iter().enumerate() {
            let field = format!("segments[{i}]");
            let text = info.text(&format!("{field}.text"), &s.text, limits)?;
            let frames = match s.length {
                LengthValue::Frames(f) => info.frames(&format!("{field}.length"), f, limits.max_compose_frames)?,
                LengthValue::Text(t) => {
                    parse_length(&t, info.fps, info.rate).map_err(|e| bad(format!("{field}.length: {e}")))?
                }
            };
            total += frames;
            segments.push(Segment { text, frames });
        }
        if total > limits.max_compose_frames {
            return Err(bad(format!(
                "the segments add up to {total} frames; at most {} ({} s) are allowed",
                limits.max_compose_frames,
                limits.max_compose_frames as f32 / info.fps
            )));
        }
        let sampling = info.sampling(self.steps, self.guidance, limits)?;
        Ok((Task::Compose { segments, seed: self.seed.unwrap_or(0) }, sampling))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn info() -> ModelInfo {
        ModelInfo {
            name: "test".into(),
            fps: 20.0,
            rate: 4,
            max_frames: 196,
            diffusion_steps: 100,
            default_steps: 25,
            joints: 22,
            parents: vec![None],
        }
    }

    fn generate(json: &str) -> Result<(Task, Sampling), ApiError> {
        serde_json::from_str::<GenerateRequest>(json).unwrap().check(&info(), &Limits::default())
    }

    fn message(r: Result<(Task, Sampling), ApiError>) -> String {
        r.expect_err("refused").message
    }

    #[test]
    fn a_generate_request_takes_the_defaults_it_leaves_out() {
        let (task, sampling) = generate(r#"{"text": " a person walks "}"#).unwrap();
        assert_eq!(task, Task::Generate { text: "a person walks".into(), frames: None, seed: 0 });
        assert_eq!(sampling, Sampling { steps: 25, guidance: 1.0 });
        let (task, sampling) =
            generate(r#"{"text": "a person walks", "length": 80, "seed": 7, "steps": 10, "guidance": 2.5}"#).unwrap();
        assert_eq!(task, Task::Generate { text: "a person walks".into(), frames: Some(80), seed: 7 });
        assert_eq!(sampling, Sampling { steps: 10, guidance: 2.5 });
    }

    #[test]
    fn each_bad_field_is_named() {
        assert!(message(generate(r#"{"text": "  "}"#)).contains("text is empty"));
        let long = format!(r#"{{"text": "{}"}}"#, "a".repeat(1001));
        assert!(message(generate(&long)).contains("1001 characters"));
        for length in [0, 42, 200] {
            let m = message(generate(&format!(r#"{{"text": "a", "length": {length}}}"#)));
            assert!(m.starts_with(&format!("length is {length} frames")), "{m}");
        }
        assert!(message(generate(r#"{"text": "a", "steps": 0}"#)).contains("steps is 0"));
        assert!(message(generate(r#"{"text": "a", "steps": 101}"#)).contains("1..=100"));
        assert!(message(generate(r#"{"text": "a", "guidance": 21}"#)).contains("guidance is 21"));
        assert!(message(generate(r#"{"text": "a", "guidance": -1}"#)).contains("guidance"));
        assert!(serde_json::from_str::<GenerateRequest>(r#"{"text": "a", "lenght": 40}"#).is_err());
    }

    #[test]
    fn an_edit_needs_a_motion_id_and_a_span_on_the_rate() {
        let edit = |json: &str| serde_json::from_str::<EditRequest>(json).unwrap().check(&info(), &Limits::default());
        let id = "0123456789abcdef0123456789abcdef";
        let (task, _) = edit(&format!(r#"{{"source": "{id}", "span": [40, 80], "text": "a person jumps"}}"#)).unwrap();
        assert!(matches!(task, Task::Edit { span: Span { start: 40, end: 80 }, .. }));
        for source in ["../etc", "0123", "0123456789ABCDEF0123456789ABCDEF"] {
            let m = message(edit(&format!(r#"{{"source": "{source}", "span": [0, 4], "text": "a"}}"#)));
            assert_eq!(m, "source is not a motion id");
        }
        assert!(message(edit(&format!(r#"{{"source": "{id}", "span": [8, 8], "text": "a"}}"#))).contains("is empty"));
        assert!(message(edit(&format!(r#"{{"source": "{id}", "span": [2, 8], "text": "a"}}"#))).contains("multiples"));
    }

    #[test]
    fn a_continuation_needs_a_motion_id_and_a_length_on_the_rate() {
        let extend =
            |json: &str| serde_json::from_str::<ExtendRequest>(json).unwrap().check(&info(), &Limits::default());
        let id = "0123456789abcdef0123456789abcdef";
        let (task, _) = extend(&format!(r#"{{"source": "{id}", "length": 400, "text": "a person runs"}}"#)).unwrap();
        assert!(matches!(task, Task::Extend { frames: 400, .. }), "{task:?}");
        let m = message(extend(&format!(r#"{{"source": "{id}", "length": 402, "text": "a"}}"#)));
        assert!(m.starts_with("length is 402 frames"), "{m}");
        assert!(message(extend(&format!(r#"{{"source": "{id}", "length": 1204, "text": "a"}}"#))).contains("1200"));
        assert_eq!(message(extend(r#"{"source": "..", "length": 40, "text": "a"}"#)), "source is not a motion id");
    }

    #[test]
    fn a_timeline_is_checked_segment_by_segment() {
        let compose =
            |json: &str| serde_json::from_str::<ComposeRequest>(json).unwrap().check(&info(), &Limits::default());
        let (task, _) =
            compose(r#"{"segments": [{"text": "walk", "length": "2s"}, {"text": "jump", "length": 24}]}"#).unwrap();
        let Task::Compose { segments, .. } = task else { panic!("{task:?}") };
        assert_eq!(segments.iter().map(|s| s.frames).collect::<Vec<_>>(), vec![40, 24]);
        assert!(message(compose(r#"{"segments": []}"#)).contains("segments is empty"));
        let m = message(compose(r#"{"segments": [{"text": "walk", "length": "4m"}]}"#));
        assert!(m.starts_with("segments[0].length") && m.contains("unknown unit"), "{m}");
        let m = message(compose(r#"{"segments": [{"text": "a", "length": "2s"}, {"text": "", "length": "2s"}]}"#));
        assert!(m.starts_with("segments[1].text is empty"), "{m}");
        assert!(message(compose(r#"{"segments": [{"text": "a", "length": 2}]}"#)).contains("segments[0].length"));
        let m = message(compose(r#"{"segments": [{"text": "a", "length": "40s"}, {"text": "b", "length": "30s"}]}"#));
        assert!(m.contains("1400 frames"), "{m}");
        let many = vec![r#"{"text": "a", "length": 4}"#; 17].join(",");
        assert!(message(compose(&format!(r#"{{"segments": [{many}]}}"#))).contains("17 entries"));
    }
}
