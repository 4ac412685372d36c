//! Borrowed weight views, checked once against the configuration.

use core::fmt::{self, Write as _};

use super::config::{CorrectorConfig, MAX_BLOCKS};

/// One tensor handed to [`CorrectorWeights::from_tensors`]: its shape and its `f32` data
/// (row-major, `shape.iter().product()` values).
#[derive(Clone, Copy, Debug)]
pub struct TensorView<'w> {
    /// The dimensions, outermost first (`[out, in]` for a Linear weight).
    pub shape: &'w [usize],
    /// The values.
    pub data: &'w [f32],
}

/// Where [`CorrectorWeights::from_tensors`] finds tensors by name (a safetensors file, a C host's
/// table, a test's list).
pub trait TensorSource<'w> {
    /// The tensor called `name`, if there is one.
    fn tensor(&self, name: &str) -> Option<TensorView<'w>>;
}

impl<'w, F: Fn(&str) -> Option<TensorView<'w>>> TensorSource<'w> for F {
    fn tensor(&self, name: &str) -> Option<TensorView<'w>> {
        self(name)
    }
}

impl<'w> TensorSource<'w> for [(&str, TensorView<'w>)] {
    fn tensor(&self, name: &str) -> Option<TensorView<'w>> {
        self.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
    }
}

/// A tensor name built without allocation (`blocks.3.fc1.weight` and the like).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct TensorName {
    buf: [u8; 40],
    len: usize,
}

impl TensorName {
    fn new(args: fmt::Arguments<'_>) -> Self {
        let mut n = Self { buf: [0; 40], len: 0 };
        // A name longer than the buffer is cut (cannot happen for the names built here).
        let _ = n.write_fmt(args);
        n
    }

    /// The name.
    #[must_use]
    pub fn as_str(&self) -> &str {
        core::str::from_utf8(self.buf.get(..self.len).unwrap_or_default()).unwrap_or("?")
    }
}

impl fmt::Write for TensorName {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let free = self.buf.get_mut(self.len..).unwrap_or_default();
        let take = s.len().min(free.len());
        for (d, b) in free.iter_mut().zip(s.as_bytes()) {
            *d = *b;
        }
        self.len += take;
        if take < s.len() { Err(fmt::Error) } else { Ok(()) }
    }
}

impl fmt::Display for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Debug for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// Why a set of tensors is not a corrector of the given configuration. Each names the tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightsError {
    /// The tensor is missing.
    Missing(TensorName),
    /// The tensor has the wrong shape.
    Shape {
        /// Which tensor.
        name: TensorName,
        /// The shape required (unused trailing entries are 0).
        expected: [usize; 2],
        /// Its number of dimensions.
        expected_ndim: usize,
    },
    /// The data length differs from the product of the shape.
    DataLen {
        /// Which tensor.
        name: TensorName,
        /// Floats the shape needs.
        expected: usize,
        /// Floats given.
        got: usize,
    },
    /// A value is NaN or infinite.
    NonFinite {
        /// Which tensor.
        name: TensorName,
        /// Flat index of the first such value.
        index: usize,
    },
}

impl fmt::Display for WeightsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Missing(name) => write!(f, "tensor {name} is missing"),
            Self::Shape { name, expected, expected_ndim } => {
                let shape = expected.get(..*expected_ndim).unwrap_or(expected);
                write!(f, "tensor {name} has the wrong shape, expected {shape:?}")
            }
            Self::DataLen { name, expected, got } => {
                write!(f, "tensor {name}: its shape needs {expected} floats, got {got}")
            }
            Self::NonFinite { name, index } => write!(f, "tensor {name}: value {index} is not finite"),
        }
    }
}

impl core::error::Error for WeightsError {}

/// `y = x Wᵀ + b`, `W` `[out, in]` row-major.
#[derive(Clone, Copy, Debug)]
pub struct Linear<'w> {
    /// `[out, in]`.
    pub weight: &'w [f32],
    /// `[out]`.
    pub bias: &'w [f32],
    /// Output features.
    pub out: usize,
    /// Input features.
    pub inp: usize,
}

/// `LN(x) = (x - mean) / sqrt(var + eps) * weight + bias` over one token's features.
#[derive(Clone, Copy, Debug)]
pub struct LayerNorm<'w> {
    /// `[width]`.
    pub weight: &'w [f32],
    /// `[width]`.
    pub bias: &'w [f32],
}

/// `x + fc2(SiLU(fc1(norm(x))))`.
#[derive(Clone, Copy, Debug)]
pub struct Block<'w> {
    /// The pre-norm.
    pub norm: LayerNorm<'w>,
    /// `Wi -> Wi`.
    pub fc1: Linear<'w>,
    /// `Wi -> Wi`.
    pub fc2: Linear<'w>,
}

/// `SiLU(linear(norm(x)))` between blocks of different widths.
#[derive(Clone, Copy, Debug)]
pub struct Transition<'w> {
    /// `transitions.{i}.0`.
    pub norm: LayerNorm<'w>,
    /// `transitions.{i}.1`, `Wi -> W{i+1}`.
    pub linear: Linear<'w>,
}

/// Every weight of a corrector, borrowed, with shapes checked against a [`CorrectorConfig`].
#[derive(Clone, Copy, Debug)]
pub struct CorrectorWeights<'w> {
    pub(crate) config: CorrectorConfig,
    pub(crate) action_proj: Linear<'w>,
    pub(crate) in_proj: Linear<'w>,
    pub(crate) blocks: [Option<Block<'w>>; MAX_BLOCKS],
    pub(crate) transitions: [Option<Transition<'w>>; MAX_BLOCKS],
    pub(crate) out_norm: LayerNorm<'w>,
    pub(crate) out_proj: Linear<'w>,
}

fn get<'w, S: TensorSource<'w> + ?Sized>(
    src: &S,
    name: TensorName,
    shape: &[usize],
    finite: bool,
) -> Result<&'w [f32], WeightsError> {
    let t = src.tensor(name.as_str()).ok_or(WeightsError::Missing(name))?;
    if t.shape != shape {
        let mut expected = [0; 2];
        for (e, s) in expected.iter_mut().zip(shape) {
            *e = *s;
        }
        return Err(WeightsError::Shape { name, expected, expected_ndim: shape.len() });
    }
    let n: usize = shape.iter().product();
    if t.data.len() != n {
        return Err(WeightsError::DataLen { name, expected: n, got: t.data.len() });
    }
    if finite && let Some(index) = t.data.iter().position(|v| !v.is_finite()) {
        return Err(WeightsError::NonFinite { name, index });
    }
    Ok(t.data)
}

fn linear<'w, S: TensorSource<'w> + ?Sized>(
    src: &S,
    prefix: fmt::Arguments<'_>,
    out: usize,
    inp: usize,
    f: bool,
) -> Result<Linear<'w>, WeightsError> {
    let p = TensorName::new(prefix);
    let weight = get(src, TensorName::new(format_args!("{p}.weight")), &[out, inp], f)?;
    let bias = get(src, TensorName::new(format_args!("{p}.bias")), &[out], f)?;
    Ok(Linear { weight, bias, out, inp })
}

fn layer_norm<'w, S: TensorSource<'w> + ?Sized>(
    src: &S,
    prefix: fmt::Arguments<'_>,
    width: usize,
    f: bool,
) -> Result<LayerNorm<'w>, WeightsError> {
    let p = TensorName::new(prefix);
    let weight = get(src, TensorName::new(format_args!("{p}.weight")), &[width], f)?;
    let bias = get(src, TensorName::new(format_args!("{p}.bias")), &[width], f)?;
    Ok(LayerNorm { weight, bias })
}

impl<'w> CorrectorWeights<'w> {
    /// Looks up every tensor docs/design.md section 5 names for `config` in `source` and checks its shape
    /// (Linear weights `[out, in]`), data length and finiteness; transitions `transitions.{i}.0`
    /// (`LayerNorm`) and `transitions.{i}.1` (Linear) exactly where `W_i != W_{i+1}`.
    ///
    /// Tensors the configuration does not name are not looked at; use
    /// [`CorrectorWeights::is_expected_name`] to reject them.
    ///
    /// # Errors
    /// The first missing, misshaped or non-finite tensor, by name.
    pub fn from_tensors<S: TensorSource<'w> + ?Sized>(
        config: CorrectorConfig,
        source: &S,
    ) -> Result<Self, WeightsError> {
        Self::from_tensors_impl(config, source, true)
    }

    /// [`CorrectorWeights::from_tensors`], with the finiteness scan only when `finite`.
    pub(crate) fn from_tensors_impl<S: TensorSource<'w> + ?Sized>(
        config: CorrectorConfig,
        source: &S,
        f: bool,
    ) -> Result<Self, WeightsError> {
        let (d, a, ea) = (config.token_dim(), config.action_dim(), config.action_embed_dim());
        let action_proj = linear(source, format_args!("action_proj"), ea, a, f)?;
        let in_proj = linear(source, format_args!("in_proj"), config.first_width(), d + ea, f)?;
        let mut blocks = [None; MAX_BLOCKS];
        let mut transitions = [None; MAX_BLOCKS];
        let layers = config.widths().iter().zip(blocks.iter_mut().zip(&mut transitions)).enumerate();
        for (i, (&wi, (block, transition))) in layers {
            *block = Some(Block {
                norm: layer_norm(source, format_args!("blocks.{i}.norm"), wi, f)?,
                fc1: linear(source, format_args!("blocks.{i}.fc1"), wi, wi, f)?,
                fc2: linear(source, format_args!("blocks.{i}.fc2"), wi, wi, f)?,
            });
            if let Some(wn) = config.transition_width(i) {
                *transition = Some(Transition {
                    norm: layer_norm(source, format_args!("transitions.{i}.0"), wi, f)?,
                    linear: linear(source, format_args!("transitions.{i}.1"), wn, wi, f)?,
                });
            }
        }
        let last = config.last_width();
        let out_norm = layer_norm(source, format_args!("out_norm"), last, f)?;
        let out_proj = linear(source, format_args!("out_proj"), d, last, f)?;
        Ok(Self { config, action_proj, in_proj, blocks, transitions, out_norm, out_proj })
    }

    /// Whether `name` is one of the tensors a corrector of `config` has (so a loader can reject
    /// extra tensors, such as `transitions.0.*` where `W0 == W1`).
    #[must_use]
    pub fn is_expected_name(config: &CorrectorConfig, name: &str) -> bool {
        let Some((head, "weight" | "bias")) = name.rsplit_once('.') else {
            return false;
        };
        match head {
            "action_proj" | "in_proj" | "out_norm" | "out_proj" => return true,
            _ => {}
        }
        let mut parts = head.split('.');
        let (Some(kind), Some(idx), Some(sub), None) = (parts.next(), parts.next(), parts.next(), parts.next()) else {
            return false;
        };
        let Ok(i) = idx.parse::<usize>() else { return false };
        // Reject non-canonical spellings such as "01".
        if TensorName::new(format_args!("{i}")).as_str() != idx {
            return false;
        }
        match kind {
            "blocks" => i < config.widths().len() && matches!(sub, "norm" | "fc1" | "fc2"),
            "transitions" => config.has_transition(i) && matches!(sub, "0" | "1"),
            _ => false,
        }
    }

    /// The configuration the weights were checked against.
    #[must_use]
    pub const fn config(&self) -> &CorrectorConfig {
        &self.config
    }
}

/// Where a [`Corrector`](super::Corrector)'s weights live: borrowed views ([`CorrectorWeights`], for
/// an embedded controller with weights in `static` arrays) or a host type that owns them
/// (`LoadedCorrector`, feature `std`), so that a long-lived host object holds
/// one plain `Corrector<LoadedCorrector>` instead of a struct borrowing from a sibling field.
///
/// Invariant: the views that [`WeightSource::weights`] returns were checked against
/// [`WeightSource::config`] (shapes, lengths, finite values) when the source was made; fetching them
/// again copies no data and scans no values.
pub trait WeightSource {
    /// The configuration the weights were checked against.
    fn config(&self) -> &CorrectorConfig;

    /// The weight views, borrowed from `self`.
    ///
    /// # Errors
    /// A source that looks its tensors up again on each call reports one it can no longer find
    /// (cannot happen for the sources of this crate, whose data is immutable once checked).
    fn weights(&self) -> Result<CorrectorWeights<'_>, WeightsError>;
}

impl WeightSource for CorrectorWeights<'_> {
    fn config(&self) -> &CorrectorConfig {
        &self.config
    }

    fn weights(&self) -> Result<CorrectorWeights<'_>, WeightsError> {
        Ok(*self)
    }
}

impl<T: WeightSource + ?Sized> WeightSource for &T {
    fn config(&self) -> &CorrectorConfig {
        (**self).config()
    }

    fn weights(&self) -> Result<CorrectorWeights<'_>, WeightsError> {
        (**self).weights()
    }
}
