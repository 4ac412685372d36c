//! A sliding window of the last `len` values that keeps a sorted copy, so that the median is O(1) and
//! the median absolute deviation O(len) per step, with no allocation.

/// The last `cap <= W` pushed values, in arrival order (`ring`) and in ascending order (`sorted`).
///
/// Invariants: `len <= cap <= W`; `sorted[..len]` is the ascending permutation of the live ring values;
/// every live value is finite (callers push finite values only), so the order is total.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SortedWindow<const W: usize> {
    ring: [f64; W],
    sorted: [f64; W],
    /// Index in `ring` of the oldest live value.
    head: usize,
    len: usize,
    cap: usize,
}

impl<const W: usize> SortedWindow<W> {
    /// An empty window holding at most `cap` values (the caller guarantees `1 <= cap <= W`).
    pub(crate) const fn new(cap: usize) -> Self {
        Self { ring: [0.0; W], sorted: [0.0; W], head: 0, len: 0, cap }
    }

    /// Pushes `x` (finite), dropping the oldest value when the window is full. O(len).
    ///
    /// Panic-free by construction: indices are clamped into the range their invariant already
    /// guarantees (`head < cap`, `len <= cap <= W`) and slices are taken with `get`, which costs a
    /// compare each and lets the compiler drop every bounds check.
    pub(crate) fn push(&mut self, x: f64) {
        let cap = self.cap.min(W);
        if cap == 0 {
            return;
        }
        let len = self.len.min(cap);
        let head = if self.head < cap { self.head } else { 0 };
        if len == cap {
            // Full: `x` takes the oldest value's ring slot and its place in the sorted run, from
            // which it moves to its own place, shifting only the values in between.
            let Some(slot) = self.ring.get_mut(head) else { return };
            let old = core::mem::replace(slot, x);
            self.head = if head + 1 == cap { 0 } else { head + 1 };
            let live = self.sorted.get_mut(..len).unwrap_or_default();
            let (from, to) = (live.partition_point(|v| *v < old), live.partition_point(|v| *v < x));
            if to > from {
                // live[from + 1..to] move one place left, `x` lands at to - 1.
                let between = live.get_mut(from..to).unwrap_or_default();
                between.iter_mut().rev().fold(x, |carry, v| core::mem::replace(v, carry));
            } else {
                // live[to..from] move one place right, `x` lands at to.
                let between = live.get_mut(to..=from).unwrap_or_default();
                between.iter_mut().fold(x, |carry, v| core::mem::replace(v, carry));
            }
            return;
        }
        let i = head + len;
        if let Some(slot) = self.ring.get_mut(if i >= cap { i - cap } else { i }) {
            *slot = x;
        }
        // `len < cap <= W`: the sorted run has room for one more value; the values from `x`'s place
        // on move one place right.
        let live = self.sorted.get_mut(..=len).unwrap_or_default();
        let at = live.get(..len).unwrap_or_default().partition_point(|v| *v < x);
        live.get_mut(at..).unwrap_or_default().iter_mut().fold(x, |carry, v| core::mem::replace(v, carry));
        self.len = len + 1;
    }

    /// The live values in ascending order.
    fn values(&self) -> &[f64] {
        self.sorted.get(..self.len).unwrap_or_default()
    }

    /// `(median, median(|x - median|))` of the live values, numpy's definition (the mean of the two
    /// middle values for even counts); `None` when the window is empty.
    pub(crate) fn median_and_mad(&self) -> Option<(f64, f64)> {
        let s = self.values();
        let median = middle(s)?;
        // Deviations of the values <= median grow leftwards from `split`, those of the values > median
        // grow rightwards from it: merging the two runs yields them in ascending order.
        let split = s.partition_point(|v| *v <= median);
        let (mut left, mut right) = (split, split);
        let mut next = || {
            let dl = left.checked_sub(1).and_then(|i| s.get(i)).map(|v| (v - median).abs());
            let dr = s.get(right).map(|v| (v - median).abs());
            match (dl, dr) {
                (Some(l), Some(r)) if r < l => {
                    right += 1;
                    Some(r)
                }
                (Some(l), _) => {
                    left -= 1;
                    Some(l)
                }
                (None, r) => {
                    right += 1;
                    r
                }
            }
        };
        // Walk the merged deviations up to the middle one(s).
        let n = s.len();
        for _ in 0..(n - 1) / 2 {
            next();
        }
        let lower = next()?;
        // `(a + b) / 2` as numpy computes it (not `f64::midpoint`): the values are bounded, no overflow.
        #[allow(clippy::manual_midpoint)]
        let mad = if n % 2 == 1 { lower } else { (lower + next()?) / 2.0 };
        Some((median, mad))
    }
}

/// The median of an ascending run as numpy computes it; `None` when it is empty.
#[allow(clippy::manual_midpoint)]
fn middle(s: &[f64]) -> Option<f64> {
    let n = s.len();
    let upper = *s.get(n / 2)?;
    Some(if n % 2 == 1 { upper } else { (*s.get(n / 2 - 1)? + upper) / 2.0 })
}

#[cfg(test)]
mod tests {
    use super::SortedWindow;

    #[allow(clippy::manual_midpoint)]
    fn naive(values: &[f64]) -> (f64, f64) {
        let mut v = [0.0; 32];
        let n = values.len();
        v[..n].copy_from_slice(values);
        v[..n].sort_by(f64::total_cmp);
        let med = |s: &[f64]| {
            let n = s.len();
            if n % 2 == 1 { s[n / 2] } else { (s[n / 2 - 1] + s[n / 2]) / 2.0 }
        };
        let m = med(&v[..n]);
        let mut d = [0.0; 32];
        for i in 0..n {
            d[i] = (v[i] - m).abs();
        }
        d[..n].sort_by(f64::total_cmp);
        (m, med(&d[..n]))
    }

    #[test]
    fn matches_sorting_definition_while_sliding() {
        let mut w = SortedWindow::<8>::new(6);
        let mut live = [0.0f64; 6];
        let mut state = 0x2545_f491_u64;
        for step in 0..200usize {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            // Coarse values so that ties (equal values) happen often.
            let x = ((state >> 33) % 7) as f64 * 0.25;
            w.push(x);
            live[step % 6] = x;
            let n = (step + 1).min(6);
            assert_eq!(w.median_and_mad(), Some(naive(&live[..n])), "step {step}");
        }
    }

    #[test]
    fn empty_window_has_no_median() {
        assert_eq!(SortedWindow::<4>::new(4).median_and_mad(), None);
    }
}
