//! AVX-512 F micro-kernels (16 `f32` lanes, 32 vector registers, FMA on every lane).
//!
//! Entry points are safe: they are only reached after [`super::simd_level`] reported AVX-512 (or
//! the crate was compiled with it) and after the caller checked every slice against the shape, so
//! the raw-pointer arithmetic below stays inside the slices.

use core::arch::x86_64::{
    __m128, __m512, __mmask16, _MM_HINT_T1, _mm_add_ps, _mm_loadu_ps, _mm_prefetch, _mm_storeu_ps, _mm512_add_ps,
    _mm512_castps512_ps128, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_mask_storeu_ps, _mm512_maskz_loadu_ps,
    _mm512_permute_ps, _mm512_permutexvar_ps, _mm512_reduce_add_ps, _mm512_set1_ps, _mm512_setr_epi32,
    _mm512_setzero_ps, _mm512_shuffle_f32x4, _mm512_shuffle_ps, _mm512_storeu_ps, _mm512_unpackhi_ps,
    _mm512_unpacklo_ps,
};

use super::blocking::{Blocking, spread_groups};
use super::detect::{CacheSizes, cache_sizes};
use super::dims::GemmDims;

const NT_MR: usize = 6;
const NT_NR: usize = 4;

/// The dot-product kernel's blocks from the caches: the `k` block `kc` of a 6-row `A` tile fills
/// three quarters of L1d (a multiple of 16 in `[64, 4096]`), and the rows of `W` per block, `kc`
/// floats each, fill half of L2 (at least 8). On a 32 KiB / 1 MiB core: 1024 and 128, the values
/// first tuned there by measurement.
const fn dot_blocks(c: CacheSizes) -> (usize, usize) {
    let kc = c.l1d / 4 * 3 / 4 / NT_MR / 16 * 16;
    let kc = if kc < 64 {
        64
    } else if kc > 4096 {
        4096
    } else {
        kc
    };
    let rows = c.l2 / 4 / 2 / kc;
    (kc, if rows < 8 { 8 } else { rows })
}

/// `[s(v0), s(v1), s(v2), s(v3)]`, each `s` the sum of the 16 lanes.
#[inline]
#[target_feature(enable = "avx512f")]
fn hsum4(v0: __m512, v1: __m512, v2: __m512, v3: __m512) -> __m128 {
    let s01 = _mm512_add_ps(_mm512_shuffle_f32x4(v0, v1, 0x44), _mm512_shuffle_f32x4(v0, v1, 0xEE));
    let s23 = _mm512_add_ps(_mm512_shuffle_f32x4(v2, v3, 0x44), _mm512_shuffle_f32x4(v2, v3, 0xEE));
    // 128-bit quarter q now holds 4 partial sums of v_q.
    let s = _mm512_add_ps(_mm512_shuffle_f32x4(s01, s23, 0x88), _mm512_shuffle_f32x4(s01, s23, 0xDD));
    let s = _mm512_add_ps(s, _mm512_permute_ps(s, 0x4E));
    let s = _mm512_add_ps(s, _mm512_permute_ps(s, 0xB1));
    let idx = _mm512_setr_epi32(0, 4, 8, 12, 0, 4, 8, 12, 0, 4, 8, 12, 0, 4, 8, 12);
    _mm512_castps512_ps128(_mm512_permutexvar_ps(idx, s))
}

/// `C[MR×NR] += A[MR×kc] W[NR×kc]ᵀ` for one register tile; column `j` of the tile is
/// `c[i ldc + j cs]`.
///
/// # Safety
/// AVX-512 F is available; rows `0..MR` of `a` (stride `lda`) and `0..NR` of `w` (stride `ldw`)
/// have `kc` readable floats; `c` has `MR` rows (stride `ldc`) with `NR` writable floats `cs`
/// apart.
#[inline(never)] // its own function: LLVM then allocates the 29 vector registers without spills
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn nt_tile<const MR: usize, const NR: usize>(
    kc: usize,
    a: *const f32,
    lda: usize,
    w: *const f32,
    ldw: usize,
    c: *mut f32,
    ldc: usize,
    cs: usize,
) {
    let mut acc = [[_mm512_setzero_ps(); NR]; MR];
    let full = kc / 16;
    let rem = kc % 16;
    for q in 0..full {
        let off = q * 16;
        // The NR rows of W in registers, each row of A loaded once (24 + 4 + 1 registers).
        let mut y = [_mm512_setzero_ps(); NR];
        for (j, yj) in y.iter_mut().enumerate() {
            // SAFETY: off + 16 <= kc floats of row j of w (contract).
            *yj = unsafe { _mm512_loadu_ps(w.add(j * ldw + off)) };
        }
        for (i, row) in acc.iter_mut().enumerate() {
            // SAFETY: as above for row i of a.
            let x = unsafe { _mm512_loadu_ps(a.add(i * lda + off)) };
            for (r, yj) in row.iter_mut().zip(&y) {
                *r = _mm512_fmadd_ps(x, *yj, *r);
            }
        }
    }
    if rem > 0 {
        let off = full * 16;
        let mask: __mmask16 = (1u16 << rem) - 1;
        let mut x = [_mm512_setzero_ps(); MR];
        for (i, xi) in x.iter_mut().enumerate() {
            // SAFETY: the masked load touches only the `rem` floats left in row i.
            *xi = unsafe { _mm512_maskz_loadu_ps(mask, a.add(i * lda + off)) };
        }
        for j in 0..NR {
            // SAFETY: as above.
            let y = unsafe { _mm512_maskz_loadu_ps(mask, w.add(j * ldw + off)) };
            for (row, xi) in acc.iter_mut().zip(&x) {
                row[j] = _mm512_fmadd_ps(*xi, y, row[j]);
            }
        }
    }
    for (i, row) in acc.iter().enumerate() {
        // SAFETY: row i of c has NR writable floats (contract).
        let ci = unsafe { c.add(i * ldc) };
        if NR == 4 && cs == 1 {
            let s = hsum4(row[0], row[1], row[2], row[3]);
            // SAFETY: 4 = NR consecutive floats.
            unsafe { _mm_storeu_ps(ci, _mm_add_ps(_mm_loadu_ps(ci), s)) };
        } else {
            for (j, v) in row.iter().enumerate() {
                // SAFETY: j < NR, so j cs is one of the tile's columns.
                unsafe { *ci.add(j * cs) += _mm512_reduce_add_ps(*v) };
            }
        }
    }
}

/// Runs the `(mr, nr)` instantiation of [`nt_tile`].
///
/// # Safety
/// As [`nt_tile`] with `MR = mr`, `NR = nr`, `1 <= mr <= 6`, `1 <= nr <= 4`, `cs = 1`.
#[inline]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn nt_dispatch(
    mr: usize,
    nr: usize,
    kc: usize,
    a: *const f32,
    lda: usize,
    w: *const f32,
    ldw: usize,
    c: *mut f32,
    ldc: usize,
) {
    macro_rules! go {
        ($($m:literal, $n:literal);* $(;)?) => {
            match (mr, nr) {
                // SAFETY: forwarded contract.
                $(($m, $n) => unsafe { nt_tile::<$m, $n>(kc, a, lda, w, ldw, c, ldc, 1) },)*
                _ => {}
            }
        };
    }
    go!(6,4; 6,3; 6,2; 6,1; 5,4; 5,3; 5,2; 5,1; 4,4; 4,3; 4,2; 4,1; 3,4; 3,3; 3,2; 3,1; 2,4; 2,3; 2,2; 2,1;
        1,4; 1,3; 1,2; 1,1);
}

/// `C[m×n] += A[m×k] Wᵀ` (bounds checked by the caller).
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_nt(dims: GemmDims, a: &[f32], lda: usize, w: &[f32], ldw: usize, c: &mut [f32], ldc: usize) {
    // SAFETY: this path is only chosen when AVX-512 F is present.
    unsafe { gemm_nt_impl(dims, a, lda, w, ldw, c, ldc) }
}

/// `c[1×n] += a[1×kc] Wᵀ` for one row of `A` (a GEMV): tiles of `DOT_ROW_NW` rows of `W`, tile
/// `t` taking rows `t, t + s, .., t + 7 s` (`s = n / 8`), so that the kernel reads eight long runs
/// of consecutive rows front to back where eight adjacent rows would be eight short streams; the
/// last `n % 8` rows one by one.
///
/// # Safety
/// AVX-512 F; `a` has `kc` readable floats, `w` `n` rows (stride `ldw`) of `kc`, `c` `n` writable
/// floats.
#[target_feature(enable = "avx512f")]
unsafe fn dot_row(n: usize, kc: usize, a: *const f32, w: *const f32, ldw: usize, c: *mut f32) {
    const NW: usize = DOT_ROW_NW;
    let s = n / NW;
    for t in 0..s {
        // SAFETY: rows t + u s < NW s <= n of W and entries t + u s of c, u < NW (the contract).
        unsafe { nt_tile::<1, NW>(kc, a, 0, w.add(t * ldw), s * ldw, c.add(t), 0, s) };
    }
    for j in NW * s..n {
        // SAFETY: row j < n of W, entry j of c.
        unsafe { nt_tile::<1, 1>(kc, a, 0, w.add(j * ldw), ldw, c.add(j), 0, 1) };
    }
}

/// Rows of `W` per [`dot_row`] tile: eight FMA chains in flight.
const DOT_ROW_NW: usize = 8;

#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_nt_impl(dims: GemmDims, a: &[f32], lda: usize, w: &[f32], ldw: usize, c: &mut [f32], ldc: usize) {
    let GemmDims { m, n, k } = dims;
    let (nt_kc, nt_nb) = dot_blocks(cache_sizes());
    // Split k into equal blocks of at most nt_kc (multiples of 16 but the last).
    let blocks = k.div_ceil(nt_kc);
    let kc_step = k.div_ceil(blocks).div_ceil(16) * 16;
    let (pa, pw, pc) = (a.as_ptr(), w.as_ptr(), c.as_mut_ptr());
    let mut kb = 0;
    while kb < k {
        let kc = kc_step.min(k - kb);
        if m == 1 {
            // SAFETY: row 0 of A and all n rows of W from column kb (kb + kc <= k), row 0 of C.
            unsafe { dot_row(n, kc, pa.add(kb), pw.add(kb), ldw, pc) };
            kb += kc;
            continue;
        }
        let mut nb = 0;
        while nb < n {
            let ne = (nb + nt_nb).min(n);
            let mut i = 0;
            while i < m {
                let mr = NT_MR.min(m - i);
                let mut j = nb;
                while j < ne {
                    let nr = NT_NR.min(ne - j);
                    // SAFETY: i + mr <= m rows of A from column kb (kb + kc <= k <= lda), j + nr <= n
                    // rows of W likewise, and rows i..i+mr, columns j..j+nr of C: all inside the
                    // slices the caller checked against (m, n, k) and the strides.
                    unsafe {
                        nt_dispatch(
                            mr,
                            nr,
                            kc,
                            pa.add(i * lda + kb),
                            lda,
                            pw.add(j * ldw + kb),
                            ldw,
                            pc.add(i * ldc + j),
                            ldc,
                        );
                    }
                    j += nr;
                }
                i += mr;
            }
            nb = ne;
        }
        kb += kc;
    }
}

// ---------------------------------------------------------------------------------------------
// Packed outer-product engine: `P[rows×cols] (+)= L[rows×k] · R[k×cols]`.
//
// * `L` is packed per register tile of `H` rows, interleaved (`lp[q * H + r]`, 16×16 in-register
//   transposes), so that the micro-kernel's broadcasts read one stream;
// * `R` is packed into `PK_NR`-column micro-panels `rp[q * PK_NR + s]` (zero past the last
//   column), either copied from a row-major `[k×cols]` matrix or transposed (16×16 in-register
//   transposes) from a row-major `[cols×k]` one;
// * the micro-kernel keeps an `H × 32` tile (`2 H <= 24` accumulators) in registers.
//
// `gemm_nn` is `C = A · B` on this engine; `gemm_nt` is either `C = A · Wᵀ` (W transposed while
// packed) or, for fewer rows, `Cᵀ = W · Aᵀ` into a scratch block that is transposed into `C` at
// the end (transposing `A` and `C` moves `m (n + k)` floats through shuffles instead of `n k`).
// ---------------------------------------------------------------------------------------------

/// Columns of one `R` micro-panel (two vectors).
pub(super) const PK_NR: usize = 32;
/// The tallest register tile.
const PK_MR: usize = 12;

/// Row stride of the `W` panel of `Cᵀ = W · Aᵀ` (plain row copies, [`pack_rows`]): fixed, so the
/// micro-kernel's addresses are constants, at least the largest `kc` (1024), and 16 floats more so
/// that the 12 rows do not fall into the same L1 sets (a 4 KiB stride would).
const LBUF_LD: usize = 1024 + 16;

/// This machine's blocks for the engine ([`Blocking`]: `kc` from L1d for the 32-column panels,
/// the `C` and `Cᵀ` budgets from L2).
pub(super) fn blocking() -> Blocking {
    Blocking::for_machine(PK_NR, PK_MR)
}

/// Rows of `W` per `Cᵀ` block for `m` columns of `Cᵀ` (stride `ldt`): the few-rows budget for at
/// most 128 rows (measured: 64 Ki floats beat 192 Ki at 64×2048×2048 on a 1 MiB L2), else the `C`
/// budget (`Aᵀ` is then packed again for every block, and the larger block wins).
const fn ct_rows(bl: Blocking, m: usize, ldt: usize) -> usize {
    let budget = if m <= 128 { bl.ct_budget_few } else { bl.c_budget };
    let rows = budget / ldt / PK_MR * PK_MR;
    if rows > PK_MR { rows } else { PK_MR }
}

/// Floats of scratch the packed paths need for `m` rows, `n` columns (any `k`) with blocks `bl`.
pub(super) const fn packed_scratch_len(bl: Blocking, m: usize, n: usize) -> usize {
    let kc = bl.kc;
    // `C = A · R`: all rows of A for one k block, plus one R panel.
    let direct = m * kc + kc * PK_NR;
    // `Cᵀ = W · Aᵀ`: every R panel of Aᵀ, one panel of W rows, a block of Cᵀ.
    let ldt = m.div_ceil(16) * 16;
    // An upper bound of `ct_rows(m, ldt) * ldt` that grows with `m` (so the length is monotone).
    let budget = if m <= 128 { bl.ct_budget_few } else { bl.c_budget };
    let ct_max = if budget > PK_MR * ldt { budget } else { PK_MR * ldt };
    let ct = if n * ldt < ct_max { n * ldt } else { ct_max };
    let transposed = m.div_ceil(PK_NR) * PK_NR * kc + PK_MR * LBUF_LD + ct;
    if direct > transposed { direct } else { transposed }
}

/// Height of the register tile that starts at row `i` of `m`: 12, except that a remainder of
/// fewer than 8 rows is merged with the 12 before it and split in two halves (so that all tiles
/// of `m >= 12` rows have at least 6 rows, 12 accumulators).
#[inline]
const fn panel_height(m: usize, i: usize) -> usize {
    let rem = m - i;
    if rem <= PK_MR {
        rem
    } else if rem >= 2 * PK_MR || rem - PK_MR >= 8 {
        PK_MR
    } else {
        rem.div_ceil(2)
    }
}

/// The lane mask of the first `n.min(16)` lanes.
#[inline]
#[allow(clippy::cast_possible_truncation)]
const fn lane_mask(n: usize) -> __mmask16 {
    if n >= 16 { 0xFFFF } else { ((1u32 << n) - 1) as __mmask16 }
}

/// `out[t]` lane `s` = `r[s]` lane `t` (a 16×16 transpose, 64 shuffles).
#[inline]
#[target_feature(enable = "avx512f")]
fn transpose16(r: &[__m512; 16]) -> [__m512; 16] {
    let t: [__m512; 16] = core::array::from_fn(|i| {
        let (a, b) = (r[i & !1], r[i | 1]);
        if i & 1 == 0 { _mm512_unpacklo_ps(a, b) } else { _mm512_unpackhi_ps(a, b) }
    });
    // u[4g + c], 128-bit lane L: rows 4g..4g+4 of column 4L + c.
    let u: [__m512; 16] = core::array::from_fn(|i| {
        let (g, c) = (i / 4, i % 4);
        let (a, b) = (t[4 * g + c / 2], t[4 * g + 2 + c / 2]);
        if c % 2 == 0 { _mm512_shuffle_ps::<0x44>(a, b) } else { _mm512_shuffle_ps::<0xEE>(a, b) }
    });
    let mut out = [_mm512_setzero_ps(); 16];
    for c in 0..4 {
        let v0 = _mm512_shuffle_f32x4::<0x88>(u[c], u[4 + c]);
        let v1 = _mm512_shuffle_f32x4::<0xDD>(u[c], u[4 + c]);
        let w0 = _mm512_shuffle_f32x4::<0x88>(u[8 + c], u[12 + c]);
        let w1 = _mm512_shuffle_f32x4::<0xDD>(u[8 + c], u[12 + c]);
        out[c] = _mm512_shuffle_f32x4::<0x88>(v0, w0);
        out[8 + c] = _mm512_shuffle_f32x4::<0xDD>(v0, w0);
        out[4 + c] = _mm512_shuffle_f32x4::<0x88>(v1, w1);
        out[12 + c] = _mm512_shuffle_f32x4::<0xDD>(v1, w1);
    }
    out
}

/// Cache lines to prefetch (into L2) while a micro-kernel runs: `count` lines of rows of `lines`
/// lines at stride `ld` floats, from line `line` of the row at `base`, one every `every` `k` steps
/// (spread out: bursts of prefetches from memory stall on the line fill buffers).
#[derive(Clone, Copy)]
struct Prefetch {
    base: *const f32,
    ld: usize,
    lines: usize,
    line: usize,
    count: usize,
    every: usize,
}

impl Prefetch {
    const NONE: Self = Self { base: core::ptr::null(), ld: 0, lines: 1, line: 0, count: 0, every: 1 };

    /// The share `part` of `parts` (lines split evenly) of `rows` rows of `cols` floats, for a
    /// micro-kernel of `kc` steps.
    fn share(base: *const f32, ld: usize, rows: usize, cols: usize, part: usize, parts: usize, kc: usize) -> Self {
        // One more line than `cols` needs when the rows do not start on a line.
        let lines = cols.div_ceil(16) + usize::from(base.align_offset(64) != 0 || !ld.is_multiple_of(16));
        let total = rows * lines;
        let per = total.div_ceil(parts);
        let l0 = (part * per).min(total);
        let count = per.min(total - l0);
        Self {
            base: base.wrapping_add(l0 / lines * ld),
            ld,
            lines,
            line: l0 % lines,
            count,
            every: (kc / per.max(1)).max(1),
        }
    }
}

/// `P[H × nr] (+)= L[H × kc] · R[kc × nr]` for one register tile: `lp` the tile's rows of `L`,
/// interleaved (`lp[q * H + i]`, [`pack_l`]) for `LK = 0`, else rows at stride `LK`
/// ([`pack_rows`]),
/// `rp` one packed `R` panel; the tile is added to `P` when `accumulate`, else stored.
///
/// # Safety
/// AVX-512 F; `lp` has `H * kc` readable floats (`LK = 0`) or `H` rows of `kc <= LK` at stride
/// `LK`, `rp` `kc * PK_NR`
/// readable floats; `p` has `H` rows (stride `ldp`) of `nr <= PK_NR` writable floats.
#[inline(never)] // its own function: LLVM keeps the 2H accumulators in registers
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn micro<const H: usize, const LK: usize>(
    kc: usize,
    lp: *const f32,
    rp: *const f32,
    p: *mut f32,
    ldp: usize,
    nr: usize,
    accumulate: bool,
    pf: Prefetch,
) {
    /// `k` steps per prefetch check (the check's branches cost front-end slots that the 24 FMAs of
    /// a step leave almost none of).
    const U: usize = 4;
    let mut acc = [[_mm512_setzero_ps(); 2]; H];
    let (mut pf_row, mut pf_line, mut pf_left, mut pf_wait) = (pf.base, pf.line, pf.count, 0);
    let step = |acc: &mut [[__m512; 2]; H], q: usize| {
        // SAFETY: q < kc: inside the panels (contract).
        let (b0, b1) = unsafe { (_mm512_loadu_ps(rp.add(q * PK_NR)), _mm512_loadu_ps(rp.add(q * PK_NR + 16))) };
        for (i, row) in acc.iter_mut().enumerate() {
            // SAFETY: row i < H, column q < kc of L.
            let x = _mm512_set1_ps(unsafe { *lp.add(if LK == 0 { q * H + i } else { i * LK + q }) });
            row[0] = _mm512_fmadd_ps(x, b0, row[0]);
            row[1] = _mm512_fmadd_ps(x, b1, row[1]);
        }
    };
    let groups = kc / U;
    let every = pf.every.div_ceil(U);
    for g in 0..groups {
        if pf_left > 0 {
            if pf_wait == 0 {
                // A hint only: never faults, whatever the address.
                _mm_prefetch::<_MM_HINT_T1>(pf_row.wrapping_add(16 * pf_line).cast::<i8>());
                pf_line += 1;
                if pf_line == pf.lines {
                    pf_line = 0;
                    pf_row = pf_row.wrapping_add(pf.ld);
                }
                pf_left -= 1;
                pf_wait = every;
            }
            pf_wait -= 1;
        }
        for u in 0..U {
            step(&mut acc, g * U + u);
        }
    }
    for q in groups * U..kc {
        step(&mut acc, q);
    }
    // Lines the groups had no turn for (short panels).
    while pf_left > 0 {
        _mm_prefetch::<_MM_HINT_T1>(pf_row.wrapping_add(16 * pf_line).cast::<i8>());
        pf_line += 1;
        if pf_line == pf.lines {
            pf_line = 0;
            pf_row = pf_row.wrapping_add(pf.ld);
        }
        pf_left -= 1;
    }
    let (m0, m1) = (lane_mask(nr), lane_mask(nr.saturating_sub(16)));
    for (i, row) in acc.iter().enumerate() {
        // SAFETY: row i < H of P; the masked forms touch only its first nr columns.
        unsafe {
            let pi = p.add(i * ldp);
            let v0 = if accumulate { _mm512_add_ps(_mm512_maskz_loadu_ps(m0, pi), row[0]) } else { row[0] };
            _mm512_mask_storeu_ps(pi, m0, v0);
            if m1 != 0 {
                let pi = pi.add(16);
                let v1 = if accumulate { _mm512_add_ps(_mm512_maskz_loadu_ps(m1, pi), row[1]) } else { row[1] };
                _mm512_mask_storeu_ps(pi, m1, v1);
            }
        }
    }
}

/// Runs [`micro`] for `H = h`.
///
/// # Safety
/// As [`micro`], `1 <= h <= PK_MR`.
#[inline]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn micro_h<const LK: usize>(
    h: usize,
    kc: usize,
    lp: *const f32,
    rp: *const f32,
    p: *mut f32,
    ldp: usize,
    nr: usize,
    accumulate: bool,
    pf: Prefetch,
) {
    macro_rules! go {
        ($($h:literal)*) => {
            match h {
                // SAFETY: forwarded contract with H = h.
                $($h => unsafe { micro::<$h, LK>(kc, lp, rp, p, ldp, nr, accumulate, pf) },)*
                _ => {}
            }
        };
    }
    go!(1 2 3 4 5 6 7 8 9 10 11 12);
}

/// `dst[q * rows + r] = src[r * ld + q]` for `r < rows`, `q < kc`: one register tile's rows of `L`,
/// interleaved so that the micro-kernel's broadcasts of a `k` step read consecutive floats (one
/// stream, instead of one per row), by 16×16 in-register transposes.
///
/// # Safety
/// AVX-512 F; `src` has `rows <= 16` rows (stride `ld`) of `kc` readable floats; `dst` has
/// `rows * kc` writable floats.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn pack_l(rows: usize, kc: usize, src: *const f32, ld: usize, dst: *mut f32) {
    let rm = lane_mask(rows);
    let mut q0 = 0;
    while q0 < kc {
        let cols = (kc - q0).min(16);
        let km = lane_mask(cols);
        let mut v = [_mm512_setzero_ps(); 16];
        for (r, vr) in v.iter_mut().enumerate().take(rows) {
            // SAFETY: row r < rows of src, columns q0 .. q0 + cols <= kc (masked).
            *vr = unsafe { _mm512_maskz_loadu_ps(km, src.add(r * ld + q0)) };
        }
        let t = transpose16(&v);
        for (c, tc) in t.iter().enumerate().take(cols) {
            // SAFETY: step q0 + c < kc of dst, its `rows` floats (masked).
            unsafe { _mm512_mask_storeu_ps(dst.add((q0 + c) * rows), rm, *tc) };
        }
        q0 += 16;
    }
}

/// `dst[r * LK + q] = src[r * ld + q]` for `r < rows`, `q < kc`: rows of `L` by plain copies (for
/// an `L` panel that stays in L1, where one stream per row costs nothing and copies are cheaper
/// than [`pack_l`]'s transposes).
///
/// # Safety
/// AVX-512 F; `src` has `rows` rows (stride `ld`) of `kc` readable floats; `dst` has
/// `rows * LK` writable floats; `kc <= LK`.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn pack_rows<const LK: usize>(rows: usize, kc: usize, src: *const f32, ld: usize, dst: *mut f32) {
    let (full, tail) = (kc / 16, lane_mask(kc % 16));
    for r in 0..rows {
        // SAFETY: row r < rows of both; q + 16 <= kc for the full vectors, the masked tail
        // touches only the kc % 16 floats left.
        unsafe {
            let (s, d) = (src.add(r * ld), dst.add(r * LK));
            for v in 0..full {
                _mm512_storeu_ps(d.add(16 * v), _mm512_loadu_ps(s.add(16 * v)));
            }
            if !kc.is_multiple_of(16) {
                _mm512_mask_storeu_ps(d.add(16 * full), tail, _mm512_maskz_loadu_ps(tail, s.add(16 * full)));
            }
        }
    }
}

/// `rp[q * PK_NR + s] = src[q * ld + s]` for `q < kc`, `s < nr` (zero for `nr <= s < PK_NR`).
///
/// # Safety
/// AVX-512 F; `src` has `kc` rows (stride `ld`) of `nr <= PK_NR` readable floats; `rp` has
/// `kc * PK_NR` writable floats.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn pack_r_copy(kc: usize, nr: usize, src: *const f32, ld: usize, rp: *mut f32) {
    let (m0, m1) = (lane_mask(nr), lane_mask(nr.saturating_sub(16)));
    for q in 0..kc {
        // SAFETY: row q < kc of src, masked to its nr floats; 32 floats of row q of the panel.
        unsafe {
            let s = src.add(q * ld);
            let v1 = if m1 == 0 { _mm512_setzero_ps() } else { _mm512_maskz_loadu_ps(m1, s.add(16)) };
            _mm512_storeu_ps(rp.add(q * PK_NR), _mm512_maskz_loadu_ps(m0, s));
            _mm512_storeu_ps(rp.add(q * PK_NR + 16), v1);
        }
    }
}

/// `rp[q * PW + s] = src[s * ld + q]` for `q < kc`, `s < nr` (zero for `nr <= s < PW`): a panel
/// `PW` (16 or [`PK_NR`]) columns wide of `R = Sᵀ` from the row-major `S[cols×k]`.
///
/// # Safety
/// AVX-512 F; `src` has `nr <= PW` rows (stride `ld`) of `kc` readable floats; `rp` has `kc * PW`
/// writable floats.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn pack_r_trans<const PW: usize>(kc: usize, nr: usize, src: *const f32, ld: usize, rp: *mut f32) {
    for half in 0..PW / 16 {
        let rows = nr.saturating_sub(16 * half).min(16);
        let mut q0 = 0;
        while q0 < kc {
            let cols = (kc - q0).min(16);
            let km = lane_mask(cols);
            let mut v = [_mm512_setzero_ps(); 16];
            for (s, vs) in v.iter_mut().enumerate() {
                if s < rows {
                    // SAFETY: row 16 half + s < nr of src, columns q0 .. q0 + cols <= kc (masked).
                    *vs = unsafe { _mm512_maskz_loadu_ps(km, src.add((16 * half + s) * ld + q0)) };
                }
            }
            let t = transpose16(&v);
            for (tt, vt) in t.iter().enumerate() {
                if tt < cols {
                    // SAFETY: row q0 + tt < kc of the panel, its 16 floats of this half.
                    unsafe { _mm512_storeu_ps(rp.add((q0 + tt) * PW + 16 * half), *vt) };
                }
            }
            q0 += 16;
        }
    }
}

/// `C[i][j] += T[j][i]` for `i < m`, `j < nb` (`T` row-major with stride `ldt`).
///
/// # Safety
/// AVX-512 F; `t` has `nb` rows (stride `ldt`) of `m` readable floats; `c` has `m` rows (stride
/// `ldc`) of `nb` writable floats.
#[target_feature(enable = "avx512f")]
unsafe fn transpose_add(m: usize, nb: usize, t: *const f32, ldt: usize, c: *mut f32, ldc: usize) {
    let mut j0 = 0;
    while j0 < nb {
        let rows = (nb - j0).min(16);
        let rm = lane_mask(rows);
        let mut i0 = 0;
        while i0 < m {
            let cols = (m - i0).min(16);
            let cm = lane_mask(cols);
            let mut v = [_mm512_setzero_ps(); 16];
            for (s, vs) in v.iter_mut().enumerate() {
                if s < rows {
                    // SAFETY: row j0 + s < nb of T, columns i0 .. i0 + cols <= m (masked).
                    *vs = unsafe { _mm512_maskz_loadu_ps(cm, t.add((j0 + s) * ldt + i0)) };
                }
            }
            let tr = transpose16(&v);
            for (tt, vt) in tr.iter().enumerate() {
                if tt < cols {
                    // SAFETY: row i0 + tt < m of C, columns j0 .. j0 + rows <= nb (masked).
                    unsafe {
                        let p = c.add((i0 + tt) * ldc + j0);
                        _mm512_mask_storeu_ps(p, rm, _mm512_add_ps(_mm512_maskz_loadu_ps(rm, p), *vt));
                    }
                }
            }
            i0 += 16;
        }
        j0 += 16;
    }
}

/// `C[m×n] += A[m×k] · R` on the packed engine, `R = B` (`[k×n]`, stride `ldb`) or, with
/// `TRANS`, `R = Bᵀ` (`B` is `[n×k]`, a torch `Linear` weight).
///
/// # Safety
/// AVX-512 F; the slices hold the shapes with their strides (checked by the caller); `scratch`
/// has [`packed_scratch_len`] floats.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn packed_direct<const TRANS: bool>(
    bl: Blocking,
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    let GemmDims { m, n, k } = dims;
    let kcb = bl.kc;
    let (lp, rest) = scratch.split_at_mut(m * kcb);
    let rp = &mut rest[..kcb * PK_NR];
    let (lp, rp) = (lp.as_mut_ptr(), rp.as_mut_ptr());
    let (pa, pb, pc) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
    let nc = (bl.c_budget / m / PK_NR * PK_NR).max(PK_NR);
    let mut jc = 0;
    while jc < n {
        let jn = (jc + nc).min(n);
        let mut kb = 0;
        while kb < k {
            let kc = kcb.min(k - kb);
            let mut i = 0;
            while i < m {
                let h = panel_height(m, i);
                // SAFETY: rows i..i+h < m, columns kb..kb+kc of A; h * kc <= h * kcb floats of
                // lp from i * kcb (m * kcb in all).
                unsafe { pack_l(h, kc, pa.add(i * lda + kb), lda, lp.add(i * kcb)) };
                i += h;
            }
            let mut jr = jc;
            while jr < jn {
                let nr = PK_NR.min(jn - jr);
                // SAFETY: columns jr..jr+nr, k range kb..kb+kc of R lie in the checked B.
                unsafe {
                    if TRANS {
                        pack_r_trans::<PK_NR>(kc, nr, pb.add(jr * ldb + kb), ldb, rp);
                    } else {
                        pack_r_copy(kc, nr, pb.add(kb * ldb + jr), ldb, rp);
                    }
                }
                // While this panel is used, prefetch the source of the next one (in loop order).
                let (njr, nkb) = if jr + nr < jn {
                    (jr + nr, kb)
                } else if kb + kc < k {
                    (jc, kb + kc)
                } else {
                    (jn, 0)
                };
                let tiles = m.div_ceil(PK_MR);
                let next = |t: usize| {
                    if njr >= n {
                        Prefetch::NONE
                    } else if TRANS {
                        let (rows, cols) = (PK_NR.min(n - njr), kcb.min(k - nkb));
                        Prefetch::share(pb.wrapping_add(njr * ldb + nkb), ldb, rows, cols, t, tiles, kc)
                    } else {
                        let (rows, cols) = (kcb.min(k - nkb), PK_NR.min(n - njr));
                        Prefetch::share(pb.wrapping_add(nkb * ldb + njr), ldb, rows, cols, t, tiles, kc)
                    }
                };
                let (mut i, mut t) = (0, 0);
                while i < m {
                    let h = panel_height(m, i);
                    // SAFETY: rows i..i+h of the L block, the R panel, rows i..i+h and columns
                    // jr..jr+nr of C.
                    unsafe {
                        micro_h::<0>(h, kc, lp.add(i * kcb), rp, pc.add(i * ldc + jr), ldc, nr, true, next(t));
                    }
                    i += h;
                    t += 1;
                }
                jr += nr;
            }
            kb += kc;
        }
        jc = jn;
    }
}

/// `C[m×n] += A[m×k] · Wᵀ` as `Cᵀ = W · Aᵀ`: `W` rows are copied (no transpose), `Aᵀ` packed
/// once per `k` block and column block, `Cᵀ` accumulated in scratch and transposed into `C`.
///
/// # Safety
/// As [`packed_direct`].
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn packed_transposed(
    bl: Blocking,
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    w: &[f32],
    ldw: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    let GemmDims { m, n, k } = dims;
    let kcb = bl.kc;
    let ldt = m.div_ceil(16) * 16;
    let (rpk, rest) = scratch.split_at_mut(m.div_ceil(PK_NR) * PK_NR * kcb);
    let (lbuf, rest) = rest.split_at_mut(PK_MR * LBUF_LD);
    let nb = ct_rows(bl, m, ldt).min(n);
    let ct = &mut rest[..nb * ldt];
    let (rpk, lbuf, ct) = (rpk.as_mut_ptr(), lbuf.as_mut_ptr(), ct.as_mut_ptr());
    let (pa, pw, pc) = (a.as_ptr(), w.as_ptr(), c.as_mut_ptr());
    let mut jb = 0;
    while jb < n {
        let nbl = nb.min(n - jb);
        let mut kb = 0;
        while kb < k {
            let kc = kcb.min(k - kb);
            let mut ir = 0;
            while ir < m {
                // SAFETY: rows ir..ir+32 (at most m) of A, columns kb..kb+kc; panel ir / 32 of
                // the m.div_ceil(32) panels in rpk.
                unsafe { pack_r_trans::<PK_NR>(kc, PK_NR.min(m - ir), pa.add(ir * lda + kb), lda, rpk.add(ir * kcb)) };
                ir += PK_NR;
            }
            let mut i = 0;
            while i < nbl {
                let h = panel_height(nbl, i);
                // SAFETY: rows jb+i .. jb+i+h < n of W, columns kb..kb+kc; h <= PK_MR rows of lbuf.
                unsafe { pack_rows::<LBUF_LD>(h, kc, pw.add((jb + i) * ldw + kb), ldw, lbuf) };
                // Prefetch the next panel of W rows (in loop order) while this one is used.
                let (ni, nkb) = if i + h < nbl {
                    (jb + i + h, kb)
                } else if kb + kc < k {
                    (jb, kb + kc)
                } else {
                    (jb + nbl, 0)
                };
                let parts = m.div_ceil(PK_NR);
                let mut ir = 0;
                while ir < m {
                    let pf = if ni < n {
                        // The next panel has at most PK_MR rows.
                        let rows = PK_MR.min(n - ni);
                        Prefetch::share(
                            pw.wrapping_add(ni * ldw + nkb),
                            ldw,
                            rows,
                            kcb.min(k - nkb),
                            ir / PK_NR,
                            parts,
                            kc,
                        )
                    } else {
                        Prefetch::NONE
                    };
                    // SAFETY: rows i..i+h < nb of the Cᵀ block, columns ir..ir+nr <= m <= ldt.
                    unsafe {
                        micro_h::<LBUF_LD>(
                            h,
                            kc,
                            lbuf,
                            rpk.add(ir * kcb),
                            ct.add(i * ldt + ir),
                            ldt,
                            PK_NR.min(m - ir),
                            kb > 0,
                            pf,
                        );
                    }
                    ir += PK_NR;
                }
                i += h;
            }
            kb += kc;
        }
        // SAFETY: nbl rows of the Cᵀ block (m columns each), columns jb..jb+nbl of C.
        unsafe { transpose_add(m, nbl, ct, ldt, pc.add(jb), ldc) };
        jb += nbl;
    }
}

/// Rows of `A` up to which `gemm_nn` streams `B` once instead of packing it (a few rows of `C`
/// stay in L1; the product is bound by reading `B`).
const NN_STREAM_MAX_M: usize = 4;

/// `C[R×n] += A[R×k] B` for `R <= NN_STREAM_MAX_M` rows: four rows of `B` at a time, `k / 4`
/// apart, each read once and multiplied into every row of `C` (which stays in L1).
///
/// # Safety
/// AVX-512 F; `a` has `R` rows (stride `lda`) of `k` floats, `b` `k` rows (stride `ldb`) of `n`,
/// `c` `R` rows (stride `ldc`) of `n` writable floats.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn nn_stream<const R: usize>(
    n: usize,
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
) {
    const U: usize = 4;
    // Adds `Σ_t A[i][rows[t]] B[rows[t]]` (t < u) into every row `i` of C.
    let group = |rows: [usize; U], u: usize| {
        // x[i][t] = A[i][rows[t]] broadcast (zero past u, so no row of B past k is ever read).
        let mut x = [[_mm512_setzero_ps(); U]; R];
        for (i, xi) in x.iter_mut().enumerate() {
            for (t, xt) in xi.iter_mut().enumerate().take(u) {
                // SAFETY: row i < R of A, column rows[t] < k.
                *xt = _mm512_set1_ps(unsafe { *a.add(i * lda + rows[t]) });
            }
        }
        let mut j = 0;
        while j < n {
            let mk = lane_mask(n - j);
            let mut bv = [_mm512_setzero_ps(); U];
            for (t, bt) in bv.iter_mut().enumerate().take(u) {
                // SAFETY: row rows[t] < k of B, columns j .. j + 16 (masked to n).
                *bt = unsafe { _mm512_maskz_loadu_ps(mk, b.add(rows[t] * ldb + j)) };
            }
            for (i, xi) in x.iter().enumerate() {
                // SAFETY: row i < R of C, columns j .. j + 16 (masked to n).
                unsafe {
                    let p = c.add(i * ldc + j);
                    let mut v = _mm512_maskz_loadu_ps(mk, p);
                    for (xt, bt) in xi.iter().zip(&bv) {
                        v = _mm512_fmadd_ps(*xt, *bt, v);
                    }
                    _mm512_mask_storeu_ps(p, mk, v);
                }
            }
            j += 16;
        }
    };
    spread_groups::<U>(k, group);
}

/// Rows of `A` from which (and up to [`ROWS_MAX_M`]) a product keeps its output tile in
/// registers and reads the weights in place ([`nt_rows`], [`nn_rows`]); fewer rows stream the
/// weights ([`dot_row`], [`gemm_nt`]'s dot kernel, [`nn_stream`]).
const ROWS_MIN_M: usize = NN_STREAM_MAX_M + 1;

/// Rows of `A` up to which both products keep their output tile in registers ([`nt_rows`],
/// [`nn_rows`]) instead of running on the packed engine (at 16 rows the engine's packing of the
/// weights, used by two tiles only, costs more than reading them in place once).
const ROWS_MAX_M: usize = 16;

/// `C[m×n] += A[m×k] Wᵀ` for `m <= 16` rows as `Cᵀ = W · Aᵀ`, one `H × 16` tile of `Cᵀ` in
/// registers at a time: per `k` block of `kc` steps, `Aᵀ` is packed 16 columns wide into `at` (it
/// then stays in L1) and every step loads one vector of it and broadcasts `H` entries of `W`, read
/// in place, one per row; the tile is transposed into `C` at the end of the block. `W` is read once
/// per block, `H` rows at a time.
///
/// # Safety
/// AVX-512 F; `a` has `m <= 16` rows (stride `lda`) of `k` readable floats, `w` `n` rows (stride
/// `ldw`) of `k`, `c` `m` rows (stride `ldc`) of `n` writable floats; `at` has `16 kc` writable
/// floats.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn nt_rows(
    kc: usize,
    dims: GemmDims,
    a: *const f32,
    lda: usize,
    w: *const f32,
    ldw: usize,
    c: *mut f32,
    ldc: usize,
    at: *mut f32,
) {
    let GemmDims { m, n, k } = dims;
    let mut kb = 0;
    while kb < k {
        let kcb = kc.min(k - kb);
        // SAFETY: rows 0..m <= 16 of A, columns kb..kb+kcb; 16 kcb <= 16 kc floats of at.
        unsafe { pack_r_trans::<16>(kcb, m, a.add(kb), lda, at) };
        let mut j = 0;
        while j < n {
            let h = (n - j).min(16);
            macro_rules! go {
                ($($h:literal)*) => {
                    // SAFETY (every arm): rows j..j+h <= n of W from column kb (kb + kcb <= k),
                    // the packed block of Aᵀ, rows 0..m and columns j..j+h of C.
                    match h {
                        $($h => unsafe { nt_rows_tile::<$h>(kcb, m, w.add(j * ldw + kb), ldw, at, c.add(j), ldc) },)*
                        // h = 16, the only value left.
                        _ => unsafe { nt_rows_tile::<16>(kcb, m, w.add(j * ldw + kb), ldw, at, c.add(j), ldc) },
                    }
                };
            }
            go!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15);
            j += h;
        }
        kb += kcb;
    }
}

/// `C[m×H] += (W[H×kc] · Aᵀ[kc×m])ᵀ` for one tile of [`nt_rows`]: `H` accumulators of 16 lanes
/// (lane `s` of accumulator `r` is `C[s][r]`), transposed into `C` by one 16×16 transpose.
///
/// # Safety
/// AVX-512 F; `w` has `H <= 16` rows (stride `ldw`) of `kc` readable floats, `at` `16 kc` (the
/// packed `Aᵀ`), `c` `m <= 16` rows (stride `ldc`) of `H` writable floats.
#[inline(never)] // its own function: LLVM keeps the H accumulators in registers
#[target_feature(enable = "avx512f")]
unsafe fn nt_rows_tile<const H: usize>(
    kc: usize,
    m: usize,
    w: *const f32,
    ldw: usize,
    at: *const f32,
    c: *mut f32,
    ldc: usize,
) {
    let mut acc = [_mm512_setzero_ps(); 16];
    for q in 0..kc {
        // SAFETY: row q < kc of the packed Aᵀ (16 floats).
        let av = unsafe { _mm512_loadu_ps(at.add(q * 16)) };
        for (r, acc_r) in acc.iter_mut().enumerate().take(H) {
            // SAFETY: row r < H of W, column q < kc.
            let x = _mm512_set1_ps(unsafe { *w.add(r * ldw + q) });
            *acc_r = _mm512_fmadd_ps(x, av, *acc_r);
        }
    }
    let t = transpose16(&acc);
    let mk = lane_mask(H);
    for (s, ts) in t.iter().enumerate().take(m) {
        // SAFETY: row s < m of C, its H columns (masked).
        unsafe {
            let p = c.add(s * ldc);
            _mm512_mask_storeu_ps(p, mk, _mm512_add_ps(_mm512_maskz_loadu_ps(mk, p), *ts));
        }
    }
}

/// `C[H×n] += A[H×k] B` for a few rows, `A` and `B` read in place: per `k` block of `kc` steps and
/// per column tile of `16 NV` columns, `C`'s `H × 16 NV` tile stays in registers while every step
/// broadcasts `H` entries of `A` (whose block stays in L1) and loads `NV` vectors of one row of `B`;
/// each row of `B` is read once per block, front to back, one tile at a time.
///
/// # Safety
/// AVX-512 F; `a` has `H` rows (stride `lda`) of `k` readable floats, `b` `k` rows (stride `ldb`)
/// of `n`, `c` `H` rows (stride `ldc`) of `n` writable floats.
#[inline(never)] // its own function: LLVM keeps the H·NV accumulators in registers
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn nn_rows<const H: usize, const NV: usize>(
    kc: usize,
    n: usize,
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
) {
    let mut kb = 0;
    while kb < k {
        let kcb = kc.min(k - kb);
        let mut j = 0;
        while j < n {
            let mk: [__mmask16; NV] = core::array::from_fn(|v| lane_mask(n.saturating_sub(j + 16 * v)));
            let mut acc = [[_mm512_setzero_ps(); NV]; H];
            for q in kb..kb + kcb {
                let mut bv = [_mm512_setzero_ps(); NV];
                for (v, bt) in bv.iter_mut().enumerate() {
                    // SAFETY: row q < k of B, columns j + 16 v .. + 16 (masked to n).
                    *bt = unsafe { _mm512_maskz_loadu_ps(mk[v], b.add(q * ldb + j + 16 * v)) };
                }
                for (i, row) in acc.iter_mut().enumerate() {
                    // SAFETY: row i < H of A, column q < k.
                    let x = _mm512_set1_ps(unsafe { *a.add(i * lda + q) });
                    for (r, bt) in row.iter_mut().zip(&bv) {
                        *r = _mm512_fmadd_ps(x, *bt, *r);
                    }
                }
            }
            for (i, row) in acc.iter().enumerate() {
                for (v, r) in row.iter().enumerate() {
                    // SAFETY: row i < H of C, columns j + 16 v .. + 16 (masked to n).
                    unsafe {
                        let p = c.add(i * ldc + j + 16 * v);
                        _mm512_mask_storeu_ps(p, mk[v], _mm512_add_ps(_mm512_maskz_loadu_ps(mk[v], p), *r));
                    }
                }
            }
            j += 16 * NV;
        }
        kb += kcb;
    }
}

/// `C[m×n] += A[m×k] B`: streamed for a few rows, held in registers up to 16, else on the packed
/// engine (bounds and scratch checked by the caller).
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_nn(
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    let GemmDims { m, n, k } = dims;
    if m <= NN_STREAM_MAX_M {
        let (pa, pb, pc) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
        let mut i = 0;
        while i < m {
            // SAFETY: AVX-512 F present (this path's precondition); rows i.. of A and C, all of B
            // lie in the checked slices.
            unsafe {
                let (pa, pc) = (pa.add(i * lda), pc.add(i * ldc));
                match m - i {
                    1 => nn_stream::<1>(n, k, pa, lda, pb, ldb, pc, ldc),
                    2 => nn_stream::<2>(n, k, pa, lda, pb, ldb, pc, ldc),
                    3 => nn_stream::<3>(n, k, pa, lda, pb, ldb, pc, ldc),
                    _ => nn_stream::<4>(n, k, pa, lda, pb, ldb, pc, ldc),
                }
            }
            i += NN_STREAM_MAX_M;
        }
        return;
    }
    if m <= ROWS_MAX_M {
        let kc = blocking().kc;
        let (pa, pb, pc) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
        // Two vectors per row below 9 rows, so that at least 10 FMA chains are in flight.
        macro_rules! go {
            ($($h:literal => $nv:literal),*; _ => $last:literal) => {
                // SAFETY (every arm): AVX-512 F present (this path's precondition); all m rows of
                // A and C and all of B lie in the checked slices.
                match m {
                    $($h => unsafe { nn_rows::<$h, $nv>(kc, n, k, pa, lda, pb, ldb, pc, ldc) },)*
                    // m = ROWS_MAX_M, the only value left.
                    _ => unsafe { nn_rows::<$last, 1>(kc, n, k, pa, lda, pb, ldb, pc, ldc) },
                }
            };
        }
        go!(5 => 2, 6 => 2, 7 => 2, 8 => 2, 9 => 1, 10 => 1, 11 => 1, 12 => 1, 13 => 1, 14 => 1, 15 => 1; _ => 16);
        return;
    }
    // SAFETY: this path is only chosen when AVX-512 F is present; slices and scratch checked.
    unsafe { packed_direct::<false>(blocking(), dims, a, lda, b, ldb, c, ldc, scratch) }
}

/// How `gemm_nt` runs a product.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum NtPath {
    /// The dot-product kernel ([`gemm_nt`]): nothing packed.
    Dot,
    /// `C = A · Wᵀ`, `W` transposed while packed.
    Direct,
    /// `Cᵀ = W · Aᵀ`, `A` and `C` transposed.
    Transposed,
    /// `Cᵀ = W · Aᵀ` one register tile at a time, `W` read in place ([`nt_rows`]; at most 16 rows).
    Rows,
}

/// The cheapest [`NtPath`] for a shape, by a cycle model of this engine: tiles run at one
/// 16-lane FMA per cycle and port (`m'·n·k / 32`, `m'` the rows the tiles really compute), a
/// transpose costs a shuffle per float (`/ 4` vector-wide, twice: loads and shuffles share the
/// ports); the dot kernel runs at about half the tile rate. Transposing all of `W` for `Direct`
/// measured about twice the model's cost (`n·k / 2`): with `/ 4`, 16×256×256 ran `Direct` at 24–33%
/// of peak against 30–40% for `Dot`, in alternating runs.
/// From [`ROWS_MIN_M`] to [`ROWS_MAX_M`] rows it is [`NtPath::Rows`] (measured in the products
/// bench on a Zen 4 EPYC: 84–90% of peak at 16×256×256 against 70–84% for `Dot`).
pub(super) fn nt_path(m: usize, n: usize, k: usize) -> NtPath {
    if (ROWS_MIN_M..=ROWS_MAX_M).contains(&m) {
        return NtPath::Rows;
    }
    let tiles = |rows: usize| rows * n * k / 32;
    let dot = 2 * tiles(m);
    let direct = tiles(m) + n * k / 2;
    let transposed = tiles(m.div_ceil(PK_NR) * PK_NR) + m * (n + k) / 4;
    if dot <= direct && dot <= transposed {
        NtPath::Dot
    } else if direct <= transposed {
        NtPath::Direct
    } else {
        NtPath::Transposed
    }
}

/// `C[m×n] += A[m×k] Wᵀ` on the packed engine, in the form `path` (bounds and scratch checked by
/// the caller).
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_nt_packed(
    path: NtPath,
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    w: &[f32],
    ldw: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    match path {
        // SAFETY (all three): this path is only chosen when AVX-512 F is present; slices and
        // scratch checked by the caller.
        NtPath::Transposed => unsafe { packed_transposed(blocking(), dims, a, lda, w, ldw, c, ldc, scratch) },
        NtPath::Direct => unsafe { packed_direct::<true>(blocking(), dims, a, lda, w, ldw, c, ldc, scratch) },
        NtPath::Dot => gemm_nt(dims, a, lda, w, ldw, c, ldc),
        // SAFETY: as above; m <= 16 (the path's domain), and the scratch's packed_scratch_len >=
        // 32 kc floats hold the 16 kc of Aᵀ.
        NtPath::Rows => unsafe {
            nt_rows(blocking().kc, dims, a.as_ptr(), lda, w.as_ptr(), ldw, c.as_mut_ptr(), ldc, scratch.as_mut_ptr());
        },
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;
    use std::vec::Vec;

    use super::{CacheSizes, GemmDims, NtPath, dot_blocks, gemm_nn, gemm_nt_packed, packed_scratch_len};

    #[test]
    fn dot_blocks_follow_the_caches() {
        assert_eq!(dot_blocks(CacheSizes { l1d: 32 * 1024, l2: 1024 * 1024, l3: 1 << 25 }), (1024, 128));
        assert_eq!(dot_blocks(CacheSizes { l1d: 48 * 1024, l2: 2 * 1024 * 1024, l3: 1 << 25 }), (1536, 170));
        assert_eq!(dot_blocks(CacheSizes { l1d: 1024, l2: 4096, l3: 16384 }), (64, 8));
    }

    fn rng_vec(n: usize, seed: &mut u64) -> Vec<f32> {
        (0..n)
            .map(|_| {
                *seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                #[allow(clippy::cast_precision_loss)]
                let v = (*seed >> 40) as f32 / (1u64 << 24) as f32;
                v - 0.5
            })
            .collect()
    }

    /// Every path against an f64 reference on shapes with edges everywhere and (with the small
    /// test budget) several column and `k` blocks.
    #[test]
    fn packed_paths_match_reference() {
        if !std::is_x86_feature_detected!("avx512f") {
            return;
        }
        for &(m, n, k) in
            &[(37, 75, 530), (12, 33, 17), (50, 300, 260), (3, 40, 9), (1, 17, 33), (64, 64, 256), (97, 130, 300)]
        {
            let mut seed = (m * 1000 + n * 10 + k) as u64;
            let (lda, ldw, ldb, ldc) = (k + 3, k + 1, n + 5, n + 2);
            let a = rng_vec(m * lda, &mut seed);
            let w = rng_vec(n * ldw, &mut seed);
            let b = rng_vec(k * ldb, &mut seed);
            let c0 = rng_vec(m * ldc, &mut seed);
            let mut scratch = vec![0.0f32; packed_scratch_len(super::blocking(), m, n)];
            let dims = GemmDims::new(m, n, k);
            let check = |c: &[f32], f: &dyn Fn(usize, usize) -> f64, what: &str| {
                for i in 0..m {
                    for j in 0..n {
                        let r = f64::from(c0[i * ldc + j])
                            + (0..k).map(|p| f64::from(a[i * lda + p]) * f(p, j)).sum::<f64>();
                        let got = f64::from(c[i * ldc + j]);
                        assert!(
                            (got - r).abs() < 1e-4 * (k as f64).sqrt(),
                            "{what} {m}x{n}x{k} at ({i},{j}): {got} vs {r}"
                        );
                    }
                }
            };
            let rows = (m <= 16).then_some(NtPath::Rows);
            for path in [NtPath::Direct, NtPath::Transposed, NtPath::Dot].into_iter().chain(rows) {
                let mut c = c0.clone();
                gemm_nt_packed(path, dims, &a, lda, &w, ldw, &mut c, ldc, &mut scratch);
                check(&c, &|p, j| f64::from(w[j * ldw + p]), "nt");
            }
            let mut c = c0.clone();
            gemm_nn(dims, &a, lda, &b, ldb, &mut c, ldc, &mut scratch);
            check(&c, &|p, j| f64::from(b[p * ldb + j]), "nn");
        }
    }
}
