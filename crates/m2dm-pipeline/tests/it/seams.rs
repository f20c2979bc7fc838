//! How smooth the seams of edits and composed timelines are, with the shipped model: the largest joint
//! acceleration within 4 frames of a seam, against the model's own motion away from seams, and beside the 99th
//! percentile of frame-to-frame joint accelerations over real motions (40 clips of the synthetic test split the
//! shipped model was evaluated on). The figures are printed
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

/// The seams add nothing rougher than the model's own motion: the largest acceleration near a seam is at most the
/// largest of the unedited generated motion (edits) or of the composed motion away from its seams (compose).
/// The real motions' 99th percentile is printed beside them: the shipped model's own motion exceeds it
/// (README says by how much), so it is not the bar here.
#[test]
#[ignore = "heavy (26 s unoptimised, many edits and compositions): scripts/test.sh --heavy runs it; the edit \
            tests check each kind of seam's continuity"]
fn seams_are_no_rougher_than_the_models_own_motion() {
    let g = crate::shipped();
    let p99 = real_p99();
    let config = |seed| SampleConfig { steps: Some(25), seed, ..SampleConfig::default() };
    let mm = |v: f32| format!("{:.1}", 1000.0 * v);
    let span = Span { start: 60, end: 100 };
    for seed in 0..3 {
        let source = g.generate("a person walks forward", Some(160), &config(100 + seed)).unwrap();
        let edited = g.edit(&source.features, span, "a person jumps", &config(seed)).unwrap();
        let near = near_seams(&edited.joints, &[span.start, span.end]);
        let own = largest(&source.joints, 1..source.frames() - 1);
        println!(
            "edit, seed {seed}: near the seams {} mm/frame², the unedited motion at most {} (at the same frames {}); \
             real motions' 99th percentile {}",
            mm(near),
            mm(own),
            mm(near_seams(&source.joints, &[span.start, span.end])),
            mm(p99)
        );
        assert!(near <= own, "seed {seed}: an edit's seam is rougher ({near} m/frame²) than the motion ({own})");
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
        println!(
            "compose, seed {seed}: near the transitions {} mm/frame², elsewhere at most {}; real motions' 99th \
             percentile {}",
            mm(near),
            mm(away),
            mm(p99)
        );
        assert!(near <= away, "seed {seed}: a transition is rougher ({near} m/frame²) than the motion ({away})");
    }
}
