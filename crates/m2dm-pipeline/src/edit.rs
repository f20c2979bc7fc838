//! Editing and long motions by inpainting in token space: regenerate a span of a motion from a new prompt
//! ([`Generator::edit`]), continue a motion ([`Generator::extend`]), and compose a timeline of prompts of any total
//! length ([`Generator::compose`]).
//!
//! The VQ-VAE turns a source motion into tokens (one per `rate` frames); the denoiser samples the tokens to
//! change with the others held known ([`SampleRequest::known`]), in a window of at most the model's `N` tokens
//! around them; the VQ-VAE decodes the window.
//!
//! # The rules
//! - **Exact frames.** Frames outside an edited span are the source's own features, copied. The features are
//!   HumanML3D's (root velocities, root-relative positions), so the root trajectory of the span continues from the
//!   kept prefix by construction.
//! - **The seam.** A decoded window does not reproduce the kept frames exactly (the VQ-VAE's reconstruction
//!   error), so a decoded span placed between source frames would jump by that error. The error at the last kept
//!   frame before the span, `r_L = source(start − 1) − decoded(start − 1)`, and at the first kept frame after it,
//!   `r_R = source(end) − decoded(end)`, are added to the span, blended linearly across it: frame `t` of the span
//!   gets `decoded(t) + (1 − w)·r_L + w·r_R` with `w = (t − start + 1) / (end − start + 1)`. A side without a kept
//!   neighbour (a continuation's end) has `r = 0`. That joins the values; then the span's first and last
//!   [`SEAM_FRAMES`] frames are smoothed against the kept ones (`smooth_seam`: the curve of smallest second
//!   differences that leaves the kept frames with their velocity and returns to the decoded motion away from the
//!   seam), so no joint jerks where kept and new frames meet.
//! - **The path after the span.** An edit inside a motion must leave the frames after it where they were (their
//!   joints equal the source's), so the span's root motion is corrected to the source span's total turn and
//!   displacement: the turn's difference is spread over the span's frames' rotation velocities, then the
//!   displacement's difference over their linear velocities (each rotated into its frame's facing), both with
//!   the weights of a Hann window over the span, which vanish at its ends and so keep the velocities continuous.
//! - **Compose.** Each segment is sampled alone at its length (a segment longer than `N` tokens in pieces of at
//!   most `N`), all in one batch; then every transition between consecutive pieces is inpainted with both
//!   neighbours known: the last [`TRANSITION_TOKENS`] tokens of the piece before the boundary are sampled again
//!   from its own prompt, then the first [`TRANSITION_TOKENS`] of the piece after it from its own, with
//!   [`CONTEXT_TOKENS`] tokens of each neighbour known (every transition in the same two batches). The whole
//!   sequence is decoded in overlapping windows of `N` tokens, crossfaded over [`DECODE_OVERLAP_TOKENS`], and the
//!   features within [`SEAM_FRAMES`] of each boundary are smoothed (`smooth_seam`, both sides free).

use m2dm_core::quat;
use m2dm_core::{Features, MotionLayout};
use m2dm_diffusion::sample::{SampleConfig, SampleRequest, Sampled};
use serde::{Deserialize, Serialize};

use burn::tensor::backend::Backend;

use crate::error::{Error, Result};
use crate::generator::{Generator, Motion, check_text};

/// Tokens each side of a compose boundary that are sampled again with both neighbours known.
pub const TRANSITION_TOKENS: usize = 3;
/// Tokens of each neighbour held known while a transition is sampled.
pub const CONTEXT_TOKENS: usize = 4;
/// Tokens two consecutive decoding windows of a long sequence share, crossfaded.
pub const DECODE_OVERLAP_TOKENS: usize = 8;

/// Frames `start..end` of a motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Span {
    /// First frame.
    pub start: usize,
    /// One past the last frame.
    pub end: usize,
}

impl Span {
    /// Frames in the span.
    pub fn frames(&self) -> usize {
        self.end.saturating_sub(self.start)
    }
}

impl std::fmt::Display for Span {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.start, self.end)
    }
}

/// One prompt of a timeline.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    /// The prompt.
    pub text: String,
    /// Its length, frames (a multiple of the rate).
    pub frames: usize,
}

/// A segment's length as a user writes it: `4s` or `2.5s` (seconds, rounded to the nearest whole token), or `80`
/// or `80f` (frames, a multiple of `rate`), as frames at `fps`.
///
/// # Errors
/// What is wrong, in words: an unknown unit, not a number, shorter than one token, frames not on the rate.
pub fn parse_length(s: &str, fps: f32, rate: usize) -> std::result::Result<usize, String> {
    let s = s.trim();
    let number_end = s.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(s.len());
    let (number, unit) = s.split_at(number_end);
    let value: f64 = number.parse().map_err(|_| format!("{s:?} is not a length such as 4s, 2.5s, 80 or 80f"))?;
    let frames = match unit.trim() {
        "s" => {
            let tokens = (value * f64::from(fps) / rate as f64).round();
            if !tokens.is_finite() || tokens < 1.0 {
                return Err(format!("{s} is shorter than one token ({rate} frames, {} s)", rate as f32 / fps));
            }
            tokens as usize * rate
        }
        "" | "f" => {
            if value.fract() != 0.0 {
                return Err(format!("{s} frames is not a whole number of frames"));
            }
            let frames = value as usize;
            if frames == 0 || !frames.is_multiple_of(rate) {
                return Err(format!("{s} frames must be a positive multiple of {rate} (one token)"));
            }
            frames
        }
        other => return Err(format!("unknown unit {other:?} in {s:?}: use s (seconds) or f (frames), e.g. 4s or 80")),
    };
    Ok(frames)
}

/// A segment as a user writes it on the command line: `PROMPT:LENGTH` (the last `:` separates them; see
/// [`parse_length`]).
///
/// # Errors
/// A missing length, an empty prompt, or a bad length.
pub fn parse_segment(s: &str, fps: f32, rate: usize) -> std::result::Result<Segment, String> {
    let (text, length) =
        s.rsplit_once(':').ok_or_else(|| format!("{s:?} is not PROMPT:LENGTH, e.g. \"a person jumps:2s\""))?;
    if text.trim().is_empty() {
        return Err(format!("{s:?} has an empty prompt"));
    }
    Ok(Segment {
        text: text.trim().to_owned(),
        frames: parse_length(length, fps, rate).map_err(|e| format!("{s:?}: {e}"))?,
    })
}

/// The captions of a motion whose frames `span` were regenerated from `text` (`(first frame, caption)` in frame
/// order, as a GIF's titles): the source's before the span, `text` over it, and after it the caption that was
/// running at the span's end (unless one of the source's starts exactly there) and the source's later ones.
/// `frames` is the motion's length.
pub fn edited_captions(source: &[(usize, String)], span: Span, text: &str, frames: usize) -> Vec<(usize, String)> {
    let mut captions: Vec<(usize, String)> = source.iter().filter(|c| c.0 < span.start).cloned().collect();
    captions.push((span.start, text.to_owned()));
    let restarts = source.iter().any(|c| c.0 == span.end);
    if span.end < frames
        && !restarts
        && let Some(running) = source.iter().rev().find(|c| c.0 < span.end)
    {
        captions.push((span.end, running.1.clone()));
    }
    captions.extend(source.iter().filter(|c| c.0 >= span.end).cloned());
    captions
}

/// The captions of a motion continued from its first `prefix` frames with `text`: the source's before `prefix`,
/// then `text`.
pub fn continued_captions(source: &[(usize, String)], prefix: usize, text: &str) -> Vec<(usize, String)> {
    let mut captions: Vec<(usize, String)> = source.iter().filter(|c| c.0 < prefix).cloned().collect();
    captions.push((prefix, text.to_owned()));
    captions
}

/// A timeline file: `[[segments]]` tables, each with `text` and `length` (a string as [`parse_length`] reads, or a
/// number of frames).
///
/// ```toml
/// [[segments]]
/// text = "a person walks forward"
/// length = "4s"
///
/// [[segments]]
/// text = "a person jumps"
/// length = 40
/// ```
///
/// # Errors
/// [`Error::Timeline`] naming the file and what is wrong (unreadable, not TOML of this shape, a bad segment).
pub fn read_timeline(path: &std::path::Path, fps: f32, rate: usize) -> Result<Vec<Segment>> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        segments: Vec<Entry>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Entry {
        text: String,
        length: Length,
    }
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Length {
        Frames(u64),
        Text(String),
    }
    let bad = |problem: String| Error::Timeline { path: path.to_path_buf(), problem };
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot be read: {e}")))?;
    let file: File = toml::from_str(&text).map_err(|e| bad(e.to_string().trim().replace('\n', " ")))?;
    file.segments
        .into_iter()
        .enumerate()
        .map(|(i, e)| {
            let length = match e.length {
                Length::Frames(f) => f.to_string(),
                Length::Text(t) => t,
            };
            if e.text.trim().is_empty() {
                return Err(bad(format!("segment {} has an empty text", i + 1)));
            }
            let frames = parse_length(&length, fps, rate).map_err(|p| bad(format!("segment {}: {p}", i + 1)))?;
            Ok(Segment { text: e.text, frames })
        })
        .collect()
}

/// Where a segment lies in a composed motion, frames of the output.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimelineSegment {
    /// The prompt.
    pub text: String,
    /// First frame.
    pub start: usize,
    /// One past the last frame.
    pub end: usize,
}

/// A composed motion and its timeline (`timeline.json`).
#[derive(Clone, Debug)]
pub struct Composed {
    /// The motion; `sampled` holds all its tokens (no `[PAD]`), possibly more than the model's `N`.
    pub motion: Motion,
    /// The segments, back to back.
    pub segments: Vec<TimelineSegment>,
}

impl<B: Backend> Generator<B> {
    /// The token ids of a motion (features in data units, frames a positive multiple of the rate).
    ///
    /// # Errors
    /// A width other than the model's, or a length that is not a positive multiple of the rate.
    pub fn encode(&self, features: &Features) -> Result<Vec<u32>> {
        let ids = self.vq().encode_motions(&[features], self.device())?.remove(0);
        Ok(ids.into_iter().map(|id| id as u32).collect())
    }

    /// `source` with frames `span` generated from `text`, the rest kept (see the [module](self) for the seam
    /// and the path after the span). The result's `sampled` holds the source's tokens with the span's replaced.
    ///
    /// # Errors
    /// [`Error::Source`] for a source of the wrong width, non-finite, or shorter than one token;
    /// [`Error::Span`] for a span that is empty, outside the source, not on the rate's frames, covering the whole
    /// source, or longer than the model's longest motion; [`Error::EmptyText`]; what the sampler refuses.
    pub fn edit(&self, source: &Features, span: Span, text: &str, config: &SampleConfig) -> Result<Motion> {
        check_text(text)?;
        let usable = self.check_source(source)?;
        let rate = self.rate();
        let bad = |problem: String| Err(Error::Span { span, problem });
        if span.start >= span.end {
            return bad("is empty: END must be after START".into());
        }
        if !span.start.is_multiple_of(rate) || !span.end.is_multiple_of(rate) {
            return bad(format!("must start and end on multiples of {rate} frames (one token each)"));
        }
        if span.end > usable {
            return bad(format!("ends past the source's {usable} frames (of whole tokens)"));
        }
        if span.start == 0 && span.end == usable {
            return bad("covers the whole source: generate a new motion instead".into());
        }
        if span.frames() > self.max_frames() {
            return bad(format!("is longer than the model's longest motion, {} frames", self.max_frames()));
        }
        let tokens = self.encode(&source.slice_frames(0..usable))?;
        let (a, b) = (span.start / rate, span.end / rate);
        let w = tokens.len().min(self.max_tokens());
        // The window of at most N tokens around the span, with as much context on each side as fits.
        let ws = a.saturating_sub((w - (b - a)) / 2).min(tokens.len() - w);
        let known: Vec<(usize, u32)> =
            (0..w).filter(|&p| !(a..b).contains(&(ws + p))).map(|p| (p, tokens[ws + p])).collect();
        let request = SampleRequest { text: text.to_owned(), length: Some(w), known };
        let window = self.sample_batch(std::slice::from_ref(&request), config)?.remove(0);
        let window = &window.ids[..w];
        let decoded = self.decode(window)?;
        let mut features = source.clone();
        let offset = ws * rate;
        splice(&mut features, &decoded, offset, span, span.end < (ws + w) * rate);
        // The span's side of each seam is smoothed; the kept frames stay as they are.
        let (first, end) = (span.start, span.end);
        if first > 0 {
            smooth_seam(&mut features, first, first..(first + SEAM_FRAMES).min(end));
        }
        if end < source.frames() {
            smooth_seam(&mut features, end, end.saturating_sub(SEAM_FRAMES).max(first)..end);
            keep_path(&mut features, source, span, &self.layout());
        }
        let mut all = tokens;
        all[a..b].copy_from_slice(&window[a - ws..b - ws]);
        self.finish(all, features)
    }

    /// `prefix` continued to `frames` frames with motion generated from `text`. A prefix that is not a multiple
    /// of the rate is cut to one (at most `rate − 1` frames dropped at its end); its frames are kept exactly and
    /// the new frames join them by the seam rule of the [module](self). The continuation may be longer than the
    /// model's longest motion: it is generated in windows of `N` tokens, each knowing the tokens before it.
    ///
    /// # Errors
    /// [`Error::Source`] for a bad prefix; [`Error::Length`] unless `frames` is a multiple of the rate longer
    /// than the prefix; [`Error::EmptyText`]; what the sampler refuses.
    pub fn extend(&self, prefix: &Features, frames: usize, text: &str, config: &SampleConfig) -> Result<Motion> {
        check_text(text)?;
        let usable = self.check_source(prefix)?;
        let rate = self.rate();
        if frames <= usable || !frames.is_multiple_of(rate) {
            return Err(Error::Extend { frames, prefix: usable, rate });
        }
        let mut tokens = self.encode(&prefix.slice_frames(0..usable))?;
        let n = self.max_tokens();
        let total = frames / rate;
        let mut round = 0u64;
        while tokens.len() < total {
            let context = tokens.len().min(n / 2);
            let chunk = (total - tokens.len()).min(n - context);
            let start = tokens.len() - context;
            let known: Vec<(usize, u32)> = (0..context).map(|p| (p, tokens[start + p])).collect();
            let request = SampleRequest { text: text.to_owned(), length: Some(context + chunk), known };
            let config = SampleConfig { seed: config.seed.wrapping_add(round), ..config.clone() };
            let window = self.sample_batch(std::slice::from_ref(&request), &config)?.remove(0);
            tokens.extend_from_slice(&window.ids[context..context + chunk]);
            round += 1;
        }
        let decoded = self.decode_long(&tokens)?;
        let mut features = prefix.slice_frames(0..usable);
        features.data.extend(std::iter::repeat_n(0.0, (frames - usable) * prefix.dim));
        splice(&mut features, &decoded, 0, Span { start: usable, end: frames }, false);
        smooth_seam(&mut features, usable, usable..(usable + SEAM_FRAMES).min(frames));
        self.finish(tokens, features)
    }

    /// One motion from a timeline of prompts, of any total length (see the [module](self) for how segments and
    /// transitions are made). The segments lie back to back in the output, in order.
    ///
    /// # Errors
    /// [`Error::Segment`] for an empty prompt or a length that is not a positive multiple of the rate;
    /// [`Error::EmptyTimeline`]; what the sampler refuses.
    pub fn compose(&self, segments: &[Segment], config: &SampleConfig) -> Result<Composed> {
        if segments.is_empty() {
            return Err(Error::EmptyTimeline);
        }
        let rate = self.rate();
        for (index, s) in segments.iter().enumerate() {
            let bad = |problem: String| Err(Error::Segment { index: index + 1, text: s.text.clone(), problem });
            if s.text.trim().is_empty() {
                return bad("has an empty prompt".into());
            }
            if s.frames < rate || !s.frames.is_multiple_of(rate) {
                return bad(format!("is {} frames: it must be a positive multiple of {rate} frames", s.frames));
            }
        }
        // Pass 1: every piece (a segment, or a part of one of at most N tokens) alone, in one batch.
        let n = self.max_tokens();
        let mut pieces: Vec<(usize, usize)> = Vec::new(); // (segment, tokens)
        for (i, s) in segments.iter().enumerate() {
            let mut left = s.frames / rate;
            let parts = left.div_ceil(n);
            for p in 0..parts {
                let len = left / (parts - p);
                pieces.push((i, len));
                left -= len;
            }
        }
        let requests: Vec<SampleRequest> = pieces
            .iter()
            .map(|&(i, len)| SampleRequest { text: segments[i].text.clone(), length: Some(len), known: Vec::new() })
            .collect();
        let sampled = self.sample_batch(&requests, config)?;
        let mut tokens: Vec<u32> = Vec::new();
        let mut starts = Vec::with_capacity(pieces.len());
        for (s, &(_, len)) in sampled.iter().zip(&pieces) {
            starts.push(tokens.len());
            tokens.extend_from_slice(&s.ids[..len]);
        }
        // Pass 2: every transition, with both neighbours known: first the end of each piece from its own prompt,
        // then the start of the next from its own, each batch holding every transition. A transition stays within
        // the right half of the piece before it and the left half of the piece after it, so no two overlap.
        let mut transitions = Vec::new(); // (window start, boundary, window end, left tokens, right tokens)
        for k in 1..pieces.len() {
            let boundary = starts[k];
            let room_left = pieces[k - 1].1 - pieces[k - 1].1 / 2;
            let room_right = pieces[k].1 / 2;
            let hl = TRANSITION_TOKENS.min(room_left.saturating_sub(1));
            let hr = TRANSITION_TOKENS.min(room_right.saturating_sub(1));
            let kl = CONTEXT_TOKENS.min(room_left - hl);
            let kr = CONTEXT_TOKENS.min(room_right - hr);
            transitions.push((k, boundary - hl - kl, boundary, boundary + hr + kr, hl, hr));
        }
        for (round, left_side) in [true, false].into_iter().enumerate() {
            let mut windows = Vec::new();
            for &(k, start, boundary, end, hl, hr) in &transitions {
                let (unknown, piece) =
                    if left_side { (boundary - hl..boundary, k - 1) } else { (boundary..boundary + hr, k) };
                if unknown.is_empty() {
                    continue;
                }
                let known: Vec<(usize, u32)> =
                    (start..end).filter(|g| !unknown.contains(g)).map(|g| (g - start, tokens[g])).collect();
                let text = segments[pieces[piece].0].text.clone();
                windows.push((start, SampleRequest { text, length: Some(end - start), known }));
            }
            if windows.is_empty() {
                continue;
            }
            let requests: Vec<SampleRequest> = windows.iter().map(|(_, r)| r.clone()).collect();
            let config = SampleConfig { seed: config.seed.wrapping_add(1 + round as u64), ..config.clone() };
            for ((start, request), s) in windows.iter().zip(self.sample_batch(&requests, &config)?) {
                let len = request.length.unwrap_or(0);
                tokens[*start..start + len].copy_from_slice(&s.ids[..len]);
            }
        }
        let mut features = self.decode_long(&tokens)?;
        for &start in &starts[1..] {
            let b = start * rate;
            smooth_seam(&mut features, b, b.saturating_sub(SEAM_FRAMES)..b + SEAM_FRAMES);
        }
        let mut timeline = Vec::with_capacity(segments.len());
        let mut at = 0;
        for s in segments {
            timeline.push(TimelineSegment { text: s.text.clone(), start: at, end: at + s.frames });
            at += s.frames;
        }
        Ok(Composed { motion: self.finish(tokens, features)?, segments: timeline })
    }

    /// Decodes a token sequence of any length: at once when it fits the model's `N` tokens, else in windows of
    /// `N` tokens that overlap by [`DECODE_OVERLAP_TOKENS`], crossfaded linearly over the overlap.
    ///
    /// # Errors
    /// As [`decode`](Self::decode).
    pub fn decode_long(&self, tokens: &[u32]) -> Result<Features> {
        let n = self.max_tokens();
        if tokens.len() <= n {
            return self.decode(tokens);
        }
        let (rate, overlap) = (self.rate(), DECODE_OVERLAP_TOKENS.min(n / 2));
        let hop = n - overlap;
        let mut starts: Vec<usize> = (0..).map(|k| k * hop).take_while(|&s| s + n < tokens.len()).collect();
        starts.push(tokens.len() - n);
        let ids: Vec<Vec<usize>> =
            starts.iter().map(|&s| tokens[s..s + n].iter().map(|&t| t as usize).collect()).collect();
        let windows = self.decode_batch(&ids)?;
        let dim = windows[0].dim;
        let mut out = Features { dim, data: vec![0.0; tokens.len() * rate * dim] };
        let mut filled = 0; // frames written so far
        for (&s, window) in starts.iter().zip(&windows) {
            let first = s * rate;
            for t in first..first + n * rate {
                let row = window.row(t - first);
                let dst = &mut out.data[t * dim..(t + 1) * dim];
                if t < filled {
                    // Overlap with the previous window: blend from it to this one.
                    let w = (t - first + 1) as f32 / (filled - first + 1) as f32;
                    for (d, &v) in dst.iter_mut().zip(row) {
                        *d = (1.0 - w) * *d + w * v;
                    }
                } else {
                    dst.copy_from_slice(row);
                }
            }
            filled = first + n * rate;
        }
        Ok(out)
    }

    /// Checks a source motion; returns its frames that make whole tokens.
    fn check_source(&self, source: &Features) -> Result<usize> {
        let dim = self.layout().dim();
        if source.dim != dim {
            return Err(Error::Source(format!("has {} values per frame; the model's motions have {dim}", source.dim)));
        }
        if let Some(i) = source.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::Source(format!("holds a non-finite value ({}) at frame {}", source.data[i], i / dim)));
        }
        let usable = source.frames() / self.rate() * self.rate();
        if usable == 0 {
            return Err(Error::Source(format!(
                "has {} frames, fewer than one token ({} frames)",
                source.frames(),
                self.rate()
            )));
        }
        Ok(usable)
    }

    /// A motion from all its tokens and its features.
    fn finish(&self, tokens: Vec<u32>, features: Features) -> Result<Motion> {
        let joints = self.joints(&features)?;
        Ok(Motion { sampled: Sampled { ids: tokens.clone(), tokens }, features, joints })
    }
}

/// Frames on each side of a seam that `smooth_seam` may change (one token's worth three times).
pub const SEAM_FRAMES: usize = 12;

/// The seam smoother: frames `free` around `seam` replaced by the curve closest to them whose second differences
/// are smallest, every other frame held as it is (a Whittaker smoother with fixed ends, per feature channel):
/// minimise `Σ_t (x[t−1] − 2x[t] + x[t+1])² + Σ_{t ∈ free} λ_t (x[t] − y[t])²` over `x[free]`, where `y` are the
/// features as they were and the first sum runs over every frame whose stencil touches `free`. `λ_t` grows with
/// the distance from the seam, `(d/SEAM_FRAMES)⁴`: at the seam the curve is as smooth as the held frames allow,
/// and it returns to the features away from it. Held frames beside `free` keep their values, and the curve
/// leaves them with their velocity, so no joint jumps or jerks where kept and new frames meet.
fn smooth_seam(features: &mut Features, seam: usize, free: std::ops::Range<usize>) {
    let (dim, frames) = (features.dim, features.frames());
    let free = free.start..free.end.min(frames);
    let n = free.len();
    if n == 0 || frames < 3 {
        return;
    }
    // Rows of the second differences whose stencil touches a free frame (centres 1..frames − 1).
    let centres = free.start.saturating_sub(1).max(1)..(free.end + 1).min(frames - 1);
    let lambda: Vec<f64> = free
        .clone()
        .map(|t| {
            let d = (t as f64 - seam as f64 + 0.5).abs() + 0.5;
            (d / SEAM_FRAMES as f64).powi(4)
        })
        .collect();
    // A = MᵀM + Λ (n × n), the same for every channel.
    let mut a = vec![0.0f64; n * n];
    for (i, l) in lambda.iter().enumerate() {
        a[i * n + i] += l;
    }
    let stencil = |t: usize| [(t - 1, 1.0f64), (t, -2.0), (t + 1, 1.0)];
    for t in centres.clone() {
        let cols: Vec<(usize, f64)> =
            stencil(t).into_iter().filter(|(u, _)| free.contains(u)).map(|(u, w)| (u - free.start, w)).collect();
        for &(i, wi) in &cols {
            for &(j, wj) in &cols {
                a[i * n + j] += wi * wj;
            }
        }
    }
    // Cholesky factor of A (symmetric positive definite: Λ > 0).
    let mut l = vec![0.0f64; n * n];
    for i in 0..n {
        for j in 0..=i {
            let sum: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            l[i * n + j] =
                if i == j { (a[i * n + i] - sum).max(1e-12).sqrt() } else { (a[i * n + j] - sum) / l[j * n + j] };
        }
    }
    for c in 0..dim {
        // Channel c is read before it is written, and the others are not touched, so no copy is needed.
        let y = |t: usize| f64::from(features.data[t * dim + c]);
        // b = Λy − Mᵀ(the held frames' part of each row).
        let mut b: Vec<f64> = free.clone().zip(&lambda).map(|(t, l)| l * y(t)).collect();
        for t in centres.clone() {
            let held: f64 = stencil(t).into_iter().filter(|(u, _)| !free.contains(u)).map(|(u, w)| w * y(u)).sum();
            for (u, w) in stencil(t) {
                if free.contains(&u) {
                    b[u - free.start] -= w * held;
                }
            }
        }
        // L z = b, Lᵀ x = z.
        for i in 0..n {
            let sum: f64 = (0..i).map(|k| l[i * n + k] * b[k]).sum();
            b[i] = (b[i] - sum) / l[i * n + i];
        }
        for i in (0..n).rev() {
            let sum: f64 = (i + 1..n).map(|k| l[k * n + i] * b[k]).sum();
            b[i] = (b[i] - sum) / l[i * n + i];
        }
        for (t, x) in free.clone().zip(b) {
            features.data[t * dim + c] = x as f32;
        }
    }
}

/// Writes frames `span` of `decoded` (whose frame 0 is frame `offset` of `out`) into `out`, with the seam rule:
/// the residuals `out − decoded` at the kept frame before the span and (when `right` and there is one) after it,
/// blended linearly across the span.
fn splice(out: &mut Features, decoded: &Features, offset: usize, span: Span, right: bool) {
    let dim = out.dim;
    let residual = |out: &Features, t: usize| -> Vec<f32> {
        out.row(t).iter().zip(decoded.row(t - offset)).map(|(s, d)| s - d).collect()
    };
    let zero = vec![0.0; dim];
    let left = if span.start > offset { residual(out, span.start - 1) } else { zero.clone() };
    let right = if right && span.end < out.frames() { residual(out, span.end) } else { zero };
    let n = span.frames() as f32 + 1.0;
    for t in span.start..span.end {
        let w = (t - span.start + 1) as f32 / n;
        let src = decoded.row(t - offset);
        let dst = &mut out.data[t * dim..(t + 1) * dim];
        for c in 0..dim {
            dst[c] = src[c] + (1.0 - w) * left[c] + w * right[c];
        }
    }
}

/// Corrects the root motion of `span` in `out` so that it turns and travels as `source`'s span does: the frames
/// after the span then keep their place (see the [module](self)).
fn keep_path(out: &mut Features, source: &Features, span: Span, layout: &MotionLayout) {
    let (rv, lv) = (layout.root_rot_vel().start, layout.root_lin_vel().start);
    let dim = out.dim;
    // A correction spread with weights that vanish towards the span's ends (a Hann window over it, summing to 1),
    // so the velocities stay continuous across the seams.
    let n = span.frames() as f64;
    let hann: Vec<f64> =
        (0..span.frames()).map(|i| (std::f64::consts::PI * (i as f64 + 0.5) / n).sin().powi(2)).collect();
    let sum: f64 = hann.iter().sum();
    let weights: Vec<f64> = hann.iter().map(|w| w / sum).collect();
    // The turn: frame t's rotation velocity turns the root between frames t and t + 1.
    let turn = |f: &Features| (span.start..span.end).map(|t| f64::from(f.row(t)[rv])).sum::<f64>();
    let delta = turn(source) - turn(out);
    for (t, w) in (span.start..span.end).zip(&weights) {
        out.data[t * dim + rv] = (f64::from(out.data[t * dim + rv]) + delta * w) as f32;
    }
    // The displacement: frame t's linear velocity, in the facing after frame t's turn, moves the root to t + 1.
    let before: f64 = (0..span.start).map(|t| f64::from(source.row(t)[rv])).sum();
    let travel = |f: &Features| {
        let mut angle = before;
        let mut d = [0.0f64; 3];
        let mut facings = Vec::with_capacity(span.frames());
        for t in span.start..span.end {
            angle += f64::from(f.row(t)[rv]);
            let q = [angle.cos(), 0.0, angle.sin(), 0.0];
            let row = f.row(t);
            d = quat::add(d, quat::qrot(quat::qinv(q), [f64::from(row[lv]), 0.0, f64::from(row[lv + 1])]));
            facings.push(q);
        }
        (d, facings)
    };
    let (want, _) = travel(source);
    let (have, facings) = travel(out);
    let missing = quat::sub(want, have);
    for ((t, q), w) in (span.start..span.end).zip(facings).zip(&weights) {
        // The local velocity `c` whose world step qrot(qinv(q), c) is this frame's share of what is missing.
        let c = quat::qrot(q, quat::scale(missing, *w));
        out.data[t * dim + lv] = (f64::from(out.data[t * dim + lv]) + c[0]) as f32;
        out.data[t * dim + lv + 1] = (f64::from(out.data[t * dim + lv + 1]) + c[2]) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A jittery ramp with a velocity kink at frame 20, as a decoded span placed after kept frames.
    fn kinked(frames: usize) -> Features {
        let data = (0..frames)
            .flat_map(|t| {
                let x = t as f32;
                let base = if t < 20 { 0.01 * x } else { 0.2 + 0.05 * (x - 20.0) };
                let jitter = if t >= 20 { 0.02 * if t % 2 == 0 { 1.0 } else { -1.0 } } else { 0.0 };
                [base + jitter, -base]
            })
            .collect();
        Features { dim: 2, data }
    }

    fn largest_second_difference(f: &Features, range: std::ops::Range<usize>) -> f32 {
        range
            .flat_map(|t| (0..f.dim).map(move |c| (t, c)))
            .map(|(t, c)| (f.row(t - 1)[c] - 2.0 * f.row(t)[c] + f.row(t + 1)[c]).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn the_seam_smoother_keeps_held_frames_and_takes_the_jerk_out() {
        let before = kinked(60);
        let mut after = before.clone();
        smooth_seam(&mut after, 20, 20..20 + SEAM_FRAMES);
        for t in (0..20).chain(20 + SEAM_FRAMES..60) {
            assert_eq!(after.row(t), before.row(t), "frame {t} is held");
        }
        let (was, is) = (largest_second_difference(&before, 19..26), largest_second_difference(&after, 19..26));
        assert!(is < 0.25 * was, "the largest second difference near the seam falls from {was} to {is}");
        // Away from the seam the curve returns to the features.
        let end = 20 + SEAM_FRAMES - 1;
        assert!((after.row(end)[0] - before.row(end)[0]).abs() < 0.05, "{:?} {:?}", after.row(end), before.row(end));
        // A smooth line is left as it is.
        let line = Features { dim: 1, data: (0..40).map(|t| 0.1 * t as f32).collect() };
        let mut smoothed = line.clone();
        smooth_seam(&mut smoothed, 10, 4..28);
        for (a, b) in smoothed.data.iter().zip(&line.data) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn captions_follow_an_edit_and_a_continuation() {
        let c = |v: &[(usize, &str)]| v.iter().map(|(f, t)| (*f, (*t).to_owned())).collect::<Vec<_>>();
        let source = c(&[(0, "walk"), (60, "jump"), (100, "sit")]);
        let edit = |start, end| edited_captions(&source, Span { start, end }, "wave", 160);
        assert_eq!(edit(40, 80), c(&[(0, "walk"), (40, "wave"), (80, "jump"), (100, "sit")]));
        assert_eq!(edit(0, 40), c(&[(0, "wave"), (40, "walk"), (60, "jump"), (100, "sit")]));
        // A caption of the source that starts where the span ends is the one that runs on.
        assert_eq!(edit(40, 60), c(&[(0, "walk"), (40, "wave"), (60, "jump"), (100, "sit")]));
        assert_eq!(edit(120, 160), c(&[(0, "walk"), (60, "jump"), (100, "sit"), (120, "wave")]));
        assert_eq!(continued_captions(&source, 80, "run"), c(&[(0, "walk"), (60, "jump"), (80, "run")]));
    }

    #[test]
    fn lengths_read_seconds_and_frames() {
        assert_eq!(parse_length("4s", 20.0, 4), Ok(80));
        assert_eq!(parse_length("2.2s", 20.0, 4), Ok(44), "44 frames are 11 tokens");
        assert_eq!(parse_length("2.3s", 20.0, 4), Ok(48), "46 frames round to 12 tokens");
        assert_eq!(parse_length(" 80 ", 20.0, 4), Ok(80));
        assert_eq!(parse_length("80f", 20.0, 4), Ok(80));
        assert_eq!(parse_length("0.1s", 20.0, 4), Ok(4), "two frames round up to one token");
        for (bad, expected) in [
            ("4m", "unknown unit \"m\""),
            ("four", "not a length"),
            ("0.05s", "shorter than one token"),
            ("82", "multiple of 4"),
            ("0", "multiple of 4"),
            ("2.5f", "whole number"),
        ] {
            let e = parse_length(bad, 20.0, 4).unwrap_err();
            assert!(e.contains(expected), "{bad}: {e}");
        }
    }

    #[test]
    fn segments_split_at_the_last_colon() {
        let s = parse_segment("a person walks: then stops:3s", 20.0, 4).unwrap();
        assert_eq!(s, Segment { text: "a person walks: then stops".into(), frames: 60 });
        assert!(parse_segment("a person walks", 20.0, 4).unwrap_err().contains("PROMPT:LENGTH"));
        assert!(parse_segment(" :2s", 20.0, 4).unwrap_err().contains("empty prompt"));
        assert!(parse_segment("a person jumps:2x", 20.0, 4).unwrap_err().contains("unknown unit"));
    }

    #[test]
    fn timeline_files_name_the_file_and_the_segment() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("timeline.toml");
        let write = |text: &str| std::fs::write(&path, text).unwrap();
        write(
            "[[segments]]\ntext = \"a person walks\"\nlength = \"4s\"\n\n[[segments]]\ntext = \"a person jumps\"\nlength = 40\n",
        );
        let segments = read_timeline(&path, 20.0, 4).unwrap();
        assert_eq!(segments.iter().map(|s| s.frames).collect::<Vec<_>>(), [80, 40]);
        assert_eq!(segments[1].text, "a person jumps");
        write("[[segments]]\ntext = \"a person walks\"\nlength = \"4 parsecs\"\n");
        let e = read_timeline(&path, 20.0, 4).unwrap_err().to_string();
        assert!(e.contains("timeline.toml") && e.contains("segment 1") && e.contains("unknown unit"), "{e}");
        write("[[segments]]\nprompt = \"a person walks\"\n");
        let e = read_timeline(&path, 20.0, 4).unwrap_err().to_string();
        assert!(e.contains("timeline.toml") && e.contains("prompt"), "{e}");
        let e = read_timeline(&dir.path().join("none.toml"), 20.0, 4).unwrap_err().to_string();
        assert!(e.contains("none.toml") && e.contains("cannot be read"), "{e}");
    }
}
