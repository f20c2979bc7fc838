//! Loading HuggingFace checkpoints into the pretrained text encoders: a key map from checkpoint keys to burn
//! parameter paths, applied through burn-store's [`SafetensorsStore`] with its PyTorch adapter (Linear weights
//! `[out, in]` transposed to burn's `[in, out]`, LayerNorm `weight`/`bias` read as `gamma`/`beta`), and errors
//! that name the checkpoint keys at fault.

use std::path::Path;

use burn::module::Module;
use burn::tensor::backend::Backend;
use burn::tensor::{DType, Element};
use burn_store::{KeyRemapper, ModuleAdapter, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore, TensorSnapshot};

use crate::error::MisshapenTensor;
use crate::{Error, Result};

/// The kind of burn module a checkpoint module maps onto; it fixes the parameter names and layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    /// `Embedding`: `weight` `[n, d]`, as stored.
    Embedding,
    /// `Linear` with bias: `weight` (`[out, in]` in the file, transposed), `bias`.
    Linear,
    /// `Linear` without bias: `weight` only.
    LinearNoBias,
    /// `LayerNorm`: `weight`/`bias` in the file, `gamma`/`beta` in burn.
    LayerNorm,
}

impl Kind {
    /// `(checkpoint leaf, burn leaf)` of each parameter.
    fn leaves(self) -> &'static [(&'static str, &'static str)] {
        match self {
            Kind::Embedding | Kind::LinearNoBias => &[("weight", "weight")],
            Kind::Linear => &[("weight", "weight"), ("bias", "bias")],
            Kind::LayerNorm => &[("weight", "gamma"), ("bias", "beta")],
        }
    }
}

/// One module of the key map: its checkpoint prefix and burn path, `{i}` standing for the layer index.
pub(crate) type ModuleEntry = (&'static str, &'static str, Kind);

/// A concrete key map: every module of a model with the layer index filled in.
#[derive(Clone, Debug)]
pub(crate) struct KeyMap {
    /// `(checkpoint module prefix, burn module path, kind)`.
    modules: Vec<(String, String, Kind)>,
    /// A checkpoint prefix stripped before mapping (BERT checkpoints saved from a task model carry `bert.`).
    strip_prefix: Option<&'static str>,
}

impl KeyMap {
    /// Expands `global` once and `per_layer` for each of `layers` layers.
    pub(crate) fn new(global: &[ModuleEntry], per_layer: &[ModuleEntry], layers: usize) -> KeyMap {
        let own = |(hf, burn, kind): &ModuleEntry| (hf.to_string(), burn.to_string(), *kind);
        let mut modules: Vec<_> = global.iter().map(own).collect();
        for i in 0..layers {
            let index = i.to_string();
            modules.extend(
                per_layer
                    .iter()
                    .map(|(hf, burn, kind)| (hf.replace("{i}", &index), burn.replace("{i}", &index), *kind)),
            );
        }
        KeyMap { modules, strip_prefix: None }
    }

    /// Also accept checkpoint keys that start with `prefix` (it is removed first).
    pub(crate) fn with_optional_prefix(mut self, prefix: &'static str) -> KeyMap {
        self.strip_prefix = Some(prefix);
        self
    }

    /// `(checkpoint key, burn path, kind)` of every parameter.
    pub(crate) fn parameters(&self) -> Vec<(String, String, Kind)> {
        self.modules
            .iter()
            .flat_map(|(hf, burn, kind)| {
                kind.leaves()
                    .iter()
                    .map(move |(hf_leaf, burn_leaf)| (format!("{hf}.{hf_leaf}"), format!("{burn}.{burn_leaf}"), *kind))
            })
            .collect()
    }

    /// The remapper burn-store applies to the checkpoint keys: each module prefix to its burn path (leaves keep
    /// their PyTorch names; the adapter renames LayerNorm's).
    fn remapper(&self) -> Result<KeyRemapper> {
        let escape = |s: &str| s.replace('.', r"\.");
        let mut patterns = Vec::with_capacity(self.modules.len() + 1);
        if let Some(prefix) = self.strip_prefix {
            patterns.push((format!("^{}", escape(prefix)), String::new()));
        }
        patterns.extend(self.modules.iter().map(|(hf, burn, _)| (format!(r"^{}\.", escape(hf)), format!("{burn}."))));
        KeyRemapper::from_patterns(patterns).map_err(|e| Error::invalid("checkpoint key map", e.to_string()))
    }

    /// The checkpoint key and kind of a burn parameter path.
    fn checkpoint_key(&self, burn_path: &str) -> Option<(String, Kind)> {
        self.parameters().into_iter().find(|(_, burn, _)| burn == burn_path).map(|(hf, _, kind)| (hf, kind))
    }
}

/// Casts float tensors of another precision (f16, bf16, f64 checkpoints) to the backend's float type.
#[derive(Clone, Debug)]
struct CastFloats(DType);

impl ModuleAdapter for CastFloats {
    fn adapt(&self, snapshot: &TensorSnapshot) -> TensorSnapshot {
        let is_float = matches!(snapshot.dtype, DType::F16 | DType::BF16 | DType::F32 | DType::F64);
        if !is_float || snapshot.dtype == self.0 {
            return snapshot.clone();
        }
        let data = snapshot.clone_data_fn();
        let target = self.0;
        TensorSnapshot::from_closure(
            std::rc::Rc::new(move || Ok(data()?.convert_dtype(target))),
            target,
            snapshot.shape.clone(),
            snapshot.path_stack.clone().unwrap_or_default(),
            snapshot.container_stack.clone().unwrap_or_default(),
            snapshot.tensor_id.unwrap_or_default(),
        )
    }

    fn clone_box(&self) -> Box<dyn ModuleAdapter> {
        Box::new(self.clone())
    }
}

/// Loads the tensors of the safetensors checkpoint at `path` into `module` through `map`. Keys of the file that
/// the map does not name (a vision tower, a pooler, `position_ids`) are ignored.
///
/// # Errors
///
/// [`Error::Checkpoint`] if the file cannot be read as safetensors, [`Error::CheckpointMismatch`] naming the
/// checkpoint keys the model needs that are missing and those of another shape (shapes in the checkpoint's
/// layout).
pub(crate) fn load_safetensors<B: Backend, M: Module<B> + ModuleSnapshot<B>>(
    mut module: M,
    path: &Path,
    map: &KeyMap,
    model: &str,
) -> Result<M> {
    if !path.is_file() {
        let source = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        return Err(m2dm_core::Error::Read { path: path.to_path_buf(), source }.into());
    }
    let adapter = PyTorchToBurnAdapter.chain(CastFloats(<B::FloatElem as Element>::dtype()));
    let mut store = SafetensorsStore::from_file(path)
        .remap(map.remapper()?)
        .with_from_adapter(adapter)
        .allow_partial(true)
        .validate(false);
    let result =
        module.load_from(&mut store).map_err(|source| Error::Checkpoint { path: path.to_path_buf(), source })?;
    let name = |burn: &str| map.checkpoint_key(burn).map_or_else(|| format!("(burn parameter {burn})"), |(hf, _)| hf);
    let missing: Vec<String> = result.missing.iter().map(|(burn, _)| name(burn)).collect();
    let mut misshapen = Vec::new();
    let mut other = Vec::new();
    for error in &result.errors {
        match error {
            burn_store::ApplyError::ShapeMismatch { path: burn, expected, found } => {
                let (key, kind) = map.checkpoint_key(burn).unwrap_or_else(|| (name(burn), Kind::Embedding));
                // Back to the checkpoint's layout: Linear weights are stored `[out, in]`.
                let layout = |dims: &[usize]| {
                    let mut dims = dims.to_vec();
                    if matches!(kind, Kind::Linear | Kind::LinearNoBias) && key.ends_with(".weight") {
                        dims.reverse();
                    }
                    dims
                };
                let (expected, found) = (layout(expected.as_slice()), layout(found.as_slice()));
                misshapen.push(MisshapenTensor { key, expected, found });
            }
            error => other.push(error.to_string()),
        }
    }
    if !other.is_empty() {
        return Err(Error::invalid(format!("weights in {}", path.display()), other.join("; ")));
    }
    if !missing.is_empty() || !misshapen.is_empty() {
        return Err(Error::CheckpointMismatch {
            path: path.to_path_buf(),
            model: model.to_owned(),
            missing,
            misshapen,
        });
    }
    Ok(module)
}

/// Reads and parses a JSON file.
///
/// # Errors
///
/// [`m2dm_core::Error::Read`] if it cannot be read, [`m2dm_core::Error::Parse`] (with the line) if it is not the JSON
/// expected.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).map_err(|source| m2dm_core::Error::Read { path: path.to_path_buf(), source })?;
    Ok(serde_json::from_str(&text).map_err(|e| m2dm_core::Error::Parse {
        path: path.to_path_buf(),
        line: e.line(),
        problem: e.to_string(),
    })?)
}

/// The checks every transformer config here shares: each of `sizes` at least 1, `heads` dividing `hidden_size`,
/// a positive layer-norm epsilon. `model` names the config in the errors (`CLIP text config`, `BERT config`).
///
/// # Errors
///
/// [`m2dm_core::Error::Invalid`] naming the field at fault.
pub(crate) fn check_transformer_config(
    model: &str,
    sizes: &[(&str, usize)],
    hidden_size: usize,
    heads: usize,
    layer_norm_eps: f64,
) -> Result<()> {
    for (field, value) in sizes {
        if *value == 0 {
            return Err(Error::invalid(format!("{model} `{field}`"), "must be at least 1, got 0"));
        }
    }
    if !hidden_size.is_multiple_of(heads) {
        return Err(Error::invalid(
            format!("{model} `num_attention_heads`"),
            format!("({heads}) must divide hidden_size ({hidden_size})"),
        ));
    }
    if layer_norm_eps.is_nan() || layer_norm_eps <= 0.0 {
        return Err(Error::invalid(format!("{model} `layer_norm_eps`"), "must be positive"));
    }
    Ok(())
}

/// A config check's error for a config read from `path`: an [`m2dm_core::Error::Invalid`] gets the file in front of the
/// field it names.
pub(crate) fn in_config_file(path: &Path, error: Error) -> Error {
    match error {
        Error::Core(m2dm_core::Error::Invalid { what, problem }) => {
            Error::invalid(format!("{}: {what}", path.display()), problem)
        }
        e => e,
    }
}
