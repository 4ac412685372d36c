//! The corrector's shape: `D`, `A`, `Ea`, the block widths, the `LayerNorm` eps.

use core::fmt;

/// The most residual blocks a corrector may have (the authors' largest model has 6).
pub const MAX_BLOCKS: usize = 16;

/// The architecture of one corrector (docs/design.md section 5).
///
/// Invariant: every dimension is at least 1, `1 <= widths().len() <= MAX_BLOCKS`, `eps` is finite
/// and positive, and every buffer size derived for up to [`CorrectorConfig::MAX_TOKENS`] tokens
/// fits in `usize`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CorrectorConfig {
    token_dim: usize,
    action_dim: usize,
    action_embed_dim: usize,
    widths: [usize; MAX_BLOCKS],
    blocks: usize,
    layer_norm_eps: f32,
    k_step: usize,
}

/// Why a [`CorrectorConfig`] cannot exist.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CorrectorConfigError {
    /// A dimension is 0 (names it).
    Zero(&'static str),
    /// `widths` is empty.
    NoBlocks,
    /// More than [`MAX_BLOCKS`] widths.
    TooManyBlocks {
        /// Widths given.
        given: usize,
    },
    /// The `LayerNorm` eps is not finite and positive.
    Eps(f32),
    /// The sizes overflow `usize`.
    TooLarge,
}

impl fmt::Display for CorrectorConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Zero(what) => write!(f, "corrector {what} must be at least 1"),
            Self::NoBlocks => f.write_str("corrector widths must not be empty"),
            Self::TooManyBlocks { given } => {
                write!(f, "corrector has {given} blocks, at most {MAX_BLOCKS} are supported")
            }
            Self::Eps(e) => write!(f, "layer_norm_eps must be finite and positive, got {e}"),
            Self::TooLarge => f.write_str("corrector dimensions overflow usize"),
        }
    }
}

impl core::error::Error for CorrectorConfigError {}

impl CorrectorConfig {
    /// The most tokens any workspace size is computed for (`2^24`).
    pub const MAX_TOKENS: usize = 1 << 24;

    /// The paper's `LayerNorm` eps (torch's default).
    pub const DEFAULT_EPS: f32 = 1e-5;

    /// A corrector with token dim `D`, action dim `A`, action embedding `Ea`, block widths
    /// `widths`, `LayerNorm` eps 1e-5 and `k_step` 1.
    ///
    /// # Errors
    /// A zero dimension or width, no widths or more than [`MAX_BLOCKS`], sizes that overflow.
    pub fn new(
        token_dim: usize,
        action_dim: usize,
        action_embed_dim: usize,
        widths: &[usize],
    ) -> Result<Self, CorrectorConfigError> {
        for (v, what) in
            [(token_dim, "token_dim (D)"), (action_dim, "action_dim (A)"), (action_embed_dim, "action_embed_dim (Ea)")]
        {
            if v == 0 {
                return Err(CorrectorConfigError::Zero(what));
            }
        }
        if widths.is_empty() {
            return Err(CorrectorConfigError::NoBlocks);
        }
        if widths.len() > MAX_BLOCKS {
            return Err(CorrectorConfigError::TooManyBlocks { given: widths.len() });
        }
        if widths.contains(&0) {
            return Err(CorrectorConfigError::Zero("a block width"));
        }
        let mut w = [0; MAX_BLOCKS];
        w[..widths.len()].copy_from_slice(widths);
        let config = Self {
            token_dim,
            action_dim,
            action_embed_dim,
            widths: w,
            blocks: widths.len(),
            layer_norm_eps: Self::DEFAULT_EPS,
            k_step: 1,
        };
        // Every size is a small polynomial in these; bound them so that products cannot overflow.
        let max_w = config.max_width();
        let bound = 1usize << 28;
        if token_dim > bound || action_dim > bound || action_embed_dim > bound || max_w > bound {
            return Err(CorrectorConfigError::TooLarge);
        }
        if super::workspace::checked_len(&config, 1).is_none() {
            return Err(CorrectorConfigError::TooLarge);
        }
        Ok(config)
    }

    /// The same with `LayerNorm` eps `eps`.
    ///
    /// # Errors
    /// `eps` not finite and positive.
    pub fn with_layer_norm_eps(mut self, eps: f32) -> Result<Self, CorrectorConfigError> {
        if !(eps.is_finite() && eps > 0.0) {
            return Err(CorrectorConfigError::Eps(eps));
        }
        self.layer_norm_eps = eps;
        Ok(self)
    }

    /// The same with prediction interval `k_step` (carried for the monitor; the MLP ignores it).
    ///
    /// # Errors
    /// `k_step` is 0.
    pub const fn with_k_step(mut self, k_step: usize) -> Result<Self, CorrectorConfigError> {
        if k_step == 0 {
            return Err(CorrectorConfigError::Zero("k_step"));
        }
        self.k_step = k_step;
        Ok(self)
    }

    /// `D`, the width of one latent token.
    #[must_use]
    pub const fn token_dim(&self) -> usize {
        self.token_dim
    }

    /// `A`, the action dims the corrector sees.
    #[must_use]
    pub const fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// `Ea`, the action embedding width.
    #[must_use]
    pub const fn action_embed_dim(&self) -> usize {
        self.action_embed_dim
    }

    /// The block widths `[W0, ..., W_{n-1}]`.
    #[must_use]
    pub fn widths(&self) -> &[usize] {
        // `blocks <= MAX_BLOCKS` (the invariant), so `get` never gives `None` here.
        self.widths.get(..self.blocks).unwrap_or_default()
    }

    /// The `LayerNorm` eps.
    #[must_use]
    pub const fn layer_norm_eps(&self) -> f32 {
        self.layer_norm_eps
    }

    /// The prediction interval `k`.
    #[must_use]
    pub const fn k_step(&self) -> usize {
        self.k_step
    }

    /// `max_i W_i`.
    #[must_use]
    pub fn max_width(&self) -> usize {
        self.widths().iter().copied().max().unwrap_or(0)
    }

    /// Whether transition `i` (between block `i` and `i + 1`) exists: `W_i != W_{i+1}`.
    #[must_use]
    pub fn has_transition(&self, i: usize) -> bool {
        self.transition_width(i).is_some()
    }

    /// `W_{i+1}`, the output width of transition `i`, if that transition exists (`W_i != W_{i+1}`).
    #[must_use]
    pub(crate) fn transition_width(&self, i: usize) -> Option<usize> {
        match self.widths().get(i..)? {
            &[wi, wn, ..] if wi != wn => Some(wn),
            _ => None,
        }
    }

    /// `W_0`, the width of the first block (0 only for a configuration that broke its invariant).
    #[must_use]
    pub(crate) fn first_width(&self) -> usize {
        self.widths().first().copied().unwrap_or(0)
    }

    /// `W_last`, the width of the last block (0 only for a configuration that broke its invariant).
    #[must_use]
    pub(crate) fn last_width(&self) -> usize {
        self.widths().last().copied().unwrap_or(0)
    }

    /// The number of parameters:
    /// `(A+1)Ea + (D+Ea+1)W0 + Σ_i 2(Wi² + 2Wi) + Σ_{Wi≠Wi+1} (2Wi + (Wi+1)W{i+1}) + 2W_last + (W_last+1)D`.
    #[must_use]
    pub fn param_count(&self) -> usize {
        let (d, a, ea) = (self.token_dim, self.action_dim, self.action_embed_dim);
        let (first, last) = (self.first_width(), self.last_width());
        let mut n = (a + 1) * ea + (d + ea + 1) * first;
        for (i, &wi) in self.widths().iter().enumerate() {
            n += 2 * wi + 2 * (wi * wi + wi);
            if let Some(wn) = self.transition_width(i) {
                n += 2 * wi + (wi + 1) * wn;
            }
        }
        n + 2 * last + (last + 1) * d
    }

    /// Multiply-adds of one token's forward pass through the Linear layers:
    /// `(D+Ea) W0 + Σ 2Wi² + Σ_{transitions} Wi W{i+1} + W_last D` (`action_proj` excluded).
    #[must_use]
    pub fn macs_per_token(&self) -> usize {
        let mut n = (self.token_dim + self.action_embed_dim) * self.first_width();
        for (i, &wi) in self.widths().iter().enumerate() {
            n += 2 * wi * wi;
            if let Some(wn) = self.transition_width(i) {
                n += wi * wn;
            }
        }
        n + self.last_width() * self.token_dim
    }
}
