//! How a caller-provided workspace is cut into the buffers of one forward / backward pass.
//!
//! For `L` tokens, `Wm = max W_i` and `n` blocks the workspace holds, in floats:
//! `e: Ea`, `c: W0`, `zc: L W0` (the cached `Z` half of `in_proj`), `x, h: L Wm` (residual stream
//! and a temporary), per block `i` the saved `x̂_i: L Wi`, `1/σ_i: L`, `u_i: L Wi` (pre-activation of
//! `fc1`), per transition the same with `u: L W{i+1}`, for `out_norm` `x̂: L W_last`, `1/σ: L`,
//! `p: L D` (the prediction), `gp: L D`, `g1, g2: L Wm`, `gsum: Wm`, `ge: Ea`, `a_hat, dloss/da_hat: A` each, then the kernel's
//! packing scratch.

use super::CorrectorError;
use super::config::{CorrectorConfig, MAX_BLOCKS};

/// Floats of everything but the kernel scratch for `tokens` tokens, if it fits in `usize`.
pub(crate) fn checked_len(config: &CorrectorConfig, tokens: usize) -> Option<usize> {
    let l = tokens;
    let w0 = config.first_width();
    let wm = config.max_width();
    let (d, ea) = (config.token_dim(), config.action_embed_dim());
    let mut n = ea.checked_add(w0)?;
    let lw = |x: usize| l.checked_mul(x);
    n = n.checked_add(lw(w0)?)?; // zc
    n = n.checked_add(lw(wm)?.checked_mul(4)?)?; // x, h, g1, g2
    n = n.checked_add(saves_len(config, l)?)?;
    n = n.checked_add(lw(d)?.checked_mul(2)?)?; // p, gp
    n.checked_add(wm)?.checked_add(ea)?.checked_add(config.action_dim().checked_mul(2)?)
}

/// Floats of the saved activations.
fn saves_len(config: &CorrectorConfig, l: usize) -> Option<usize> {
    let mut n = 0usize;
    for (i, &wi) in config.widths().iter().enumerate() {
        n = n.checked_add(l.checked_mul(wi.checked_mul(2)?.checked_add(1)?)?)?;
        if let Some(wn) = config.transition_width(i) {
            n = n.checked_add(l.checked_mul(wi.checked_add(1)?.checked_add(wn)?)?)?;
        }
    }
    n.checked_add(l.checked_mul(config.last_width().checked_add(1)?)?)
}

/// Where layer `j`'s saved activations start inside the saves region: `j = 2i` block `i`,
/// `j = 2i + 1` transition `i`, `j = 2n` `out_norm`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SaveOffsets {
    start: [usize; 2 * MAX_BLOCKS + 1],
}

impl SaveOffsets {
    pub(crate) fn new(config: &CorrectorConfig, l: usize) -> Self {
        let w = config.widths();
        let mut start = [0; 2 * MAX_BLOCKS + 1];
        let mut at = 0;
        for (i, (pair, &wi)) in start.as_chunks_mut::<2>().0.iter_mut().zip(w).enumerate() {
            pair[0] = at;
            at += l * (2 * wi + 1);
            pair[1] = at;
            if let Some(wn) = config.transition_width(i) {
                at += l * (wi + 1 + wn);
            }
        }
        // `out_norm`'s, after the last block's pair (`w.len() <= MAX_BLOCKS`).
        if let Some(out_norm) = start.get_mut(2 * w.len()) {
            *out_norm = at;
        }
        Self { start }
    }

    /// Layer `j`'s saved activations: the saves region from its start on.
    pub(crate) fn of<'s>(&self, saves: &'s [f32], j: usize) -> Result<&'s [f32], CorrectorError> {
        let start = self.start.get(j).copied().unwrap_or(usize::MAX);
        saves.get(start..).ok_or(CorrectorError::Workspace { needed: start, given: saves.len() })
    }
}

/// The first `n` floats of the workspace buffer `s`: an error, not a panic, if it is shorter (which
/// [`checked_len`] and the size check of every call rule out).
pub(crate) fn head(s: &mut [f32], n: usize) -> Result<&mut [f32], CorrectorError> {
    let given = s.len();
    s.get_mut(..n).ok_or(CorrectorError::Workspace { needed: n, given })
}

/// [`head`] of a buffer that is only read.
pub(crate) fn head_of(s: &[f32], n: usize) -> Result<&[f32], CorrectorError> {
    s.get(..n).ok_or(CorrectorError::Workspace { needed: n, given: s.len() })
}

/// Splits off the first `n` floats of `s` (a cursor over the remaining workspace).
#[allow(clippy::mut_mut)]
pub(crate) fn take<'a>(s: &mut &'a mut [f32], n: usize) -> &'a mut [f32] {
    let all = core::mem::take(s);
    let (head, tail) = all.split_at_mut(n.min(all.len()));
    *s = tail;
    head
}

/// The buffers of one pass over `l` tokens.
pub(crate) struct Buffers<'a> {
    pub(crate) l: usize,
    pub(crate) e: &'a mut [f32],
    pub(crate) c: &'a mut [f32],
    pub(crate) zc: &'a mut [f32],
    pub(crate) x: &'a mut [f32],
    pub(crate) h: &'a mut [f32],
    pub(crate) saves: &'a mut [f32],
    pub(crate) offsets: SaveOffsets,
    pub(crate) p: &'a mut [f32],
    pub(crate) gp: &'a mut [f32],
    pub(crate) g1: &'a mut [f32],
    pub(crate) g2: &'a mut [f32],
    pub(crate) gsum: &'a mut [f32],
    pub(crate) ge: &'a mut [f32],
    pub(crate) act: &'a mut [f32],
    pub(crate) act_grad: &'a mut [f32],
    pub(crate) scratch: &'a mut [f32],
}

impl<'a> Buffers<'a> {
    /// Cuts `ws` (at least `checked_len(config, l)` floats plus the scratch) into buffers.
    pub(crate) fn split(config: &CorrectorConfig, l: usize, mut ws: &'a mut [f32]) -> Self {
        let (w0, wm) = (config.first_width(), config.max_width());
        let (d, ea) = (config.token_dim(), config.action_embed_dim());
        let saves = saves_len(config, l).unwrap_or(0);
        Self {
            l,
            e: take(&mut ws, ea),
            c: take(&mut ws, w0),
            zc: take(&mut ws, l * w0),
            x: take(&mut ws, l * wm),
            h: take(&mut ws, l * wm),
            saves: take(&mut ws, saves),
            offsets: SaveOffsets::new(config, l),
            p: take(&mut ws, l * d),
            gp: take(&mut ws, l * d),
            g1: take(&mut ws, l * wm),
            g2: take(&mut ws, l * wm),
            gsum: take(&mut ws, wm),
            ge: take(&mut ws, ea),
            act: take(&mut ws, config.action_dim()),
            act_grad: take(&mut ws, config.action_dim()),
            scratch: ws,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{CorrectorConfig, CorrectorError, MAX_BLOCKS, SaveOffsets, checked_len, head, head_of, saves_len};

    #[test]
    fn transitions_and_end_widths_come_from_checked_lookups() {
        let config = CorrectorConfig::new(3, 2, 5, &[4, 4, 6, 2]).expect("a valid configuration");
        let found: [Option<usize>; 5] = core::array::from_fn(|i| config.transition_width(i));
        assert_eq!(found, [None, Some(6), Some(2), None, None]);
        assert_eq!(config.transition_width(usize::MAX), None);
        assert_eq!((config.first_width(), config.last_width()), (4, 2));
        assert!(checked_len(&config, 3).is_some());
    }

    #[test]
    fn short_buffers_and_missing_layers_are_workspace_errors() {
        let mut buf = [0.0f32; 4];
        assert_eq!(head(&mut buf, 4).map(|h| h.len()), Ok(4));
        assert_eq!(head(&mut buf, 5).err(), Some(CorrectorError::Workspace { needed: 5, given: 4 }));
        assert_eq!(head_of(&buf, 9).err(), Some(CorrectorError::Workspace { needed: 9, given: 4 }));

        let config = CorrectorConfig::new(3, 2, 5, &[4, 6]).expect("a valid configuration");
        let l = 2;
        let offsets = SaveOffsets::new(&config, l);
        let saves = [0.0f32; 128];
        let saves = &saves[..saves_len(&config, l).expect("a length")];
        // Block 0, transition 0, block 1, no transition 1, out_norm: x̂, 1/σ, u each.
        let starts = [0, l * 9, l * 9 + l * 11, l * 9 + l * 11 + l * 13, l * 9 + l * 11 + l * 13];
        for (j, start) in starts.iter().enumerate() {
            assert_eq!(offsets.of(saves, j).map(<[f32]>::len), Ok(saves.len() - start), "layer {j}");
        }
        assert!(matches!(offsets.of(saves, 2 * MAX_BLOCKS + 1), Err(CorrectorError::Workspace { .. })));
        assert!(matches!(offsets.of(&saves[..10], 1), Err(CorrectorError::Workspace { needed: 18, given: 10 })));
    }
}
