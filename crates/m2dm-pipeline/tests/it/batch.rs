//! Batched generation with a random stream per request: what a server that batches its clients' requests relies on.

use m2dm_pipeline::{Error, SampleConfig};

use crate::shipped;

#[test]
fn a_request_gets_the_same_motion_alone_and_in_any_batch() {
    let generator = shipped();
    let config = SampleConfig { steps: Some(8), ..SampleConfig::default() };
    let requests = vec![
        ("a person walks forward".to_owned(), Some(40), 3),
        ("a person jumps up and down".to_owned(), None, 11),
        ("a man waves his right hand".to_owned(), Some(80), 3),
        // The first one's length: decoded in one batch with it.
        ("a person sits down".to_owned(), Some(40), 5),
    ];
    let batched = generator.generate_batch(&requests, &config).unwrap();
    let mut reversed: Vec<_> = requests.clone();
    reversed.reverse();
    let reversed_out = generator.generate_batch(&reversed, &config).unwrap();
    for (i, request) in requests.iter().enumerate() {
        let alone = generator.generate_batch(std::slice::from_ref(request), &config).unwrap().remove(0).unwrap();
        let in_batch = batched[i].as_ref().unwrap();
        let in_other = reversed_out[requests.len() - 1 - i].as_ref().unwrap();
        assert_eq!(alone.sampled, in_batch.sampled, "request {i}: alone and in a batch");
        assert_eq!(alone.sampled, in_other.sampled, "request {i}: in two batch orders");
        assert!(alone.features.data == in_batch.features.data, "request {i}: decoded alone and in a batch differ");
        if let Some(frames) = request.1 {
            assert_eq!(alone.frames(), frames);
        }
    }
    // Same seed, other captions: the streams are the requests' own, not the batch's.
    assert_ne!(batched[0].as_ref().unwrap().sampled.ids, batched[2].as_ref().unwrap().sampled.ids);
}

#[test]
fn a_bad_request_fails_alone_in_its_batch() {
    let generator = shipped();
    let config = SampleConfig { steps: Some(4), ..SampleConfig::default() };
    let requests = vec![
        ("a person walks".to_owned(), Some(40), 0),
        ("  ".to_owned(), Some(40), 0),
        ("a person sits".to_owned(), Some(42), 0),
    ];
    let out = generator.generate_batch(&requests, &config).unwrap();
    assert_eq!(out[0].as_ref().unwrap().frames(), 40);
    assert!(matches!(out[1], Err(Error::EmptyText)), "{:?}", out[1].as_ref().err());
    assert!(matches!(out[2], Err(Error::Length { frames: 42, .. })), "{:?}", out[2].as_ref().err());
}

/// A generator keeps the denoiser's packed weights after its first call, and the kept packing changes no result: a
/// call after it, and one after clearing it, sample the same ids.
#[test]
fn the_packed_weights_are_kept_between_calls_and_change_nothing() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default");
    let generator = m2dm_pipeline::Generator::<burn::backend::NdArray<f32>>::load(&dir, &Default::default()).unwrap();
    let config = SampleConfig { steps: Some(6), seed: 4, ..SampleConfig::default() };
    assert!(generator.packed_weights().is_empty());
    let first = generator.sample("a person walks forward", Some(40), &config).unwrap();
    let packed = generator.packed_weights().len();
    assert!(packed > 0, "nothing was kept packed");
    let second = generator.sample("a person walks forward", Some(40), &config).unwrap();
    assert_eq!(generator.packed_weights().len(), packed, "the second call packed again");
    generator.packed_weights().clear();
    let third = generator.sample("a person walks forward", Some(40), &config).unwrap();
    assert_eq!((&first, &first), (&second, &third));
}
