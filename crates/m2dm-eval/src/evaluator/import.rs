//! Import of Guo et al.'s published evaluator: `text_mot_match/model/finest.tar` (for t2m and for kit, a
//! PyTorch checkpoint) and its GloVe files (`our_vab_data.npy`, `our_vab_idx.pkl`).
//!
//! The embeddings reproduce the published ones, and the numbers are comparable with the literature, only
//! with these weights. An evaluator trained by `m2dm train evaluator` is not: it ranks models on its own scale.
//!
//! # Files
//!
//! [`PublishedFiles::find`] looks in the directory given, in the places the `text-to-motion` release puts them:
//! ```text
//! DIR/finest.tar | DIR/text_mot_match/model/finest.tar | DIR/model/finest.tar
//! DIR/our_vab_data.npy + DIR/our_vab_idx.pkl             (or under DIR/glove/)
//! DIR/meta/mean.npy + DIR/meta/std.npy                   (optional; else the data's Mean/Std)
//! ```
//! `finest.tar` is read with burn-store's PyTorch reader (zip and legacy formats): a dict with the state dicts
//! `movement_encoder`, `text_encoder` and `motion_encoder` (optimiser states and counters beside them are
//! ignored). The sizes are read off the weights. `our_vab_idx.pkl` is a pickled `{word: row}` dict (read by
//! [`super::pickle`], protocols 2 to 5); the rows of
//! `our_vab_data.npy` (float32 or float64) are the word vectors.
//!
//! # Key mapping
//!
//! PyTorch `Linear.weight` is `[out, in]`, burn's is `[in, out]` (transposed); `Conv1d.weight` is `[out, in, k]`
//! in both. A GRU's `weight_ih_l0` stacks the reset, update and new gates (`[3H, in]`, rows `r | z | n`); each
//! third goes, transposed, to burn's `reset_gate`, `update_gate` and `new_gate` `input_transform` (and
//! `weight_hh_l0` / biases to `hidden_transform`); `*_reverse` fill the reverse direction.
//!
//! | PyTorch key | m2dm field |
//! |---|---|
//! | `movement_encoder.main.0.*`, `main.3.*` | `movement_encoder.conv1`, `conv2` |
//! | `movement_encoder.out_net.*` | `movement_encoder.out_net` |
//! | `text_encoder.pos_emb.*`, `input_emb.*` | `text_encoder.pos_emb`, `input_emb` (transposed) |
//! | `{text,motion}_encoder.gru.{weight,bias}_{ih,hh}_l0[_reverse]` | `gru.{forward,reverse}.{reset,update,new}_gate` |
//! | `{text,motion}_encoder.output_net.0.*`, `.1.*`, `.3.*` | `output_net.linear_in`, `norm` (gamma, beta), `linear_out` |
//! | `{text,motion}_encoder.hidden` | `hidden` (`[2, 1, H]`) |
//! | `our_vab_data.npy` | `word_vectors` (frozen) |

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::nn::conv::Conv1d;
use burn::nn::{BiGru, Gru, LayerNorm, Linear};
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use burn_store::pytorch::PytorchReader;
use m2dm_core::normalize::MeanStd;

use super::networks::{EvaluatorConfig, MotionEncoderBiGruCo, MovementConvEncoder, OutputNet, TextEncoderBiGruCo};
use super::{Evaluator, EvaluatorError, EvaluatorSource, WordVocabulary};

/// The files of a published evaluator.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PublishedFiles {
    /// `finest.tar`.
    pub checkpoint: PathBuf,
    /// `our_vab_data.npy`.
    pub vectors: PathBuf,
    /// `our_vab_idx.pkl`.
    pub index: PathBuf,
    /// `meta/mean.npy` and `meta/std.npy`, when both are there.
    pub meta: Option<(PathBuf, PathBuf)>,
}

impl PublishedFiles {
    /// The files in `dir` (module docs), or `None` when it holds no `finest.tar`. GloVe files that are
    /// missing are reported by [`load_published`], naming the places looked at.
    pub fn find(dir: &Path) -> Option<PublishedFiles> {
        let checkpoint = ["finest.tar", "text_mot_match/model/finest.tar", "model/finest.tar"]
            .iter()
            .map(|p| dir.join(p))
            .find(|p| p.is_file())?;
        let glove = [dir.to_path_buf(), dir.join("glove")]
            .into_iter()
            .find(|d| d.join("our_vab_data.npy").is_file())
            .unwrap_or_else(|| dir.to_path_buf());
        let meta = [dir.join("meta"), dir.to_path_buf()]
            .into_iter()
            .map(|d| (d.join("mean.npy"), d.join("std.npy")))
            .find(|(m, s)| m.is_file() && s.is_file());
        Some(PublishedFiles {
            checkpoint,
            vectors: glove.join("our_vab_data.npy"),
            index: glove.join("our_vab_idx.pkl"),
            meta,
        })
    }
}

/// The state dicts of a checkpoint, as `f32` tensors by key.
struct StateDict {
    path: PathBuf,
    prefix: &'static str,
    tensors: HashMap<String, TensorData>,
}

impl StateDict {
    fn read(path: &Path, prefix: &'static str) -> Result<StateDict, EvaluatorError> {
        let reader = PytorchReader::with_top_level_key(path, prefix)
            .map_err(|source| EvaluatorError::Pytorch { path: path.to_path_buf(), source })?;
        let mut tensors = HashMap::new();
        for (key, snapshot) in reader.into_tensors() {
            let data = snapshot.to_data().map_err(|e| EvaluatorError::Import {
                path: path.to_path_buf(),
                reason: format!("`{prefix}.{key}`: cannot read the tensor: {e:?}"),
            })?;
            tensors.insert(key, data.convert::<f32>());
        }
        if tensors.is_empty() {
            return Err(EvaluatorError::Import {
                path: path.to_path_buf(),
                reason: format!(
                    "no `{prefix}` state dict (expected keys movement_encoder, text_encoder, motion_encoder)"
                ),
            });
        }
        Ok(StateDict { path: path.to_path_buf(), prefix, tensors })
    }

    fn err(&self, key: &str, reason: String) -> EvaluatorError {
        EvaluatorError::Import { path: self.path.clone(), reason: format!("`{}.{key}`: {reason}", self.prefix) }
    }

    fn get(&self, key: &str, rank: usize) -> Result<&TensorData, EvaluatorError> {
        let data = self.tensors.get(key).ok_or_else(|| self.err(key, "missing".into()))?;
        if data.shape.len() != rank {
            return Err(self.err(key, format!("has shape {:?}, expected rank {rank}", data.shape)));
        }
        Ok(data)
    }

    fn dims(&self, key: &str, rank: usize) -> Result<Vec<usize>, EvaluatorError> {
        Ok(self.get(key, rank)?.shape.to_vec())
    }

    fn tensor<B: Backend, const D: usize>(
        &self,
        key: &str,
        shape: [usize; D],
        device: &B::Device,
    ) -> Result<Tensor<B, D>, EvaluatorError> {
        let data = self.get(key, D)?;
        if data.shape.as_slice() != shape.as_slice() {
            return Err(self.err(key, format!("has shape {:?}, expected {shape:?}", data.shape)));
        }
        Ok(Tensor::from_data(data.clone(), device))
    }

    /// A PyTorch `Linear` (`[out, in]`) into burn's (`[in, out]`).
    fn linear<B: Backend>(
        &self,
        name: &str,
        d_in: usize,
        d_out: usize,
        device: &B::Device,
    ) -> Result<Linear<B>, EvaluatorError> {
        let w = self.tensor::<B, 2>(&format!("{name}.weight"), [d_out, d_in], device)?;
        let b = self.tensor::<B, 1>(&format!("{name}.bias"), [d_out], device)?;
        Ok(Linear { weight: Param::from_tensor(w.transpose()), bias: Some(Param::from_tensor(b)) })
    }

    fn conv<B: Backend>(
        &self,
        name: &str,
        mut conv: Conv1d<B>,
        device: &B::Device,
    ) -> Result<Conv1d<B>, EvaluatorError> {
        let shape: [usize; 3] = conv.weight.dims();
        conv.weight = Param::from_tensor(self.tensor::<B, 3>(&format!("{name}.weight"), shape, device)?);
        conv.bias = Some(Param::from_tensor(self.tensor::<B, 1>(&format!("{name}.bias"), [shape[0]], device)?));
        Ok(conv)
    }

    fn layer_norm<B: Backend>(
        &self,
        name: &str,
        mut norm: LayerNorm<B>,
        device: &B::Device,
    ) -> Result<LayerNorm<B>, EvaluatorError> {
        let [n] = norm.gamma.dims();
        norm.gamma = Param::from_tensor(self.tensor::<B, 1>(&format!("{name}.weight"), [n], device)?);
        norm.beta = Some(Param::from_tensor(self.tensor::<B, 1>(&format!("{name}.bias"), [n], device)?));
        Ok(norm)
    }

    fn output_net<B: Backend>(
        &self,
        mut net: OutputNet<B>,
        device: &B::Device,
    ) -> Result<OutputNet<B>, EvaluatorError> {
        let [d_in, h] = net.linear_in.weight.dims();
        let [_, d_out] = net.linear_out.weight.dims();
        net.linear_in = self.linear("output_net.0", d_in, h, device)?;
        net.norm = self.layer_norm("output_net.1", net.norm, device)?;
        net.linear_out = self.linear("output_net.3", h, d_out, device)?;
        Ok(net)
    }

    fn gru_direction<B: Backend>(
        &self,
        mut gru: Gru<B>,
        suffix: &str,
        device: &B::Device,
    ) -> Result<Gru<B>, EvaluatorError> {
        let h = gru.d_hidden;
        let [d_in, _] = gru.update_gate.input_transform.weight.dims();
        let load = |kind: &str, d: usize| -> Result<[Linear<B>; 3], EvaluatorError> {
            let w = self.tensor::<B, 2>(&format!("weight_{kind}_l0{suffix}"), [3 * h, d], device)?;
            let b = self.tensor::<B, 1>(&format!("bias_{kind}_l0{suffix}"), [3 * h], device)?;
            Ok([0, 1, 2].map(|g| Linear {
                weight: Param::from_tensor(w.clone().narrow(0, g * h, h).transpose()),
                bias: Some(Param::from_tensor(b.clone().narrow(0, g * h, h))),
            }))
        };
        let [ir, iz, inn] = load("ih", d_in)?;
        let [hr, hz, hn] = load("hh", h)?;
        gru.reset_gate.input_transform = ir;
        gru.update_gate.input_transform = iz;
        gru.new_gate.input_transform = inn;
        gru.reset_gate.hidden_transform = hr;
        gru.update_gate.hidden_transform = hz;
        gru.new_gate.hidden_transform = hn;
        gru.reset_after = true;
        Ok(gru)
    }

    fn bigru<B: Backend>(&self, gru: BiGru<B>, device: &B::Device) -> Result<BiGru<B>, EvaluatorError> {
        let sub = self.sub("gru");
        Ok(BiGru {
            forward: sub.gru_direction(gru.forward, "", device)?,
            reverse: sub.gru_direction(gru.reverse, "_reverse", device)?,
            ..gru
        })
    }

    /// The entries under `name.`, with the prefix `self.prefix` kept for errors (`text_encoder.gru.` ...).
    fn sub(&self, name: &str) -> StateDict {
        let start = format!("{name}.");
        let tensors = self
            .tensors
            .iter()
            .filter_map(|(k, v)| k.strip_prefix(&start).map(|k| (k.to_owned(), v.clone())))
            .collect();
        let prefix: &'static str = match (self.prefix, name) {
            ("text_encoder", "gru") => "text_encoder.gru",
            ("motion_encoder", "gru") => "motion_encoder.gru",
            _ => self.prefix,
        };
        StateDict { path: self.path.clone(), prefix, tensors }
    }
}

/// The evaluator sizes of a checkpoint, read off its weights.
fn config_of(mov: &StateDict, text: &StateDict, motion: &StateDict) -> Result<EvaluatorConfig, EvaluatorError> {
    let conv1 = mov.dims("main.0.weight", 3)?; // [hidden, dim_pose - 4, 4]
    let conv2 = mov.dims("main.3.weight", 3)?; // [latent, hidden, 4]
    let pos = text.dims("pos_emb.weight", 2)?; // [dim_word, 15]
    let text_in = text.dims("input_emb.weight", 2)?; // [text_hidden, dim_word]
    let text_out = text.dims("output_net.3.weight", 2)?; // [coemb, text_hidden]
    let motion_in = motion.dims("input_emb.weight", 2)?; // [motion_hidden, latent]
    let config = EvaluatorConfig::new(conv1[1] + 4)
        .with_dim_word(pos[0])
        .with_dim_pos_ohot(pos[1])
        .with_dim_text_hidden(text_in[0])
        .with_dim_coemb_hidden(text_out[0])
        .with_dim_motion_hidden(motion_in[0])
        .with_dim_movement_enc_hidden(conv1[0])
        .with_dim_movement_latent(conv2[0]);
    config.validate().map_err(|e| EvaluatorError::Import {
        path: mov.path.clone(),
        reason: format!("the weights do not make a Guo et al. evaluator: {e}"),
    })?;
    Ok(config)
}

/// GloVe word vectors: `our_vab_data.npy` rows, named by `our_vab_idx.pkl`.
pub fn read_glove(vectors: &Path, index: &Path) -> Result<(WordVocabulary, Vec<f32>, usize), EvaluatorError> {
    let bad = |path: &Path, reason: String| EvaluatorError::Import { path: path.to_path_buf(), reason };
    let bytes =
        std::fs::read(vectors).map_err(|source| m2dm_core::Error::Read { path: vectors.to_path_buf(), source })?;
    let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| bad(vectors, format!("not a .npy file: {e}")))?;
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let [rows, width] = shape[..] else {
        return Err(bad(vectors, format!("shape {shape:?}, expected (words, width)")));
    };
    let descr = npy.dtype().descr();
    let data: Vec<f32> = match descr.as_str() {
        "'<f4'" | "<f4" => npy.into_vec::<f32>().map_err(|e| bad(vectors, e.to_string()))?,
        "'<f8'" | "<f8" => {
            npy.into_vec::<f64>().map_err(|e| bad(vectors, e.to_string()))?.into_iter().map(|v| v as f32).collect()
        }
        other => return Err(bad(vectors, format!("dtype {other}, expected float32 or float64"))),
    };
    let index_bytes =
        std::fs::read(index).map_err(|source| m2dm_core::Error::Read { path: index.to_path_buf(), source })?;
    let map = super::pickle::read_str_int_dict(&index_bytes)
        .map_err(|e| bad(index, format!("not a pickled {{word: row}} dict: {e}")))?;
    let mut words: Vec<Option<String>> = vec![None; rows];
    for (word, row) in map {
        let row = usize::try_from(row).ok().filter(|&r| r < rows).ok_or_else(|| {
            bad(index, format!("row {row} of `{word}` is outside the {rows} rows of {}", vectors.display()))
        })?;
        words[row] = Some(word);
    }
    // Rows no word names keep a placeholder no token can match.
    let words = words.into_iter().enumerate().map(|(i, w)| w.unwrap_or_else(|| format!("\u{0}row{i}"))).collect();
    let vocabulary = WordVocabulary::new(words).map_err(|e| bad(index, e.to_string()))?;
    Ok((vocabulary, data, width))
}

/// Load a published evaluator ([`PublishedFiles`]); `fallback_stats` normalise motions when there is no `meta/`.
///
/// # Errors
/// [`EvaluatorError::Pytorch`] or [`EvaluatorError::Import`] naming the file and key at fault.
pub fn load_published<B: Backend>(
    files: &PublishedFiles,
    fallback_stats: Option<&MeanStd>,
    device: &B::Device,
) -> Result<Evaluator<B>, EvaluatorError> {
    for path in [&files.vectors, &files.index] {
        if !path.is_file() {
            return Err(EvaluatorError::Import {
                path: path.clone(),
                reason: format!(
                    "missing: the published evaluator {} needs its GloVe files our_vab_data.npy and our_vab_idx.pkl \
                     beside it or in glove/",
                    files.checkpoint.display()
                ),
            });
        }
    }
    let path = &files.checkpoint;
    let mov = StateDict::read(path, "movement_encoder")?;
    let text = StateDict::read(path, "text_encoder")?;
    let motion = StateDict::read(path, "motion_encoder")?;
    let config = config_of(&mov, &text, &motion)?;
    let (vocabulary, vectors, width) = read_glove(&files.vectors, &files.index)?;
    if width != config.dim_word {
        return Err(EvaluatorError::Import {
            path: files.vectors.clone(),
            reason: format!("word vectors of width {width}, but the text encoder takes {}", config.dim_word),
        });
    }
    let stats = match (&files.meta, fallback_stats) {
        (Some((mean, std)), _) => MeanStd {
            mean: m2dm_core::npy::read_vector(mean, config.dim_pose)?,
            std: m2dm_core::npy::read_vector(std, config.dim_pose)?,
        },
        (None, Some(stats)) => stats.clone(),
        (None, None) => {
            return Err(EvaluatorError::Import {
                path: path.clone(),
                reason: "no meta/mean.npy and meta/std.npy beside it, and no data statistics given".into(),
            });
        }
    };
    if stats.dim() != config.dim_pose {
        return Err(EvaluatorError::Import {
            path: path.clone(),
            reason: format!("the motion statistics have {} dims, the evaluator takes {}", stats.dim(), config.dim_pose),
        });
    }
    let mut nets = config.init::<B>(vocabulary.len(), device);
    let table = Tensor::<B, 2>::from_data(TensorData::new(vectors, [vocabulary.len(), width]), device);
    nets.word_vectors.weight = Param::from_tensor(table).set_require_grad(false);
    nets.movement_encoder = MovementConvEncoder {
        conv1: mov.conv("main.0", nets.movement_encoder.conv1, device)?,
        conv2: mov.conv("main.3", nets.movement_encoder.conv2, device)?,
        out_net: mov.linear("out_net", config.dim_movement_latent, config.dim_movement_latent, device)?,
        ..nets.movement_encoder
    };
    let t = nets.text_encoder;
    nets.text_encoder = TextEncoderBiGruCo {
        pos_emb: text.linear("pos_emb", config.dim_pos_ohot, config.dim_word, device)?,
        input_emb: text.linear("input_emb", config.dim_word, config.dim_text_hidden, device)?,
        gru: text.bigru(t.gru, device)?,
        output_net: text.output_net(t.output_net, device)?,
        hidden: Param::from_tensor(text.tensor::<B, 3>("hidden", [2, 1, config.dim_text_hidden], device)?),
    };
    let m = nets.motion_encoder;
    nets.motion_encoder = MotionEncoderBiGruCo {
        input_emb: motion.linear("input_emb", config.dim_movement_latent, config.dim_motion_hidden, device)?,
        gru: motion.bigru(m.gru, device)?,
        output_net: motion.output_net(m.output_net, device)?,
        hidden: Param::from_tensor(motion.tensor::<B, 3>("hidden", [2, 1, config.dim_motion_hidden], device)?),
    };
    Ok(Evaluator { config, nets, vocabulary, stats, source: EvaluatorSource::Published(path.clone()) })
}
