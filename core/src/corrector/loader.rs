//! Loading a corrector from `model.safetensors` + `config.json` (feature `std`).
//!
//! `config.json` holds `token_dim`, `action_dim`, `action_embed_dim`, `widths`, `k_step` and
//! `layer_norm_eps` (default 1e-5); the safetensors file holds exactly the tensors docs/design.md
//! section 5 names for that configuration, all `F32`.

use std::boxed::Box;
use std::fmt;
use std::path::{Path, PathBuf};
use std::string::{String, ToString};
use std::vec::Vec;

use super::config::{CorrectorConfig, CorrectorConfigError};
use super::weights::{CorrectorWeights, TensorView, WeightSource, WeightsError};

/// Why loading failed; each names the file, key or tensor at fault.
#[derive(Debug)]
pub enum LoadError {
    /// A file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The safetensors header or layout is invalid (corrupt or truncated file).
    Safetensors(String),
    /// A tensor is not `F32`.
    Dtype {
        /// The tensor.
        name: String,
        /// Its dtype.
        dtype: String,
    },
    /// A tensor this configuration does not have.
    Unexpected(String),
    /// `config.json` is not valid JSON or lacks / mistypes a key.
    Config(String),
    /// The configuration is invalid.
    BadConfig(CorrectorConfigError),
    /// A tensor is missing, misshaped or non-finite.
    Weights(WeightsError),
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, source } => write!(f, "cannot read {}: {source}", path.display()),
            Self::Safetensors(e) => write!(f, "invalid safetensors file: {e}"),
            Self::Dtype { name, dtype } => write!(f, "tensor {name} has dtype {dtype}, expected F32"),
            Self::Unexpected(name) => write!(f, "tensor {name} is not part of this corrector"),
            Self::Config(e) => write!(f, "invalid config.json: {e}"),
            Self::BadConfig(e) => write!(f, "invalid corrector configuration: {e}"),
            Self::Weights(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for LoadError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// Where one tensor's floats are.
#[derive(Debug)]
struct Entry {
    name: String,
    shape: Vec<usize>,
    /// Byte offset into `bytes` (when `aligned`) or float offset into `copied`.
    start: usize,
    len: usize,
}

/// A corrector's weights owned in memory; [`LoadedCorrector::weights`] hands out borrowed views.
///
/// The file bytes are kept as read; when the tensor data is 4-byte aligned (and the target
/// little-endian) the views point into them, otherwise every tensor is copied once into a
/// `Vec<f32>`.
pub struct LoadedCorrector {
    config: CorrectorConfig,
    bytes: Box<[u32]>,
    copied: Vec<f32>,
    aligned: bool,
    entries: Vec<Entry>,
}

impl fmt::Debug for LoadedCorrector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LoadedCorrector")
            .field("config", &self.config)
            .field("tensors", &self.entries.len())
            .finish_non_exhaustive()
    }
}

fn read(path: &Path) -> Result<Vec<u8>, LoadError> {
    std::fs::read(path).map_err(|source| LoadError::Io { path: path.to_path_buf(), source })
}

fn usize_key(v: &serde_json::Value, key: &str) -> Result<usize, LoadError> {
    v.get(key)
        .ok_or_else(|| LoadError::Config(std::format!("missing key {key:?}")))?
        .as_u64()
        .and_then(|x| usize::try_from(x).ok())
        .ok_or_else(|| LoadError::Config(std::format!("key {key:?} must be a non-negative integer")))
}

/// Parses `config.json` (see the module documentation).
///
/// # Errors
/// Invalid JSON, a missing or mistyped key, an invalid configuration.
pub fn parse_config(text: &str) -> Result<CorrectorConfig, LoadError> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| LoadError::Config(e.to_string()))?;
    let widths: Vec<usize> = v
        .get("widths")
        .and_then(|w| w.as_array())
        .ok_or_else(|| LoadError::Config("missing key \"widths\" (a list of integers)".into()))?
        .iter()
        .map(|x| x.as_u64().and_then(|x| usize::try_from(x).ok()))
        .collect::<Option<_>>()
        .ok_or_else(|| LoadError::Config("\"widths\" must be a list of non-negative integers".into()))?;
    let config = CorrectorConfig::new(
        usize_key(&v, "token_dim")?,
        usize_key(&v, "action_dim")?,
        usize_key(&v, "action_embed_dim")?,
        &widths,
    )
    .map_err(LoadError::BadConfig)?;
    let config = match v.get("k_step") {
        None => config,
        Some(_) => config.with_k_step(usize_key(&v, "k_step")?).map_err(LoadError::BadConfig)?,
    };
    match v.get("layer_norm_eps") {
        None => Ok(config),
        Some(e) => {
            let e = e.as_f64().ok_or_else(|| LoadError::Config("\"layer_norm_eps\" must be a number".into()))?;
            #[allow(clippy::cast_possible_truncation)]
            config.with_layer_norm_eps(e as f32).map_err(LoadError::BadConfig)
        }
    }
}

impl LoadedCorrector {
    /// Reads `dir/model.safetensors` and `dir/config.json`.
    ///
    /// # Errors
    /// See [`LoadError`].
    pub fn from_dir(dir: impl AsRef<Path>) -> Result<Self, LoadError> {
        let dir = dir.as_ref();
        let config_path = dir.join("config.json");
        let text = read(&config_path)?;
        let text = String::from_utf8(text).map_err(|_| LoadError::Config("config.json is not UTF-8".into()))?;
        let config = parse_config(&text)?;
        Self::from_bytes(config, &read(&dir.join("model.safetensors"))?)
    }

    /// Parses a safetensors image for `config`: every tensor must be `F32` and expected by the
    /// configuration, every expected tensor present with its shape and finite.
    ///
    /// # Errors
    /// See [`LoadError`].
    pub fn from_bytes(config: CorrectorConfig, bytes: &[u8]) -> Result<Self, LoadError> {
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| LoadError::Safetensors(e.to_string()))?;
        // Copy the file into u32-aligned storage so that f32 views need no further copy.
        let mut words = std::vec![0u32; bytes.len().div_ceil(4)].into_boxed_slice();
        for (w, c) in words.iter_mut().zip(bytes.chunks(4)) {
            let mut b = [0u8; 4];
            b[..c.len()].copy_from_slice(c);
            *w = u32::from_ne_bytes(b);
        }
        let base = bytes.as_ptr() as usize;
        let mut entries = Vec::new();
        let mut aligned = cfg!(target_endian = "little");
        for (name, view) in st.iter() {
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(LoadError::Dtype { name: name.into(), dtype: std::format!("{:?}", view.dtype()) });
            }
            if !CorrectorWeights::is_expected_name(&config, name) {
                return Err(LoadError::Unexpected(name.into()));
            }
            let data = view.data();
            let start = data.as_ptr() as usize - base;
            aligned &= start.is_multiple_of(4);
            entries.push(Entry { name: name.into(), shape: view.shape().to_vec(), start, len: data.len() / 4 });
        }
        entries.sort_by(|a, b| a.name.cmp(&b.name));
        let mut copied = Vec::new();
        if !aligned {
            for e in &mut entries {
                let raw = &bytes[e.start..e.start + 4 * e.len];
                let at = copied.len();
                copied.extend(raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
                e.start = at;
            }
            words = Box::new([]);
        }
        let me = Self { config, bytes: words, copied, aligned, entries };
        CorrectorWeights::from_tensors(config, &|n: &str| me.view(n)).map_err(LoadError::Weights)?;
        Ok(me)
    }

    fn floats(&self) -> &[f32] {
        if self.aligned { as_f32(&self.bytes) } else { &self.copied }
    }

    fn view(&self, name: &str) -> Option<TensorView<'_>> {
        let i = self.entries.binary_search_by(|e| e.name.as_str().cmp(name)).ok()?;
        let e = &self.entries[i];
        let start = if self.aligned { e.start / 4 } else { e.start };
        Some(TensorView { shape: &e.shape, data: self.floats().get(start..start + e.len)? })
    }

    /// The configuration from `config.json`.
    #[must_use]
    pub const fn config(&self) -> &CorrectorConfig {
        &self.config
    }

    /// Borrowed, checked views of the weights.
    ///
    /// # Errors
    /// Cannot fail for a value built by this type (the tensors were checked at load); kept as a
    /// `Result` so that no path panics.
    pub fn weights(&self) -> Result<CorrectorWeights<'_>, WeightsError> {
        CorrectorWeights::from_tensors_impl(self.config, &|n: &str| self.view(n), false)
    }
}

/// `&[u32]` as `&[f32]` (same size and alignment, every bit pattern valid for both).
/// An owned source: the data was checked in full when it was loaded, so [`WeightSource::weights`] only
/// looks the views up again (a binary search per tensor, no data scanned).
impl WeightSource for LoadedCorrector {
    fn config(&self) -> &CorrectorConfig {
        &self.config
    }

    fn weights(&self) -> Result<CorrectorWeights<'_>, WeightsError> {
        Self::weights(self)
    }
}

#[allow(unsafe_code)]
fn as_f32(words: &[u32]) -> &[f32] {
    // SAFETY: u32 and f32 have the same size (4) and alignment (4), and every 32-bit pattern is a
    // valid f32, so the reinterpreted slice covers exactly the same initialized memory.
    unsafe { core::slice::from_raw_parts(words.as_ptr().cast::<f32>(), words.len()) }
}
