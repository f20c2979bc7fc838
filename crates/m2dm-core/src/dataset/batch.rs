//! Seeded batching: shuffled epochs of padded (or cropped) motion with one caption per item.
//!
//! Per item, as HumanML3D's `Text2MotionDataset.__getitem__` does: one caption is drawn at random, the
//! motion is cut to a multiple of `unit_length` frames (at most `window_frames`) at a random offset, and
//! padded with zeros to `window_frames`. With [`Batcher::crop`], a fixed window is cropped at a random
//! offset instead (T2M-GPT's `VQMotionDataset`), and items shorter than the window are left out.
//!
//! Batches are plain `Vec<f32>` of shape `[batch, frames, dim]` plus lengths, to turn into tensors with
//! `TensorData::new(batch.features, batch.shape())`.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::loader::MotionDataset;
use super::texts::Caption;
use crate::error::{Error, Result};

/// A batch of motions.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// Normalised features, `[batch, frames, dim]` C order; zero past each item's length.
    pub features: Vec<f32>,
    /// Valid frames of each item (a multiple of `unit_length`, or the crop window).
    pub lengths: Vec<usize>,
    /// Frames per item in `features` (`window_frames`, or the crop window).
    pub frames: usize,
    /// Width of a frame.
    pub dim: usize,
    /// Indices of the items in the dataset.
    pub indices: Vec<usize>,
    /// The caption drawn for each item (its `tokens` feed the evaluator).
    pub captions: Vec<Caption>,
}

impl Batch {
    /// Number of items.
    pub fn len(&self) -> usize {
        self.lengths.len()
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.lengths.is_empty()
    }

    /// `[batch, frames, dim]`.
    pub fn shape(&self) -> [usize; 3] {
        [self.len(), self.frames, self.dim]
    }

    /// `[batch, frames]`, row-major: `true` for valid frames, `false` for padding.
    pub fn mask(&self) -> Vec<bool> {
        self.lengths.iter().flat_map(|&n| (0..self.frames).map(move |t| t < n)).collect()
    }

    /// The `frames × dim` values of item `b`.
    pub fn item(&self, b: usize) -> &[f32] {
        let n = self.frames * self.dim;
        &self.features[b * n..(b + 1) * n]
    }

    /// The caption texts.
    pub fn texts(&self) -> Vec<&str> {
        self.captions.iter().map(|c| c.text.as_str()).collect()
    }

    /// Items `rows` of the batch, as a batch of their own (a data-parallel worker's share,
    /// [`Shard::rows`](crate::run::Shard::rows)); rows past the end are left out.
    pub fn rows(mut self, rows: std::ops::Range<usize>) -> Batch {
        let rows = rows.start.min(self.len())..rows.end.min(self.len());
        let n = self.frames * self.dim;
        self.features.truncate(rows.end * n);
        self.features.drain(..rows.start * n);
        Batch {
            features: self.features,
            lengths: self.lengths[rows.clone()].to_vec(),
            frames: self.frames,
            dim: self.dim,
            indices: self.indices[rows.clone()].to_vec(),
            captions: self.captions.drain(rows).collect(),
        }
    }
}

/// Makes seeded batches from a [`MotionDataset`]; owns its RNG, so a seed fixes every epoch.
#[derive(Clone, Debug)]
pub struct Batcher<'a> {
    dataset: &'a MotionDataset,
    seed: u64,
    rng: ChaCha8Rng,
    batch_size: usize,
    drop_last: bool,
    shuffle: bool,
    crop: Option<usize>,
    length_jitter: bool,
}

impl<'a> Batcher<'a> {
    /// Batches of `batch_size` (> 0) items, shuffled each epoch by a `ChaCha8Rng` seeded with `seed`; the
    /// last, smaller batch is kept (see [`Batcher::drop_last`]).
    pub fn new(dataset: &'a MotionDataset, batch_size: usize, seed: u64) -> Result<Batcher<'a>> {
        if batch_size == 0 {
            return Err(Error::invalid("batch size", "must be at least 1"));
        }
        Ok(Batcher {
            dataset,
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            batch_size,
            drop_last: false,
            shuffle: true,
            crop: None,
            length_jitter: false,
        })
    }

    /// Drop the last batch of an epoch when it is smaller than the batch size (as the training loaders do).
    pub fn drop_last(mut self, drop_last: bool) -> Self {
        self.drop_last = drop_last;
        self
    }

    /// Whether to shuffle each epoch (default); without, items come in dataset order.
    pub fn shuffle(mut self, shuffle: bool) -> Self {
        self.shuffle = shuffle;
        self
    }

    /// Crop a random window of `window` frames from each item instead of cutting and padding (for the
    /// VQ-VAE, e.g. 64 frames). Items shorter than `window` are left out.
    pub fn crop(mut self, window: usize) -> Result<Self> {
        if window == 0 {
            return Err(Error::invalid("crop window", "must be at least 1 frame"));
        }
        self.crop = Some(window);
        Ok(self)
    }

    /// HumanML3D's evaluation loader cuts one `unit_length` more with probability 1/3 (its "double" coin)
    /// when cutting to a multiple of `unit_length`; off by default.
    pub fn length_jitter(mut self, jitter: bool) -> Self {
        self.length_jitter = jitter;
        self
    }

    /// The dataset.
    pub fn dataset(&self) -> &'a MotionDataset {
        self.dataset
    }

    /// Indices of the items an epoch draws from: all, or those at least as long as the crop window.
    pub fn eligible(&self) -> Vec<usize> {
        let items = self.dataset.items();
        (0..items.len()).filter(|&i| self.crop.is_none_or(|w| items[i].len() >= w)).collect()
    }

    /// Batches in one epoch.
    pub fn batches_per_epoch(&self) -> usize {
        let n = self.eligible().len();
        if self.drop_last { n / self.batch_size } else { n.div_ceil(self.batch_size) }
    }

    /// The next epoch: every eligible item once (in full batches only, with [`Batcher::drop_last`]).
    pub fn epoch(&mut self) -> Epoch<'_, 'a> {
        let mut order = self.eligible();
        if self.shuffle {
            order.shuffle(&mut self.rng);
        }
        Epoch { batcher: self, order, next: 0 }
    }

    /// One batch of the items `indices`, drawing captions and offsets from the batcher's RNG.
    ///
    /// # Panics
    /// If an index is out of range, or (when cropping) an item is shorter than the window.
    pub fn batch(&mut self, indices: &[usize]) -> Batch {
        let mut rng = self.rng.clone();
        let batch = self.batch_with(indices, &mut rng);
        self.rng = rng;
        batch
    }

    /// The batch of training step `step` (0-based) in an endless sequence of epochs, as a pure
    /// function of the seed and the step: a training run resumed at step `s` sees exactly the
    /// batches an uninterrupted run would, without replaying the steps before `s`.
    ///
    /// Epoch `e = step / batches_per_epoch` is shuffled by a `ChaCha8Rng` seeded with the batcher's
    /// seed on stream `e`; captions and offsets of the step come from stream `2⁶³ + step`. The last,
    /// smaller batch of an epoch is kept unless [`Batcher::drop_last`] is set. Returns `None` when no
    /// item is eligible (or none fills a batch with `drop_last`).
    pub fn batch_at_step(&self, step: u64) -> Option<Batch> {
        let per_epoch = self.batches_per_epoch() as u64;
        if per_epoch == 0 {
            return None;
        }
        let (epoch, pos) = (step / per_epoch, (step % per_epoch) as usize);
        let mut order = self.eligible();
        if self.shuffle {
            let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
            rng.set_stream(epoch);
            order.shuffle(&mut rng);
        }
        let start = pos * self.batch_size;
        let end = (start + self.batch_size).min(order.len());
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream((1 << 63) | step);
        Some(self.batch_with(&order[start..end], &mut rng))
    }

    fn batch_with(&self, indices: &[usize], rng: &mut ChaCha8Rng) -> Batch {
        let layout = self.dataset.layout();
        let dim = layout.dim();
        let unit = layout.unit_length.max(1);
        let frames = self.crop.unwrap_or(layout.window_frames);
        let mut features = vec![0.0f32; indices.len() * frames * dim];
        let mut lengths = Vec::with_capacity(indices.len());
        let mut captions = Vec::with_capacity(indices.len());
        for (b, &i) in indices.iter().enumerate() {
            let item = &self.dataset.items()[i];
            let pick = rng.random_range(0..item.captions.len().max(1));
            if let Some(c) = item.captions.get(pick) {
                captions.push(c.clone());
            }
            let len = match self.crop {
                Some(window) => window,
                None => {
                    let mut units = item.len().min(frames) / unit;
                    if self.length_jitter && units > 1 && rng.random_range(0..3) == 2 {
                        units -= 1;
                    }
                    if units == 0 { item.len().min(frames) } else { units * unit }
                }
            };
            let offset = rng.random_range(0..=item.len() - len);
            let out = &mut features[b * frames * dim..(b * frames + len) * dim];
            out.copy_from_slice(item.window(offset..offset + len));
            lengths.push(len);
        }
        Batch { features, lengths, frames, dim, indices: indices.to_vec(), captions }
    }
}

/// One epoch of a [`Batcher`]: an iterator of batches.
#[derive(Debug)]
pub struct Epoch<'b, 'a> {
    batcher: &'b mut Batcher<'a>,
    order: Vec<usize>,
    next: usize,
}

impl Iterator for Epoch<'_, '_> {
    type Item = Batch;

    fn next(&mut self) -> Option<Batch> {
        let rest = self.order.len() - self.next;
        let n = rest.min(self.batcher.batch_size);
        if n == 0 || (self.batcher.drop_last && n < self.batcher.batch_size) {
            return None;
        }
        let indices = self.order[self.next..self.next + n].to_vec();
        self.next += n;
        Some(self.batcher.batch(&indices))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testdata::TestDir;
    use super::super::{MotionDataset, Split};
    use super::*;
    use crate::layout::DatasetKind;

    fn dataset(name: &str) -> (TestDir, MotionDataset) {
        let t = TestDir::new(name, &[]);
        let d = MotionDataset::load(t.path(), DatasetKind::HumanMl3d, Split::Train).unwrap();
        (t, d)
    }

    fn epoch(d: &MotionDataset, seed: u64) -> Vec<Batch> {
        Batcher::new(d, 4, seed).unwrap().epoch().collect()
    }

    #[test]
    fn batches_are_cut_to_units_and_zero_padded() {
        let (_t, d) = dataset("batch-pad");
        let batches = epoch(&d, 0);
        assert_eq!(batches.iter().map(Batch::len).collect::<Vec<_>>(), vec![4, 2]);
        for b in &batches {
            assert_eq!(b.shape(), [b.len(), 196, 263]);
            assert_eq!(b.features.len(), b.len() * 196 * 263);
            assert_eq!(b.captions.len(), b.len());
            let mask = b.mask();
            for (k, &i) in b.indices.iter().enumerate() {
                let item = &d.items()[i];
                let len = b.lengths[k];
                assert_eq!(len % 4, 0);
                assert_eq!(len, item.len() / 4 * 4, "{}", item.name());
                let x = b.item(k);
                assert!(x[len * 263..].iter().all(|v| *v == 0.0));
                assert!(mask[k * 196..(k + 1) * 196].iter().enumerate().all(|(t, m)| *m == (t < len)));
                // The valid part is a window of the item.
                let found = (0..=item.len() - len).any(|o| item.window(o..o + len) == &x[..len * 263]);
                assert!(found, "{}", item.name());
                assert!(item.captions.contains(&b.captions[k]));
            }
        }
    }

    #[test]
    fn a_batch_splits_into_rows_that_are_its_own_items() {
        let (_t, d) = dataset("batch-rows");
        let whole = epoch(&d, 0).remove(0);
        let parts: Vec<Batch> = [0..1, 1..3, 3..4, 3..9].into_iter().map(|r| whole.clone().rows(r)).collect();
        assert_eq!(parts.iter().map(Batch::len).collect::<Vec<_>>(), [1, 2, 1, 1], "rows past the end are left out");
        for (part, start) in parts.iter().zip([0, 1, 3, 3]) {
            for k in 0..part.len() {
                assert_eq!(part.item(k), whole.item(start + k));
                assert_eq!(part.lengths[k], whole.lengths[start + k]);
                assert_eq!(
                    (part.indices[k], &part.captions[k]),
                    (whole.indices[k + start], &whole.captions[k + start])
                );
            }
            assert_eq!(part.features.len(), part.len() * whole.frames * whole.dim);
        }
        assert!(whole.rows(2..2).is_empty());
    }

    #[test]
    fn seeded_epochs_are_deterministic_cover_every_item_and_differ_across_seeds() {
        let (_t, d) = dataset("batch-seed");
        let a = epoch(&d, 7);
        assert_eq!(a, epoch(&d, 7));
        let order = |bs: &[Batch]| bs.iter().flat_map(|b| b.indices.clone()).collect::<Vec<_>>();
        let mut seen = order(&a);
        seen.sort_unstable();
        assert_eq!(seen, (0..d.len()).collect::<Vec<_>>());
        let orders: std::collections::BTreeSet<Vec<usize>> = (0..8).map(|s| order(&epoch(&d, s))).collect();
        assert!(orders.len() > 4, "{orders:?}");
        // Successive epochs of one batcher reshuffle.
        let mut b = Batcher::new(&d, 4, 7).unwrap();
        let e1 = order(&b.epoch().collect::<Vec<_>>());
        let e2: Vec<usize> = (0..5).flat_map(|_| order(&b.epoch().collect::<Vec<_>>())).collect();
        assert!(e2.chunks(d.len()).any(|e| e != e1));
        // Captions are drawn: item 000002 has two, both show up across seeds.
        let i2 = d.items().iter().position(|it| it.id == "000002").unwrap();
        let texts: std::collections::BTreeSet<String> = (0..16)
            .flat_map(|s| epoch(&d, s))
            .flat_map(|b| {
                b.indices.iter().zip(b.captions).filter(|(i, _)| **i == i2).map(|(_, c)| c.text).collect::<Vec<_>>()
            })
            .collect();
        assert_eq!(texts.len(), 2);
    }

    #[test]
    fn drop_last_shuffle_and_crop() {
        let (_t, d) = dataset("batch-crop");
        let mut b = Batcher::new(&d, 4, 1).unwrap().drop_last(true);
        assert_eq!(b.batches_per_epoch(), 1);
        assert_eq!(b.epoch().count(), 1);
        let mut b = Batcher::new(&d, 4, 1).unwrap().shuffle(false);
        let order: Vec<usize> = b.epoch().flat_map(|x| x.indices).collect();
        assert_eq!(order, (0..d.len()).collect::<Vec<_>>());

        // Items of 64 frames or more: 150, 70, 70, 80 (not 61, 45).
        let mut b = Batcher::new(&d, 3, 5).unwrap().crop(64).unwrap();
        assert_eq!(b.eligible().len(), 4);
        let batches: Vec<Batch> = b.epoch().collect();
        assert_eq!(batches.len(), 2);
        for batch in &batches {
            assert_eq!(batch.frames, 64);
            assert!(batch.lengths.iter().all(|&l| l == 64));
            assert!(batch.mask().iter().all(|m| *m));
        }
        assert!(Batcher::new(&d, 0, 1).is_err());
        assert!(Batcher::new(&d, 1, 1).unwrap().crop(0).is_err());
    }

    #[test]
    fn length_jitter_sometimes_cuts_one_unit_more() {
        let (_t, d) = dataset("batch-jitter");
        let mut b = Batcher::new(&d, 6, 2).unwrap().length_jitter(true);
        let mut shorter = 0;
        for _ in 0..20 {
            for batch in b.epoch() {
                for (k, &i) in batch.indices.iter().enumerate() {
                    let full = d.items()[i].len() / 4 * 4;
                    assert!(batch.lengths[k] == full || batch.lengths[k] == full - 4);
                    shorter += usize::from(batch.lengths[k] < full);
                }
            }
        }
        assert!((10..80).contains(&shorter), "{shorter}");
    }

    #[test]
    fn batch_at_step_is_a_pure_function_of_seed_and_step() {
        let (_tmp, ds) = dataset("batch-at-step");
        let b = Batcher::new(&ds, 2, 11).unwrap().crop(8).unwrap();
        let per_epoch = b.batches_per_epoch() as u64;
        assert!(per_epoch >= 2);
        // Same step, same batch, whatever was asked before.
        let first = b.batch_at_step(3).unwrap();
        let _ = b.batch_at_step(0);
        assert_eq!(b.batch_at_step(3).unwrap(), first);
        // Each epoch covers every eligible item once.
        for epoch in 0..3 {
            let mut seen: Vec<usize> =
                (0..per_epoch).flat_map(|s| b.batch_at_step(epoch * per_epoch + s).unwrap().indices).collect();
            seen.sort();
            assert_eq!(seen, b.eligible(), "epoch {epoch}");
        }
        // Epochs are shuffled differently, and another seed gives other batches.
        let order = |e: u64| -> Vec<usize> {
            (0..per_epoch).flat_map(|s| b.batch_at_step(e * per_epoch + s).unwrap().indices).collect()
        };
        assert!((1..6).any(|e| order(e) != order(0)));
        let other = Batcher::new(&ds, 2, 12).unwrap().crop(8).unwrap();
        assert!((0..per_epoch).any(|s| other.batch_at_step(s).unwrap() != b.batch_at_step(s).unwrap()));
    }
}
