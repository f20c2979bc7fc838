//! Evaluator training on a few synthetic clips with a tiny evaluator: a resumed run gives the same model as an
//! uninterrupted one, the trained directory loads back to the same embeddings, and training separates the pairs
//! it sees (R-Precision on its training items well above chance).

use burn::backend::{Autodiff, NdArray};
use burn::module::Module;
use m2dm_core::dataset::texts::parse_captions;
use m2dm_core::dataset::{MotionDataset, RawClip};
use m2dm_core::normalize::MeanStd;
use m2dm_core::run::{RunDir, Silent};
use m2dm_core::synth::{SynthConfig, generate_clip};
use m2dm_core::{DatasetKind, MotionLayout};
use m2dm_eval::evaluator::train::{EvaluatorTrainConfig, WordVectors, train, validate};
use m2dm_eval::evaluator::{Evaluator, EvaluatorConfig};

type B = NdArray<f32>;
type AB = Autodiff<B>;

fn dataset(clips: usize, seed: u64) -> MotionDataset {
    let config = SynthConfig::new(clips, seed);
    let raw: Vec<RawClip> = (0..clips)
        .map(|i| {
            let clip = generate_clip(&config, i).unwrap();
            let (captions, errors) = parse_captions(std::path::Path::new("synth"), &clip.text_file());
            assert!(errors.is_empty());
            RawClip { id: clip.id.clone(), features: clip.features().unwrap(), captions }
        })
        .collect();
    let layout = MotionLayout::HUMANML3D;
    let stats = MeanStd::compute(&layout, raw.iter().map(|c| &c.features)).unwrap();
    MotionDataset::from_clips(layout, stats, raw).unwrap()
}

fn config(steps: u64) -> EvaluatorTrainConfig {
    EvaluatorTrainConfig {
        model: EvaluatorConfig::tiny(263).with_dim_coemb_hidden(16).with_dim_text_hidden(16),
        word_vectors: WordVectors::Learned { min_count: 1 },
        batch_size: 32,
        steps,
        lr: 3e-3,
        log_every: 5,
        val_every: 1000,
        val_batches: 2,
        checkpoint_every: 1000,
        ..EvaluatorTrainConfig::small(DatasetKind::HumanMl3d)
    }
}

/// Text and motion embeddings of the first 8 items by the evaluator in `dir`.
fn embeddings(dir: &std::path::Path, data: &MotionDataset) -> (Vec<f32>, Vec<f32>) {
    let device = Default::default();
    let ev = Evaluator::<B>::load(dir, None, &device).unwrap();
    let items = &data.items()[..8];
    let captions: Vec<_> = items.iter().map(|i| &i.captions[0]).collect();
    let motions: Vec<Vec<f32>> = items
        .iter()
        .map(|i| {
            let mut x = i.data().to_vec();
            data.stats().denormalize(&mut x);
            x
        })
        .collect();
    let motions: Vec<&[f32]> = motions.iter().map(Vec::as_slice).collect();
    (ev.embed_captions(&captions, 8, &device).unwrap(), ev.embed_motions(&motions, 8, &device).unwrap())
}

#[test]
fn resuming_gives_the_uninterrupted_model_and_the_run_loads_back() {
    let _turn = crate::backend_rng();
    let data = dataset(40, 1);
    assert!(data.len() >= 32, "{} items", data.len());
    let device = Default::default();
    let tmp = tempfile::tempdir().unwrap();
    let c = config(6);
    let json = serde_json::to_string(&c).unwrap();

    let whole = tmp.path().join("whole");
    let run = RunDir::create(&whole, &json).unwrap();
    let s = train::<AB>(&c, &run, &data, &data, &device, &mut Silent, None).unwrap();
    assert_eq!((s.steps, s.new_steps), (6, 6));

    let parts = tmp.path().join("parts");
    let run = RunDir::create(&parts, &json).unwrap();
    let s = train::<AB>(&c, &run, &data, &data, &device, &mut Silent, Some(4)).unwrap();
    assert_eq!(s.steps, 4);
    assert!(!parts.join("model.mpk").exists(), "an unfinished run has no final model");
    let run = RunDir::resume(&parts).unwrap();
    let s = train::<AB>(&c, &run, &data, &data, &device, &mut Silent, None).unwrap();
    assert_eq!((s.steps, s.new_steps), (6, 2));
    // Records carry random parameter ids, so the models are compared by what they compute.
    assert_eq!(embeddings(&whole, &data), embeddings(&parts, &data), "resumed model differs");

    // The directory loads back as an evaluator that embeds as the trained networks validate.
    let ev = Evaluator::<B>::load(&whole, None, &device).unwrap();
    assert_eq!(ev.dim(), 16);
    let v = validate(&ev.nets, &ev.vocabulary, &ev.config, &data, 2, c.seed, &device).unwrap();
    assert_eq!(v, s.validation);
    let captions: Vec<_> = data.items()[..3].iter().map(|i| &i.captions[0]).collect();
    let t = ev.embed_captions(&captions, 2, &device).unwrap();
    assert_eq!(t.len(), 3 * 16);
    assert!(t.iter().all(|x| x.is_finite()));
}

/// R-Precision (top 1..3) on the training pairs of an untrained evaluator and of one trained for `steps` steps
/// (30 steps do not separate them yet; 80 do, in half a minute unoptimised).
fn separation(steps: u64) -> ([f64; 3], [f64; 3]) {
    let _turn = crate::backend_rng();
    let data = dataset(40, 2);
    let device = Default::default();
    let tmp = tempfile::tempdir().unwrap();
    let c = EvaluatorTrainConfig { batch_size: 16, lr: 5e-3, ..config(steps) };
    let run = RunDir::create(tmp.path(), &serde_json::to_string(&c).unwrap()).unwrap();
    let untrained = {
        let captions = data.items().iter().flat_map(|i| i.captions.iter());
        let vocab = m2dm_eval::evaluator::WordVocabulary::from_captions(captions, 1);
        let nets = c.model.init::<B>(vocab.len(), &device);
        assert!(nets.num_params() > 1000);
        validate(&nets, &vocab, &c.model, &data, 2, c.seed, &device).unwrap()
    };
    let s = train::<AB>(&c, &run, &data, &data, &device, &mut Silent, None).unwrap();
    eprintln!(
        "{steps} steps: R-precision untrained {:?}, trained {:?}",
        untrained.r_precision, s.validation.r_precision
    );
    (untrained.r_precision, s.validation.r_precision)
}

#[test]
fn training_separates_the_training_pairs() {
    let (untrained, trained) = separation(80);
    // Chance is 1/32 and an untrained evaluator is near it; 80 small steps reach several times chance (the
    // small preset on the 2000-clip synthetic set reaches R@1 ≈ 0.8, see the README).
    assert!(trained[0] >= 0.1, "R@1 after training {} (untrained {untrained:?})", trained[0]);
    assert!(trained[2] > untrained[2] + 0.1);
}
