//! Editing with the shipped model (`models/default`): the exact-frames rule, the path after an edited span, the
//! seam rule, continuation past the model's longest motion, composed timelines, and bad input.

use std::sync::OnceLock;

use m2dm_core::Features;
use m2dm_pipeline::edit::Span;
use m2dm_pipeline::{Error, SampleConfig, Segment};

use crate::shipped as generator;

fn config(seed: u64) -> SampleConfig {
    SampleConfig { steps: Some(10), seed, ..SampleConfig::default() }
}

/// A 120-frame source motion, generated.
fn source() -> &'static Features {
    static SOURCE: OnceLock<Features> = OnceLock::new();
    SOURCE.get_or_init(|| generator().generate("a person walks forward", Some(120), &config(1)).unwrap().features)
}

fn max_abs_diff(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    a.iter().zip(b).flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs())).fold(0.0, f32::max)
}

#[test]
fn an_edit_keeps_every_frame_outside_its_span() {
    let g = generator();
    let src = source();
    let span = Span { start: 40, end: 80 };
    let edited = g.edit(src, span, "a person jumps", &config(2)).unwrap();
    let dim = src.dim;
    assert_eq!(edited.features.frames(), src.frames());
    for t in (0..span.start).chain(span.end..src.frames()) {
        assert_eq!(edited.features.row(t), src.row(t), "frame {t} outside the span changed");
    }
    assert_ne!(
        &edited.features.data[span.start * dim..span.end * dim],
        &src.data[span.start * dim..span.end * dim],
        "the span was not regenerated"
    );
    // Joints: the prefix to the bit, the frames after the span (whose root depends on the span's path) to 1e-5 m.
    let joints = g.joints(src).unwrap();
    let j = joints.joints;
    assert_eq!(edited.joints.positions[..span.start * j], joints.positions[..span.start * j]);
    let after = max_abs_diff(&edited.joints.positions[span.end * j..], &joints.positions[span.end * j..]);
    assert!(after <= 1e-5, "the frames after the span moved by {after} m");
    // Tokens: the source's outside the span.
    let tokens = g.encode(src).unwrap();
    let (a, b) = (span.start / g.rate(), span.end / g.rate());
    assert_eq!(edited.sampled.tokens.len(), tokens.len());
    assert_eq!(edited.sampled.tokens[..a], tokens[..a]);
    assert_eq!(edited.sampled.tokens[b..], tokens[b..]);
}

#[test]
fn an_edit_joins_its_neighbours_without_a_jump() {
    let g = generator();
    let src = source();
    let span = Span { start: 40, end: 80 };
    let edited = g.edit(src, span, "a person jumps", &config(2)).unwrap();
    // The step across each seam is no larger than the largest frame-to-frame step inside the span: the VQ-VAE's
    // reconstruction error, which would otherwise show as a jump at the seam, is carried into the span.
    let j = edited.joints.joints;
    let step = |t: usize| {
        let p = &edited.joints.positions;
        max_abs_diff(&p[t * j..(t + 1) * j], &p[(t + 1) * j..(t + 2) * j])
    };
    let inside = (span.start..span.end - 1).map(step).fold(0.0, f32::max);
    for seam in [span.start - 1, span.end - 1] {
        assert!(step(seam) <= inside * 1.5 + 1e-3, "a jump of {} m at frame {seam} (inside: {inside} m)", step(seam));
    }
}

#[test]
fn a_motion_continues_past_the_longest_the_model_makes() {
    let g = generator();
    let src = source();
    let frames = g.max_frames() + 60;
    let long = g.extend(src, frames, "a person runs", &config(3)).unwrap();
    assert_eq!(long.features.frames(), frames);
    assert_eq!(long.sampled.tokens.len(), frames / g.rate());
    assert_eq!(long.features.data[..src.data.len()], src.data[..], "the prefix changed");
    assert!(long.features.data.iter().all(|v| v.is_finite()));
    let tokens = g.encode(src).unwrap();
    assert_eq!(long.sampled.tokens[..tokens.len()], tokens[..]);
}

#[test]
fn a_timeline_longer_than_the_model_makes_one_continuous_motion() {
    let g = generator();
    let segments = [
        Segment { text: "a person walks forward".into(), frames: 80 },
        Segment { text: "a person jumps".into(), frames: 40 },
        Segment { text: "a person sits down".into(), frames: 200 },
    ];
    let composed = g.compose(&segments, &config(4)).unwrap();
    assert_eq!(composed.motion.frames(), 320);
    assert_eq!(composed.motion.sampled.tokens.len(), 320 / g.rate());
    let spans: Vec<(usize, usize)> = composed.segments.iter().map(|s| (s.start, s.end)).collect();
    assert_eq!(spans, [(0, 80), (80, 120), (120, 320)]);
    assert_eq!(composed.segments[1].text, "a person jumps");
    let j = composed.motion.joints.joints;
    let p = &composed.motion.joints.positions;
    // No frame-to-frame step of any joint is a teleport (more than 20 cm in 1/20 s).
    for t in 0..composed.motion.frames() - 1 {
        let d = max_abs_diff(&p[t * j..(t + 1) * j], &p[(t + 1) * j..(t + 2) * j]);
        assert!(d < 0.2, "a jump of {d} m between frames {t} and {}", t + 1);
    }
    // The same timeline and seed give the same motion.
    let again = g.compose(&segments, &config(4)).unwrap();
    assert_eq!(again.motion.sampled.tokens, composed.motion.sampled.tokens);

    // A source longer than the model's window edits in a window around the span.
    let long = &composed.motion;
    let span = Span { start: 200, end: 240 };
    let edited = g.edit(&long.features, span, "a person waves", &config(5)).unwrap();
    let d = long.features.dim;
    assert_eq!(edited.features.data[..200 * d], long.features.data[..200 * d]);
    assert_eq!(edited.features.data[240 * d..], long.features.data[240 * d..]);
    assert_ne!(edited.features.data[200 * d..240 * d], long.features.data[200 * d..240 * d]);
    let after = max_abs_diff(&edited.joints.positions[240 * j..], &long.joints.positions[240 * j..]);
    assert!(after <= 1e-5, "the frames after the span moved by {after} m");
}

#[test]
fn a_long_sequence_decodes_in_crossfaded_windows() {
    let g = generator();
    let n = g.max_tokens();
    let tokens: Vec<u32> = (0..2 * n + 5).map(|i| (i % g.codebook_size()) as u32).collect();
    let long = g.decode_long(&tokens).unwrap();
    assert_eq!(long.frames(), tokens.len() * g.rate());
    // The first window alone decodes the first frames as the whole does, up to the first overlap.
    let first = g.decode(&tokens[..n]).unwrap();
    let clean = (n - m2dm_pipeline::edit::DECODE_OVERLAP_TOKENS) * g.rate() * long.dim;
    assert_eq!(long.data[..clean], first.data[..clean]);
}

#[test]
fn bad_edits_are_refused_with_what_is_wrong() {
    let g = generator();
    let src = source();
    let text = "a person jumps";
    let edit = |span: Span| g.edit(src, span, text, &config(0)).unwrap_err().to_string();
    let cases = [
        (Span { start: 40, end: 40 }, "is empty"),
        (Span { start: 41, end: 80 }, "multiples of 4"),
        (Span { start: 40, end: 124 }, "ends past the source's 120 frames"),
        (Span { start: 0, end: 120 }, "covers the whole source"),
    ];
    for (span, expected) in cases {
        let e = edit(span);
        assert!(e.contains(&format!("span {span}")) && e.contains(expected), "{span}: {e}");
    }
    let span = Span { start: 40, end: 80 };
    assert!(matches!(g.edit(src, span, "  ", &config(0)), Err(Error::EmptyText)));
    let mut nan = src.clone();
    nan.data[5 * src.dim + 3] = f32::NAN;
    let e = g.edit(&nan, span, text, &config(0)).unwrap_err().to_string();
    assert!(e.contains("non-finite") && e.contains("frame 5"), "{e}");
    let narrow = Features::new(7, vec![0.0; 7 * 40]).unwrap();
    let e = g.edit(&narrow, span, text, &config(0)).unwrap_err().to_string();
    assert!(e.contains("has 7 values per frame"), "{e}");
    let short = src.slice_frames(0..3);
    let e = g.extend(&short, 40, text, &config(0)).unwrap_err().to_string();
    assert!(e.contains("fewer than one token"), "{e}");
    let e = g.extend(src, 120, text, &config(0)).unwrap_err().to_string();
    assert!(e.contains("longer than the prefix"), "{e}");
    let e = g.extend(src, 130, text, &config(0)).unwrap_err().to_string();
    assert!(e.contains("multiple of 4"), "{e}");
}

#[test]
fn bad_timelines_are_refused_naming_the_segment() {
    let g = generator();
    assert!(matches!(g.compose(&[], &config(0)), Err(Error::EmptyTimeline)));
    let walk = Segment { text: "a person walks".into(), frames: 40 };
    for (bad, expected) in [
        (Segment { text: "a person jumps".into(), frames: 2 }, "positive multiple of 4"),
        (Segment { text: "a person jumps".into(), frames: 42 }, "positive multiple of 4"),
        (Segment { text: " ".into(), frames: 40 }, "empty prompt"),
    ] {
        let e = g.compose(&[walk.clone(), bad], &config(0)).unwrap_err().to_string();
        assert!(e.starts_with("segment 2") && e.contains(expected), "{e}");
    }
}
