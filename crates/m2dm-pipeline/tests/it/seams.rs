//! How smooth the seams of edits and composed timelines are, with the shipped model: the largest joint
//! acceleration within 4 frames of a seam, against the 99th percentile of frame-to-frame joint accelerations over
//! real motions (40 clips of the synthetic test split the shipped model was evaluated on). The figures are printed
//! (`cargo test -p m2dm-pipeline --test it seams -- --nocapture`); README quotes them.

use m2dm_core::kinematics::recover_from_ric;
use m2dm_core::synth::{SynthConfig, generate_clip, splits};
use m2dm_core::{Joints, MotionLayout};
use m2dm_pipeline::edit::Span;
use m2dm_pipeline::{SampleConfig, Segment};

/// Frames either side of a seam whose accelerations count.
const NEAR: usize = 4;

/// `|p(t+1) − 2p(t) + p(t−1)|` of every joint at frame `t` (metres per frame²).
fn accelerations(joints: &Joints, t: usize) -> impl Iterator<Item = f32> + '_ {
    let j = joints.joints;
    let p = &joints.positions;
    (0..j).map(move |k| {
        let (a, b, c) = (p[(t - 1) * j + k], p[t * j + k], p[(t + 1) * j + k]);
        (0..3).map(|i| (c[i] - 2.0 * b[i] + a[i]).powi(2)).sum::<f32>().sqrt()
    })
}

/// The largest acceleration within [`NEAR`] frames of any of `seams` (the first frame after each seam).
fn near_seams(joints: &Joints, seams: &[usize]) -> f32 {
    let frames = joints.frames();
    seams
        .iter()
        .flat_map(|&s| s.saturating_sub(NEAR).max(1)..(s + NEAR).min(frames - 1))
        .flat_map(|t| accelerations(joints, t).collect::<Vec<_>>())
        .fold(0.0, f32::max)
}

/// The largest acceleration within [`NEAR`] frames of `span`'s seams at the frames whose stencil (`t − 1..=t + 1`)
/// holds a frame of the span: what the seam method controls (the others are the source's own, unchanged).
fn near_span_seams(joints: &Joints, span: Span) -> f32 {
    let frames = joints.frames();
    [span.start, span.end]
        .into_iter()
        .flat_map(|s| s.saturating_sub(NEAR).max(1)..(s + NEAR).min(frames - 1))
        .filter(|&t| t + 1 >= span.start && t < span.end + 1)
        .flat_map(|t| accelerations(joints, t).collect::<Vec<_>>())
        .fold(0.0, f32::max)
}

fn real_p99() -> f32 {
    let config = SynthConfig::default();
    let [_, _, test] = splits(&config).unwrap();
    let mut all: Vec<f32> = Vec::new();
    for &i in test.iter().take(40) {
        let features = generate_clip(&config, i).unwrap().features().unwrap();
        let joints = recover_from_ric(&features, &MotionLayout::HUMANML3D).unwrap();
        for t in 1..joints.frames() - 1 {
            all.extend(accelerations(&joints, t));
        }
    }
    all.sort_by(f32::total_cmp);
    all[(all.len() as f64 * 0.99) as usize]
}

/// The largest acceleration over frames `range`.
fn largest(joints: &Joints, range: std::ops::Range<usize>) -> f32 {
    range.flat_map(|t| accelerations(joints, t).collect::<Vec<_>>()).fold(0.0, f32::max)
}

/// Seams are smooth, by the bar: near a seam, joint accelerations stay within the 99th percentile of real
/// motions' frame-to-frame accelerations.
/// - Edits of real (synthetic) test clips: at every frame within [`NEAR`] of a seam whose acceleration involves a
///   new frame (the others are the clip's own, unchanged).
/// - Compose: at every frame within [`NEAR`] of a transition.
///
/// Edits of generated motion are held to the same bar at the new frames; their kept frames near a seam are the
/// model's own motion, often rougher than real motion (printed beside them).
#[test]
#[ignore = "heavy (26 s unoptimised, many edits and compositions): scripts/test.sh --heavy runs it; the edit \
            tests check each kind of seam's continuity"]
fn seams_are_as_smooth_as_real_motion() {
    let g = crate::shipped();
    let p99 = real_p99();
    let config = |seed| SampleConfig { steps: Some(25), seed, ..SampleConfig::default() };
    let mm = |v: f32| format!("{:.1}", 1000.0 * v);
    println!("real motions' 99th percentile: {} mm/frame²", mm(p99));

    let synth = SynthConfig::default();
    let [_, _, test] = splits(&synth).unwrap();
    let clips: Vec<usize> =
        test.iter().copied().filter(|&i| generate_clip(&synth, i).unwrap().joints.frames() >= 120).take(6).collect();
    let span = Span { start: 40, end: 80 };
    for (k, &i) in clips.iter().enumerate() {
        let features = generate_clip(&synth, i).unwrap().features().unwrap();
        let features = features.slice_frames(0..features.frames() / 4 * 4);
        let edited = g.edit(&features, span, "a person jumps", &config(k as u64)).unwrap();
        let new_frames = near_span_seams(&edited.joints, span);
        let clip = recover_from_ric(&features, &MotionLayout::HUMANML3D).unwrap();
        println!(
            "edit of real clip {i}: near the seams {} mm/frame² where a new frame is involved (all frames near them {}, \
             the clip itself there {})",
            mm(new_frames),
            mm(near_seams(&edited.joints, &[span.start, span.end])),
            mm(near_seams(&clip, &[span.start, span.end]))
        );
        assert!(
            new_frames <= p99,
            "clip {i}: an edit's seam ({new_frames} m/frame²) is rougher than real motion ({p99})"
        );
        // Continued from frame 80: the seam's new frames are 80 on.
        let continued = g.extend(&features.slice_frames(0..80), 160, "a person jumps", &config(k as u64)).unwrap();
        // Frames 79 on involve a new frame.
        let seam = largest(&continued.joints, 79..80 + NEAR);
        println!("continuation of real clip {i} from frame 80: near the seam {} mm/frame²", mm(seam));
        assert!(seam <= p99, "clip {i}: a continuation's seam ({seam} m/frame²) is rougher than real motion ({p99})");
    }

    let span = Span { start: 60, end: 100 };
    for seed in 0..3 {
        let source = g.generate("a person walks forward", Some(160), &config(100 + seed)).unwrap();
        let edited = g.edit(&source.features, span, "a person jumps", &config(seed)).unwrap();
        let new_frames = near_span_seams(&edited.joints, span);
        let own = largest(&source.joints, 1..source.frames() - 1);
        println!(
            "edit of generated motion, seed {seed}: near the seams {} mm/frame² where a new frame is involved (all \
             frames near them {}, the unedited motion there {}, anywhere at most {})",
            mm(new_frames),
            mm(near_seams(&edited.joints, &[span.start, span.end])),
            mm(near_seams(&source.joints, &[span.start, span.end])),
            mm(own)
        );
        assert!(new_frames <= p99, "seed {seed}: an edit's seam ({new_frames} m/frame²) is rougher than real motion");
    }

    let segments = [
        Segment { text: "a person walks forward".into(), frames: 80 },
        Segment { text: "a person jumps".into(), frames: 40 },
        Segment { text: "a person sits down".into(), frames: 60 },
    ];
    for seed in 0..3 {
        let c = g.compose(&segments, &config(seed)).unwrap();
        let joints = &c.motion.joints;
        let near = near_seams(joints, &[80, 120]);
        let away = [1..80 - NEAR, 80 + NEAR..120 - NEAR, 120 + NEAR..joints.frames() - 1]
            .into_iter()
            .map(|range| largest(joints, range))
            .fold(0.0, f32::max);
        println!("compose, seed {seed}: near the transitions {} mm/frame², elsewhere at most {}", mm(near), mm(away));
        assert!(near <= p99, "seed {seed}: a transition ({near} m/frame²) is rougher than real motion ({p99})");
    }
}
