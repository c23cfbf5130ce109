//! Padded k-grids of Lanczos-interpolated images and their evaluation at linearly mapped
//! (sheared) frequencies.
//!
//! Conventions. Pixel frequencies `q = (q_col, q_row)` are in rad/pixel; world frequencies
//! `k = (k_u, k_v)` in rad/arcsec, related by `q = Jᵀ k` with `Jᵀ = [[dudcol, dvdcol],
//! [dudrow, dvdrow]]`. An image `f` sampled at zero-offset pixels `p` with true centre `c` has
//! the continuous FT `F(q) = Σ_p f_p e^{-i q·(p−c)} · L̂(q_col/2π) L̂(q_row/2π)` when it is
//! Lanczos-interpolated (`L̂` = [`lanczos15_uval`]). On a grid zero-padded to `n_pad`, the sum
//! is exact at `q = 2π a / n_pad`; in between, values are read with the Quintic kernel, as
//! GalSim's `InterpolatedImage` does.
//!
//! An [`ExtGrid`] stores such values for integer `a ∈ [−n_pad/2 − e, n_pad/2 + e)` in both axes
//! (the margin `e` holds the periodic continuation of the DFT times the non-periodic phase and
//! interpolant factors). The metacal stamp grid ([`padded_ext_grid`]) holds the plain DFT
//! instead, and its factors are applied after the interpolation. Storage is row-major
//! (`[a_row][a_col]`): the first interpolation pass runs along rows of constant tap index,
//! which is contiguous and vectorises.

use super::lanczos::{lanczos15_uval, quintic_uval, quintic_weights, quintic_weights_frac};
use num_complex::Complex64 as C64;
use rustfft::{FftDirection, FftPlanner};
use std::cell::RefCell;
use std::f64::consts::PI;

thread_local! {
    static PLANNER: RefCell<FftPlanner<f64>> = RefCell::new(FftPlanner::new());
}

/// Runs `f` with the thread's FFT planner (plans are cached inside it).
pub(crate) fn with_fft<R>(
    n: usize,
    dir: FftDirection,
    f: impl FnOnce(&dyn rustfft::Fft<f64>) -> R,
) -> R {
    let plan = PLANNER.with(|p| p.borrow_mut().plan_fft(n, dir));
    f(plan.as_ref())
}

/// In-place FFTs of length `n` over `data` (consecutive transforms), with the plan's scratch
/// lent from the thread's pool: the same arithmetic as `process`, which allocates it per call.
pub(crate) fn fft_in_place(n: usize, dir: FftDirection, data: &mut [C64]) {
    with_fft(n, dir, |p| {
        crate::scratch::lend(p.get_inplace_scratch_len(), |s| {
            p.process_with_scratch(data, s)
        })
    })
}

/// Smallest `2^k` or `3·2^k` that is ≥ `n` (GalSim's `goodFFTSize`).
pub fn good_fft_size(n: usize) -> usize {
    let n = n.max(2);
    let mut p = 1usize;
    while p < n {
        p <<= 1;
    }
    let t = 3 * (p >> 2);
    if t >= n && t >= 2 { t } else { p }
}

/// Singular values `(major, minor)` of a 2×2 matrix (GalSim's formula for WCS scales).
pub fn singular_values(m: [[f64; 2]; 2]) -> (f64, f64) {
    let h1 = ((m[0][0] + m[1][1]).powi(2) + (m[0][1] - m[1][0]).powi(2)).sqrt();
    let h2 = ((m[0][0] - m[1][1]).powi(2) + (m[0][1] + m[1][0]).powi(2)).sqrt();
    ((h1 + h2) / 2.0, (h1 - h2).abs() / 2.0)
}

/// 2×2 product.
pub fn matmul(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
        ],
    ]
}

/// 2×2 inverse (caller guarantees a nonzero determinant).
pub fn matinv(a: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    let d = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    [[a[1][1] / d, -a[0][1] / d], [-a[1][0] / d, a[0][0] / d]]
}

/// `Σ_k v[k]·w[k]` over six taps, written out so that it compiles to straight-line code, in
/// the order `((v₀w₀ + v₂w₂) + v₄w₄) + ((v₁w₁ + v₃w₃) + v₅w₅)`: the even and odd taps are the
/// two halves of three 256-bit products in the AVX2 second pass, summed vertically first.
#[inline(always)]
fn dot6<T: KVal>(v: &[T], w: &[f64; 6]) -> T {
    let v: &[T; 6] = v.try_into().expect("six taps");
    ((v[0] * w[0] + v[2] * w[2]) + v[4] * w[4]) + ((v[1] * w[1] + v[3] * w[3]) + v[5] * w[5])
}

/// The first pass of a run whose six tap weights change from column to column: for each of
/// the `m` complex columns j, `seg[j] = ((((0 + r₀w₀) + r₁w₁) + …) + r₅w₅)` with `r_k` the
/// value in tap row k (`rows[k][2j..]`, interleaved) and `w_k = ws[k·m + j]`: the same
/// operations in the same order as the portable loop, two columns per 256-bit vector.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn taps_per_column_avx(seg: &mut [f64], rows: &[&[f64]; 6], ws: &[f64], m: usize) {
    use std::arch::x86_64::*;
    assert!(seg.len() >= 2 * m && ws.len() >= 6 * m && rows.iter().all(|r| r.len() >= 2 * m));
    let pairs = m / 2;
    for p in 0..pairs {
        let j = 2 * p;
        // SAFETY: every index below is < 2m (seg, each tap row) or < 6m (ws), checked by the
        // assertion above; unaligned loads and stores.
        unsafe {
            let mut acc = _mm256_setzero_pd();
            for (k, row) in rows.iter().enumerate() {
                let r = _mm256_loadu_pd(row.as_ptr().add(2 * j));
                let w0 = _mm256_broadcast_sd(&*ws.as_ptr().add(k * m + j));
                let w1 = _mm256_broadcast_sd(&*ws.as_ptr().add(k * m + j + 1));
                let w = _mm256_blend_pd::<0b1100>(w0, w1);
                acc = _mm256_add_pd(acc, _mm256_mul_pd(r, w));
            }
            _mm256_storeu_pd(seg.as_mut_ptr().add(2 * j), acc);
        }
    }
    if m % 2 == 1 {
        taps_per_column_tail(seg, rows, ws, m, m - 1);
    }
}

/// The portable per-column first pass for columns `j0..m` (the tail of the SIMD kernels, and
/// the whole run without them).
#[inline(always)]
fn taps_per_column_tail(seg: &mut [f64], rows: &[&[f64]; 6], ws: &[f64], m: usize, j0: usize) {
    for j in j0..m {
        for t in 0..2 {
            let mut acc = 0.0;
            for (k, row) in rows.iter().enumerate() {
                acc += row[2 * j + t] * ws[k * m + j];
            }
            seg[2 * j + t] = acc;
        }
    }
}

/// [`taps_per_column_avx`] four columns at a time: one 256-bit load of four consecutive weights
/// per tap, spread to `[w₀ w₀ w₁ w₁]` and `[w₂ w₂ w₃ w₃]` instead of four broadcasts and two
/// blends (the same products added in the same order, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn taps_per_column_avx2(seg: &mut [f64], rows: &[&[f64]; 6], ws: &[f64], m: usize) {
    use std::arch::x86_64::*;
    assert!(seg.len() >= 2 * m && ws.len() >= 6 * m && rows.iter().all(|r| r.len() >= 2 * m));
    let quads = m / 4;
    for p in 0..quads {
        let j = 4 * p;
        // SAFETY: j + 4 ≤ m, so every index below is < 2m (seg, each tap row) or < 6m (ws),
        // checked by the assertion above; unaligned loads and stores.
        unsafe {
            let mut a0 = _mm256_setzero_pd();
            let mut a1 = _mm256_setzero_pd();
            for (k, row) in rows.iter().enumerate() {
                let w = _mm256_loadu_pd(ws.as_ptr().add(k * m + j));
                let wa = _mm256_permute4x64_pd::<0b01_01_00_00>(w);
                let wb = _mm256_permute4x64_pd::<0b11_11_10_10>(w);
                let r0 = _mm256_loadu_pd(row.as_ptr().add(2 * j));
                let r1 = _mm256_loadu_pd(row.as_ptr().add(2 * j + 4));
                a0 = _mm256_add_pd(a0, _mm256_mul_pd(r0, wa));
                a1 = _mm256_add_pd(a1, _mm256_mul_pd(r1, wb));
            }
            _mm256_storeu_pd(seg.as_mut_ptr().add(2 * j), a0);
            _mm256_storeu_pd(seg.as_mut_ptr().add(2 * j + 4), a1);
        }
    }
    taps_per_column_tail(seg, rows, ws, m, 4 * quads);
}

/// The Quintic weights of the `m` grid columns `ac0..ac0 + m` on the line `y = s·x + t`,
/// tap-major (`ws[k·m + j]` for column `ac0 + j`): exactly [`quintic_weights`]`(s·ac + t)`
/// (the floor is the same value, so every operation and its result is the same).
#[inline(always)]
fn line_weights(ws: &mut [f64], s: f64, t: f64, ac0: i64, m: usize) {
    assert!(ws.len() >= 6 * m);
    for j in 0..m {
        let x = s * (ac0 + j as i64) as f64 + t;
        let w = quintic_weights_frac(x - x.floor());
        for (k, &wk) in w.iter().enumerate() {
            ws[k * m + j] = wk;
        }
    }
}

/// [`line_weights`] compiled with AVX (the loop vectorises; no FMA, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn line_weights_avx(ws: &mut [f64], s: f64, t: f64, ac0: i64, m: usize) {
    line_weights(ws, s, t, ac0, m)
}

/// The first pass of a run whose six tap weights `w` are the same for every column: for each
/// of the `seg.len()` interleaved values `seg[i] = ((((0 + r₀w₀) + r₁w₁) + …) + r₅w₅)` with `r_k`
/// the value in tap row k (`rows[k][i]`): the portable loop's operations in the same
/// order, accumulated in registers four values at a time instead of six passes over `seg`
/// (Reconvolver::apply 4.5 % faster: old and new path alternating in one process, a scratch
/// harness not kept in the tree).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn taps_fixed_avx(seg: &mut [f64], rows: &[&[f64]; 6], w: &[f64]) {
    use std::arch::x86_64::*;
    let n = seg.len();
    assert!(w.len() >= 6 && rows.iter().all(|r| r.len() >= n));
    let full = n / 4 * 4;
    // SAFETY: w has at least six entries (asserted).
    let wv: [__m256d; 6] =
        std::array::from_fn(|k| unsafe { _mm256_broadcast_sd(&*w.as_ptr().add(k)) });
    for i in (0..full).step_by(4) {
        // SAFETY: i + 4 ≤ n, so every load stays inside its tap row (each ≥ n long, asserted)
        // and the store inside seg; unaligned loads and stores.
        unsafe {
            let r = |k: usize| _mm256_loadu_pd(rows[k].as_ptr().add(i));
            let mut acc = _mm256_add_pd(_mm256_setzero_pd(), _mm256_mul_pd(r(0), wv[0]));
            for (k, &wk) in wv.iter().enumerate().skip(1) {
                acc = _mm256_add_pd(acc, _mm256_mul_pd(r(k), wk));
            }
            _mm256_storeu_pd(seg.as_mut_ptr().add(i), acc);
        }
    }
    taps_fixed_tail(seg, rows, w, full);
}

/// The portable fixed-weight first pass for the values `i0..` of `seg` (the tail of
/// [`taps_fixed_avx`], and the whole run without AVX).
#[inline(always)]
fn taps_fixed_tail(seg: &mut [f64], rows: &[&[f64]; 6], w: &[f64], i0: usize) {
    for i in i0..seg.len() {
        let mut acc = 0.0 + rows[0][i] * w[0];
        for (k, &wk) in w.iter().enumerate().take(6).skip(1) {
            acc += rows[k][i] * wk;
        }
        seg[i] = acc;
    }
}

/// One run of the first pass: the AVX/AVX2 kernel where available, else the portable loops
/// (the same products in the same order). `fixed`: one weight set `ws[0..6]` for the run,
/// else six tap-major arrays of `m` weights.
#[inline(always)]
fn first_pass(
    seg: &mut [f64],
    rows: &[&[f64]; 6],
    ws: &[f64],
    fixed: bool,
    m: usize,
    avx: bool,
    avx2: bool,
) {
    if fixed {
        #[cfg(target_arch = "x86_64")]
        if avx {
            // SAFETY: `avx`: the caller checked that the CPU supports AVX.
            unsafe { taps_fixed_avx(seg, rows, ws) };
            return;
        }
        taps_fixed_tail(seg, rows, ws, 0);
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2`: the caller checked that the CPU supports AVX2.
        unsafe { taps_per_column_avx2(seg, rows, ws, m) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if avx {
        // SAFETY: `avx`: the caller checked that the CPU supports AVX.
        unsafe { taps_per_column_avx(seg, rows, ws, m) };
        return;
    }
    let _ = (avx, avx2);
    taps_per_column_tail(seg, rows, ws, m, 0);
}

/// [`dot6`] of the six complex line values at `v` (interleaved) with weights `w`, in dot6's
/// order: three 256-bit products `[v₀w₀ v₁w₁]`, `[v₂w₂ v₃w₃]`, `[v₄w₄ v₅w₅]` summed vertically,
/// then the two halves; returns `[re, im]`.
///
/// # Safety
/// AVX2; `v` must be valid for 12 reads and `w` for 6.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn dot6_avx2(v: *const f64, w: *const f64) -> std::arch::x86_64::__m128d {
    use std::arch::x86_64::*;
    // SAFETY: the caller guarantees 12 readable values at v and 6 at w; unaligned loads.
    unsafe {
        let w03 = _mm256_loadu_pd(w);
        let wa = _mm256_permute4x64_pd::<0b01_01_00_00>(w03); // w0 w0 w1 w1
        let wb = _mm256_permute4x64_pd::<0b11_11_10_10>(w03); // w2 w2 w3 w3
        let w45 = _mm_loadu_pd(w.add(4));
        let wc = _mm256_permute4x64_pd::<0b01_01_00_00>(_mm256_castpd128_pd256(w45));
        let pa = _mm256_mul_pd(_mm256_loadu_pd(v), wa);
        let pb = _mm256_mul_pd(_mm256_loadu_pd(v.add(4)), wb);
        let pc = _mm256_mul_pd(_mm256_loadu_pd(v.add(8)), wc);
        let u = _mm256_add_pd(_mm256_add_pd(pa, pb), pc);
        _mm_add_pd(_mm256_castpd256_pd128(u), _mm256_extractf128_pd::<1>(u))
    }
}

/// The second pass of one line: for each point, [`dot6`] of its six line values with its
/// weights (bit-identical to `dot6`); `sink(k0 + i, value)`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pass2_avx2(
    line: &[C64],
    pts: &[PlanPt],
    w2: &[[f64; 6]],
    k0: usize,
    sink: &mut impl FnMut(usize, C64),
) {
    use std::arch::x86_64::*;
    let lf = as_f64(line);
    for (i, p) in pts.iter().enumerate() {
        let b = p.b as usize;
        let w = &w2[p.w as usize];
        assert!(2 * (b + 6) <= lf.len());
        // SAFETY: AVX2 (this function's feature); 2(b + 6) ≤ lf.len() (asserted) and w has six
        // entries.
        let t = unsafe { dot6_avx2(lf.as_ptr().add(2 * b), w.as_ptr()) };
        let (re, im) = (_mm_cvtsd_f64(t), _mm_cvtsd_f64(_mm_unpackhi_pd(t, t)));
        sink(k0 + i, C64::new(re, im));
    }
}

/// [`pass2_avx2`] with the metacal sink fused: for point i, `acc[idx_i] += v_i · h[i]` with
/// `idx_i = base + wrap(mi_i)·step` (its place in the wrapped output grid), the product formed
/// as num_complex does (`re = vr·hr − vi·hi`, `im = vr·hi + vi·hr`), so the bits equal the
/// portable `acc[idx] += dot6(..) * h`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn pass2_scatter_avx2(
    line: &[C64],
    pts: &[PlanPt],
    w2: &[[f64; 6]],
    h: &[C64],
    (base, step, n): (usize, usize, i64),
    acc: &mut [C64],
) {
    use std::arch::x86_64::*;
    assert_eq!(pts.len(), h.len());
    let lf = as_f64(line);
    let af = as_f64_mut(acc);
    for (p, &h) in pts.iter().zip(h) {
        let b = p.b as usize;
        let w = &w2[p.w as usize];
        let idx = base + wrap_index(p.mi as i64, n) * step;
        assert!(2 * (b + 6) <= lf.len() && 2 * idx + 2 <= af.len());
        // SAFETY: AVX2 (this function's feature); 2(b + 6) ≤ lf.len() and 2·idx + 2 ≤ af.len()
        // (asserted), w has six entries; unaligned loads and stores.
        unsafe {
            let v = dot6_avx2(lf.as_ptr().add(2 * b), w.as_ptr()); // [vr, vi]
            let vs = _mm_shuffle_pd::<0b01>(v, v); // [vi, vr]
            let hr = _mm_set1_pd(h.re);
            let hi = _mm_set1_pd(h.im);
            // [vr·hr − vi·hi, vi·hr + vr·hi]
            let prod = _mm_addsub_pd(_mm_mul_pd(v, hr), _mm_mul_pd(vs, hi));
            let a = af.as_mut_ptr().add(2 * idx);
            _mm_storeu_pd(a, _mm_add_pd(_mm_loadu_pd(a), prod));
        }
    }
}

/// `m mod n` for `|m| < 2n` without an integer division (the wrapped index of output
/// frequency `m` on an `n`-point grid).
#[inline(always)]
pub(crate) fn wrap_index(m: i64, n: i64) -> usize {
    let mut v = m;
    if v < 0 {
        v += n;
        if v < 0 {
            v += n;
        }
    } else if v >= n {
        v -= n;
        if v >= n {
            v -= n;
        }
    }
    debug_assert!((0..n).contains(&v), "{m} not within two periods of {n}");
    v as usize
}

/// The interleaved `[re, im, re, im, …]` view of complex values.
fn as_f64(v: &[C64]) -> &[f64] {
    // SAFETY: `num_complex::Complex<f64>` is `#[repr(C)]` with fields `re, im`: a slice of n
    // of them is 2n contiguous, aligned f64 with the same lifetime.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<f64>(), 2 * v.len()) }
}

/// Mutable [`as_f64`].
fn as_f64_mut(v: &mut [C64]) -> &mut [f64] {
    // SAFETY: as in `as_f64`; the borrow is exclusive for the returned lifetime.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<f64>(), 2 * v.len()) }
}

/// Element types a grid can hold and interpolate.
pub(crate) trait KVal:
    Copy + Default + std::ops::Add<Output = Self> + std::ops::Mul<f64, Output = Self>
{
}
impl<T: Copy + Default + std::ops::Add<Output = T> + std::ops::Mul<f64, Output = T>> KVal for T {}

/// Values on an extended square frequency grid, column-major.
#[derive(Clone, Debug)]
pub(crate) struct ExtGrid<T = C64> {
    /// Padded FFT size.
    pub n: usize,
    /// Margin on each side.
    pub e: usize,
    /// Side length `n + 2e`.
    pub len: usize,
    /// `data[(a_row + off) * len + (a_col + off)]`, `off = n/2 + e`; grids from
    /// [`padded_ext_grid`] hold one more row, `a_row = off`, so that their rows are symmetric
    /// about 0.
    pub data: Vec<T>,
}

impl<T: KVal> ExtGrid<T> {
    #[inline]
    pub fn off(&self) -> i64 {
        (self.n / 2 + self.e) as i64
    }

    /// Lowest and highest valid index.
    #[inline]
    pub fn lo(&self) -> i64 {
        -self.off()
    }
    #[inline]
    pub fn hi(&self) -> i64 {
        self.len as i64 - 1 - self.off()
    }

    #[inline]
    #[allow(dead_code)]
    pub fn get(&self, acol: i64, arow: i64) -> T {
        let o = self.off();
        self.data[((arow + o) as usize) * self.len + (acol + o) as usize]
    }
}

/// Zero-pads a complex `nrow × ncol` row-major image into an `n × n` array (pixel (0,0) at
/// index (0,0)), and returns its 2-D forward DFT `Σ_p f_p e^{-2πi a·p/n}` in column-major
/// order (`out[a_col * n + a_row]`, indices wrapped to `0..n`).
///
/// With `deapodize`, each pixel is first divided by `Q(x_col/n)·Q(x_row/n)` (Q = the Quintic
/// kernel's FT, x = offset from the true centre in pixels): Quintic k-interpolation multiplies
/// the real-space image by exactly that factor (1 − 4e-4 at the edge of a 4×-padded stamp), so
/// the interpolated k-values then correspond to the undistorted image (standard NUFFT gridding
/// correction; GalSim does not do this).
#[inline(always)]
pub(crate) fn padded_dft(
    img: &[C64],
    nrow: usize,
    ncol: usize,
    n: usize,
    deapodize: bool,
) -> Vec<C64> {
    assert!(nrow <= n && ncol <= n);
    // Row transforms of the nonzero rows only.
    // Each buffer is written once, zero padding included (no separate zero-fill pass).
    let zero = C64::new(0.0, 0.0);
    let mut rows = Vec::with_capacity(nrow * n);
    for r in 0..nrow {
        rows.extend_from_slice(&img[r * ncol..(r + 1) * ncol]);
        rows.resize((r + 1) * n, zero);
    }
    if deapodize {
        let fr: Vec<f64> = (0..nrow)
            .map(|r| 1.0 / quintic_uval((r as f64 - (nrow as f64 - 1.0) / 2.0) / n as f64))
            .collect();
        let fc: Vec<f64> = (0..ncol)
            .map(|c| 1.0 / quintic_uval((c as f64 - (ncol as f64 - 1.0) / 2.0) / n as f64))
            .collect();
        for r in 0..nrow {
            for c in 0..ncol {
                rows[r * n + c] *= fr[r] * fc[c];
            }
        }
    }
    with_fft(n, FftDirection::Forward, |f| f.process(&mut rows));
    // Transpose into column-major, then transform each column (contiguous).
    let mut out = Vec::with_capacity(n * n);
    for c in 0..n {
        out.extend((0..nrow).map(|r| rows[r * n + c]));
        out.resize((c + 1) * n, zero);
    }
    with_fft(n, FftDirection::Forward, |f| f.process(&mut out));
    out
}

/// Builds an [`ExtGrid`] from a column-major padded DFT: for each integer `a`, the value is
/// `dft[a mod n] · e^{i q·c} · L̂(q_col/2π) · L̂(q_row/2π)` with `q = 2π a / n` and
/// `c = (c_col, c_row)` the image's true centre, then passed through `post(a_col, a_row, v)`.
pub(crate) fn ext_grid(
    dft: &[C64],
    n: usize,
    e: usize,
    center: (f64, f64),
    post: impl FnMut(i64, i64, C64) -> C64,
) -> ExtGrid {
    let f = ExtFactors::new(n, e, center);
    ext_grid_with(dft, &f, post)
}

/// The separable per-axis factors `e^{i q·c} · L̂(q/2π)` of [`ext_grid`] for one grid geometry
/// `(n, e)` and image centre: data-independent, so callers that build many grids of one
/// geometry compute them once (the Lanczos FT is a few thousand instructions per value).
#[derive(Clone, Debug)]
pub(crate) struct ExtFactors {
    n: usize,
    e: usize,
    fc: Vec<C64>,
    fr: Vec<C64>,
}

impl ExtFactors {
    /// Factors for padded size `n`, margin `e` and image true centre `(c_col, c_row)`.
    pub(crate) fn new(n: usize, e: usize, center: (f64, f64)) -> ExtFactors {
        let len = n + 2 * e;
        let off = (n / 2 + e) as i64;
        let h = 2.0 * PI / n as f64;
        let (c_col, c_row) = center;
        let fac = |cent: f64| -> Vec<C64> {
            (0..len as i64)
                .map(|i| {
                    let a = i - off;
                    let q = h * a as f64;
                    C64::from_polar(lanczos15_uval(a as f64 / n as f64), q * cent)
                })
                .collect()
        };
        ExtFactors {
            n,
            e,
            fc: fac(c_col),
            fr: fac(c_row),
        }
    }
}

/// [`ext_grid`] with precomputed factors (bit-identical to it).
#[inline(always)]
pub(crate) fn ext_grid_with(
    dft: &[C64],
    f: &ExtFactors,
    mut post: impl FnMut(i64, i64, C64) -> C64,
) -> ExtGrid {
    let (n, e) = (f.n, f.e);
    let len = n + 2 * e;
    let off = (n / 2 + e) as i64;
    let (fc, fr) = (&f.fc, &f.fr);
    // Row-major fill in storage order (no zero-initialisation; the column-major DFT is read
    // with stride n, and consecutive rows reuse the same cache lines).
    let wcol: Vec<usize> = (0..len as i64)
        .map(|ic| (ic - off).rem_euclid(n as i64) as usize * n)
        .collect();
    let mut data = Vec::with_capacity(len * len);
    // (ir − off) mod n, kept incrementally
    let mut wr = (-off).rem_euclid(n as i64) as usize;
    for (ir, &frr) in fr.iter().enumerate() {
        let ar = ir as i64 - off;
        for (ic, (&wc, &fcc)) in wcol.iter().zip(fc).enumerate() {
            let v = dft[wc + wr] * fcc * frr;
            data.push(post(ic as i64 - off, ar, v));
        }
        wr += 1;
        if wr == n {
            wr = 0;
        }
    }
    ExtGrid { n, e, len, data }
}

/// The extended grid of a stamp's plain DFT about an integer origin pixel: for integer
/// `a = (a_col, a_row)`, `Σ_p img_p e^{-2πi a·(p − o)/n}` with `o = origin = (o_col, o_row)`,
/// the stamp zero-padded to `n × n` (periodic in `a`, so the margin is a copy), for
/// `a_col ∈ [−off, off)` and `a_row ∈ [−off, off]` (one extra row, see [`ExtGrid::data`]). No phase or
/// interpolant factor is applied: the metacal operator multiplies the residual sub-pixel phase
/// `e^{i q·(c − o)}` and the Lanczos FT in at the exact (sheared) frequencies after the Quintic
/// interpolation, as GalSim's `InterpolatedImage` does.
///
/// The image's columns are transformed first (over rows), then each frequency row is
/// transformed along the columns and copied into its (one or two) grid rows, so every write is
/// contiguous. `data` is the storage to reuse (its contents are discarded).
#[inline(always)]
pub(crate) fn padded_ext_grid(
    img: &[C64],
    nrow: usize,
    ncol: usize,
    n: usize,
    e: usize,
    origin: (usize, usize),
    mut data: Vec<C64>,
) -> ExtGrid {
    assert!(nrow <= n && ncol <= n && img.len() == nrow * ncol && e <= n / 2);
    let (o_col, o_row) = origin;
    let len = n + 2 * e;
    let off = n / 2 + e;
    let zero = C64::new(0.0, 0.0);
    // stage 1: t1[c·n + a_row] = Σ_r img[r][c] e^{-2πi a_row (r − o_row)/n}; pixel row r sits
    // at (r − o_row) mod n
    let wrap = |p: usize, o: usize| if p >= o { p - o } else { p + n - o };
    // len + 1 rows: a_row = −off..=off, symmetric about 0 (mirrored plan evaluation)
    let nrows = len + 1;
    data.clear();
    data.reserve(nrows * len);
    let spare = &mut data.spare_capacity_mut()[..nrows * len];
    // the column transforms, one row buffer and the plan's scratch: lent, zero-filled
    let nscratch = with_fft(n, FftDirection::Forward, |p| p.get_inplace_scratch_len());
    crate::scratch::lend_parts([ncol * n, n, nscratch], |[t1, buf, scratch]| {
        for (r, row) in img.chunks_exact(ncol).enumerate() {
            let wr = wrap(r, o_row);
            for (c, &v) in row.iter().enumerate() {
                t1[c * n + wr] = v;
            }
        }
        fft_in_place(n, FftDirection::Forward, t1);
        with_fft(n, FftDirection::Forward, |p| {
            for wr in 0..n {
                buf.fill(zero);
                for c in 0..ncol {
                    buf[wrap(c, o_col)] = t1[c * n + wr];
                }
                p.process_with_scratch(buf, scratch);
                // grid row ir holds a_row = ir − off ≡ wr (mod n); its columns a_col = −off.. are
                // buf[n/2 − e..n] followed by buf[0..n/2 + e]
                let mut ir = (wr + off) % n;
                while ir < nrows {
                    let row = &mut spare[ir * len..(ir + 1) * len];
                    let (left, right) = row.split_at_mut(n - (n / 2 - e));
                    for (o, &v) in left.iter_mut().zip(&buf[n / 2 - e..]) {
                        o.write(v);
                    }
                    for (o, &v) in right.iter_mut().zip(&buf[..off]) {
                        o.write(v);
                    }
                    ir += n;
                }
            }
        });
    });
    // SAFETY: every grid row ir in 0..nrows is ≡ wr + off (mod n) for exactly one wr in 0..n,
    // and each such row is written in full above ((n/2 + e) + (n/2 + e) = len elements).
    unsafe { data.set_len(nrows * len) };
    ExtGrid { n, e, len, data }
}

/// Evaluates `grid` at the index-space points `a = A·m` for integer `m = (m_col, m_row)` with
/// `m_col ∈ [mc0, mc1]`, `m_row ∈ [mr0, mr1]`, keeping only points where `inside(a_col, a_row)`,
/// by two 1-D Quintic passes: along each output line the points `A·m` lie on a straight line in
/// the grid, so the grid is first interpolated along rows at that line's crossings of every
/// grid column, then along the line. This equals a 1-D interpolation of the grid function
/// restricted to the line and costs `~6·(columns + points)` per line instead of 36 per point.
/// Points whose stencil leaves the grid are returned as zero. Calls `sink(m_col, m_row, v)`.
///
/// Equivalent to [`MappedPlan::new`] followed by [`MappedPlan::eval`]; callers that evaluate
/// many grids of one geometry at the same points should keep the plan.
#[allow(clippy::too_many_arguments)]
pub(crate) fn eval_mapped(
    grid: &ExtGrid<C64>,
    a: [[f64; 2]; 2],
    mc: (i64, i64),
    mr: (i64, i64),
    inside: impl Fn(f64, f64) -> bool,
    sink: impl FnMut(i64, i64, C64),
) {
    MappedPlan::new(grid.n, grid.e, a, mc, mr, inside).eval(grid, sink)
}

/// Largest first-pass weight table (bytes) a [`MappedPlan`] stores; larger ones (the sheared
/// g2 types of 128-pixel stamps: 6 MB) are recomputed on every evaluation, which measured
/// faster there (thread CPU, alternating runs) and slower for 64-pixel stamps (1.5 MB).
/// Both give the same bits.
const STORED_WEIGHTS_MAX: usize = 3 << 20;

/// The second output of a mirrored [`MappedPlan::eval_scatter`]: its factors `h` (one per
/// planned point) and the wrapped output grid it accumulates into.
pub(crate) type Mirror<'a> = (&'a [C64], &'a mut [C64]);

/// The highest instruction-set level the plan evaluation may use (the tests run every level).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Simd {
    #[allow(dead_code)]
    None,
    #[allow(dead_code)]
    Avx,
    Avx2,
}

/// One output line of a [`MappedPlan`].
#[derive(Clone, Debug)]
struct PlanLine {
    /// Outer output index.
    mo: i64,
    /// The line `y = s·x + t` in the grid and its first grid column `c0` (index space).
    t: f64,
    c0: i64,
    /// Number of grid columns `c0..=c1` the first pass fills.
    ncols: usize,
    /// Range of this line's runs in `MappedPlan::runs`.
    runs: (usize, usize),
    /// Range of this line's points in `MappedPlan::pts`.
    pts: (usize, usize),
}

/// A run of first-pass columns sharing the tap rows `j0..j0+6`.
#[derive(Clone, Copy, Debug)]
struct PlanRun {
    /// `data` index of (row `j0`, first column of the run).
    base: usize,
    /// Line offsets `c..e` of the run.
    c: usize,
    e: usize,
    /// `wstep` 0: one weight set for the run, at `MappedPlan::w1[w..w + 6]`; 1: one set per
    /// column, stored tap-major at `w1[w..w + 6·(e − c)]`; 2: one set per column, computed when
    /// the plan is evaluated (plans whose stored weights would exceed [`STORED_WEIGHTS_MAX`]).
    w: usize,
    wstep: usize,
}

/// A second-pass point: output inner index, first tap offset in the line, and the index of
/// its weights in `MappedPlan::w2` (12 bytes: the plans are streamed once per stamp and type,
/// so their size is memory traffic).
#[derive(Clone, Copy, Debug)]
struct PlanPt {
    mi: i32,
    b: u32,
    w: u32,
}

/// The data-independent part of [`eval_mapped`] for one grid geometry `(n, e)`, map `A`,
/// output ranges and predicate: which points are kept, the first-pass column ranges, runs and
/// Quintic weights, and the second-pass weights. [`MappedPlan::eval`] then does only the
/// multiply-adds, in exactly the order of the direct evaluation (bit-identical results).
#[derive(Clone, Debug)]
pub(crate) struct MappedPlan {
    n: usize,
    e: usize,
    len: usize,
    inner_is_col: bool,
    max_cols: usize,
    lines: Vec<PlanLine>,
    runs: Vec<PlanRun>,
    /// First-pass weights: six per `wstep` 0 run, six arrays of the run's length per
    /// `wstep` 1 run.
    w1: Vec<f64>,
    /// Slope `s` of the first-pass lines `y = s·x + t`.
    s: f64,
    /// Second-pass weights: one set per inner index when they do not depend on the line
    /// (e.g. the g1 shears), else one per point.
    w2: Vec<[f64; 6]>,
    pts: Vec<PlanPt>,
}

impl MappedPlan {
    /// Plans the evaluation at `a = A·m` on a grid of padded size `n` and margin `e` (see
    /// [`eval_mapped`] for the meaning of the arguments).
    pub(crate) fn new(
        n: usize,
        e: usize,
        a: [[f64; 2]; 2],
        (mc0, mc1): (i64, i64),
        (mr0, mr1): (i64, i64),
        inside: impl Fn(f64, f64) -> bool,
    ) -> MappedPlan {
        let len = n + 2 * e;
        let off = (n / 2 + e) as i64;
        let (lo, hi) = (-off, len as i64 - 1 - off);
        // Choose the inner (varying) output axis so that A[0][inner] is the larger entry.
        let inner_is_col = a[0][0].abs() >= a[0][1].abs();
        let (ai, ao) = if inner_is_col { (0, 1) } else { (1, 0) };
        let (ir, or) = if inner_is_col {
            ((mc0, mc1), (mr0, mr1))
        } else {
            ((mr0, mr1), (mc0, mc1))
        };
        let s = a[1][ai] / a[0][ai];
        let (glo, ghi) = ((lo + 2) as f64, (hi - 3) as f64);
        let mut plan = MappedPlan {
            n,
            e,
            len,
            inner_is_col,
            max_cols: 0,
            lines: Vec::new(),
            runs: Vec::new(),
            w1: Vec::new(),
            s,
            w2: Vec::new(),
            pts: Vec::new(),
        };
        let mut wbuf: Vec<(i64, [f64; 6])> = Vec::with_capacity(len);
        let mut pts: Vec<(i64, f64)> = Vec::with_capacity((ir.1 - ir.0 + 1).max(0) as usize);
        // When X does not depend on the outer index, the pass-2 weights are the same on every line.
        let x_fixed: Option<Vec<(i64, [f64; 6])>> = (a[0][ao] == 0.0).then(|| {
            (ir.0..=ir.1)
                .map(|mi| quintic_weights(a[0][ai] * mi as f64))
                .collect()
        });
        if let Some(v) = &x_fixed {
            plan.w2.extend(v.iter().map(|x| x.1));
        }
        for mo in or.0..=or.1 {
            let t = (a[1][ao] - s * a[0][ao]) * mo as f64;
            pts.clear();
            let (mut xmin, mut xmax) = (f64::INFINITY, f64::NEG_INFINITY);
            for mi in ir.0..=ir.1 {
                let x = a[0][ai] * mi as f64 + a[0][ao] * mo as f64;
                let y = a[1][ai] * mi as f64 + a[1][ao] * mo as f64;
                if !inside(x, y) {
                    continue;
                }
                // floor(x) ∈ [glo, ghi]  ⇔  glo ≤ x < ghi + 1
                if x < glo || x >= ghi + 1.0 || y < glo || y >= ghi + 1.0 {
                    continue;
                }
                xmin = xmin.min(x);
                xmax = xmax.max(x);
                pts.push((mi, x));
            }
            if pts.is_empty() {
                continue;
            }
            let c0 = (xmin.floor() as i64 - 2).max(lo);
            let c1 = (xmax.floor() as i64 + 3).min(hi);
            debug_assert!(c1 >= c0);
            // Pass 1 plan: tap rows j0..j0+6 are constant over runs of columns (the line's
            // slope is small), so each run is six contiguous row segments.
            let ncols = (c1 - c0 + 1) as usize;
            wbuf.clear();
            if s == 0.0 {
                let jw = quintic_weights(t);
                wbuf.resize(ncols, jw);
            } else {
                wbuf.extend((c0..=c1).map(|ac| quintic_weights(s * ac as f64 + t)));
            }
            let r0 = plan.runs.len();
            let mut c = 0usize;
            while c < ncols {
                let j0 = wbuf[c].0;
                let mut e = c + 1;
                while e < ncols && wbuf[e].0 == j0 {
                    e += 1;
                }
                if j0 >= lo && j0 + 5 <= hi {
                    let start = (c0 + c as i64 + off) as usize;
                    let w = plan.w1.len();
                    let wstep = if s == 0.0 {
                        plan.w1.extend(wbuf[c].1);
                        0
                    } else {
                        // tap-major: six arrays of e − c weights
                        for k in 0..6 {
                            plan.w1.extend(wbuf[c..e].iter().map(|x| x.1[k]));
                        }
                        1
                    };
                    plan.runs.push(PlanRun {
                        base: ((j0 + off) as usize) * len + start,
                        c,
                        e,
                        w,
                        wstep,
                    });
                }
                c = e;
            }
            // Pass 2 plan: along the line.
            let p0 = plan.pts.len();
            for &(mi, x) in &pts {
                let (i0, w) = match &x_fixed {
                    Some(v) => (v[(mi - ir.0) as usize].0, (mi - ir.0) as usize),
                    None => {
                        let (i0, w) = quintic_weights(x);
                        plan.w2.push(w);
                        (i0, plan.w2.len() - 1)
                    }
                };
                let b = (i0 - c0) as usize;
                assert!(b + 6 <= ncols, "stencil inside the line");
                let small = |v: i64| u32::try_from(v).expect("plan index fits in u32");
                plan.pts.push(PlanPt {
                    mi: i32::try_from(mi).expect("output index fits in i32"),
                    b: small(b as i64),
                    w: small(w as i64),
                });
            }
            plan.max_cols = plan.max_cols.max(ncols);
            plan.lines.push(PlanLine {
                mo,
                t,
                c0,
                ncols,
                runs: (r0, plan.runs.len()),
                pts: (p0, plan.pts.len()),
            });
        }
        if plan.w1.len() * 8 > STORED_WEIGHTS_MAX {
            // Streaming this many weights per evaluation costs more than recomputing them.
            plan.recompute_weights();
        }
        plan
    }

    /// Drops the stored per-column first-pass weights (`wstep` 1 runs become 2).
    fn recompute_weights(&mut self) {
        if self.s == 0.0 {
            return;
        }
        self.w1 = Vec::new();
        for r in &mut self.runs {
            r.wstep = 2;
            r.w = 0;
        }
    }

    /// The planned output points `(m_col, m_row)`, in evaluation order.
    pub(crate) fn points(&self) -> impl Iterator<Item = (i64, i64)> + '_ {
        self.lines.iter().flat_map(move |ln| {
            self.pts[ln.pts.0..ln.pts.1].iter().map(move |p| {
                let mi = p.mi as i64;
                if self.inner_is_col {
                    (mi, ln.mo)
                } else {
                    (ln.mo, mi)
                }
            })
        })
    }

    /// Evaluates `grid` (which must have the planned geometry) at the planned points, calling
    /// `sink(k, v)` with the ordinal `k` of the point in [`MappedPlan::points`] order.
    #[inline(always)]
    pub(crate) fn eval_indexed(&self, grid: &ExtGrid<C64>, sink: impl FnMut(usize, C64)) {
        self.eval_indexed_with(grid, Simd::Avx2, sink)
    }

    /// [`MappedPlan::eval_indexed`], with the AVX/AVX2 kernels up to the level `simd` used
    /// where the CPU has them (`Simd::None`: the portable loops only). All work on the
    /// interleaved `[re, im, …]` view and give the same bits: every element gets the same
    /// products added in the same order.
    #[inline(always)]
    fn eval_indexed_with(&self, grid: &ExtGrid<C64>, simd: Simd, mut sink: impl FnMut(usize, C64)) {
        self.eval_lines(grid, simd, false, |line, _, _, pts, k0, avx2| {
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                // SAFETY: `avx2`: the CPU supports AVX2 (checked by eval_lines).
                unsafe { pass2_avx2(line, pts, &self.w2, k0, &mut sink) };
                return;
            }
            let _ = avx2;
            for (i, p) in pts.iter().enumerate() {
                let b = p.b as usize;
                sink(k0 + i, dot6(&line[b..b + 6], &self.w2[p.w as usize]));
            }
        });
    }

    /// [`MappedPlan::eval_indexed`] for the metacal operator: `acc[idx_k] += v_k · h[k]` for
    /// the k-th planned point `m_k`, `idx_k = wrap(m_row)·n_out + wrap(m_col)` its place in the
    /// wrapped row-major `n_out × n_out` grid `acc`, the scatter fused into the second pass
    /// (bit-identical to `eval_indexed` with that sink). With `mirror = Some((h_b, acc_b))` the
    /// plan is also evaluated, with the same weights, on the grid reflected in its row index,
    /// scattering into `acc_b` at the reflected points `(m_col, −m_row)` (see
    /// [`MappedPlan::eval_lines`]): for a diagonal map `A`, that is the evaluation of the map
    /// `F·A·F`, `F = diag(1, −1)`, i.e. the 2m shear from the 2p plan, sharing its weights.
    #[inline(always)]
    pub(crate) fn eval_scatter(
        &self,
        grid: &ExtGrid<C64>,
        h: &[C64],
        n_out: usize,
        acc: &mut [C64],
        mirror: Option<Mirror<'_>>,
    ) {
        self.eval_scatter_with(grid, Simd::Avx2, h, n_out, acc, mirror)
    }

    /// [`MappedPlan::eval_scatter`] with the kernels up to level `simd`.
    #[inline(always)]
    fn eval_scatter_with(
        &self,
        grid: &ExtGrid<C64>,
        simd: Simd,
        h: &[C64],
        n_out: usize,
        acc: &mut [C64],
        mut mirror: Option<Mirror<'_>>,
    ) {
        assert_eq!(h.len(), self.pts.len(), "one factor per planned point");
        assert!(acc.len() >= n_out * n_out);
        if let Some((hb, ab)) = &mirror {
            assert_eq!(
                hb.len(),
                self.pts.len(),
                "one mirrored factor per planned point"
            );
            assert!(ab.len() >= n_out * n_out);
            assert!(self.inner_is_col, "mirrored lines are output rows");
        }
        let w2 = &self.w2;
        let n = n_out as i64;
        // idx = base + wrap(m_inner)·step for a line at outer index mo
        let geom = |mo: i64| {
            if self.inner_is_col {
                (wrap_index(mo, n) * n_out, 1, n)
            } else {
                (wrap_index(mo, n), n_out, n)
            }
        };
        let scatter = |line: &[C64], pts: &[PlanPt], h: &[C64], g, acc: &mut [C64], avx2| {
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                // SAFETY: `avx2`: the CPU supports AVX2 (checked by eval_lines).
                unsafe { pass2_scatter_avx2(line, pts, w2, h, g, acc) };
                return;
            }
            let _ = avx2;
            let (base, step, n) = g;
            for (p, &h) in pts.iter().zip(h) {
                let b = p.b as usize;
                let idx = base + wrap_index(p.mi as i64, n) * step;
                acc[idx] += dot6(&line[b..b + 6], &w2[p.w as usize]) * h;
            }
        };
        self.eval_lines(
            grid,
            simd,
            mirror.is_some(),
            |line, line_b, mo, pts, k0, avx2| {
                scatter(line, pts, &h[k0..k0 + pts.len()], geom(mo), acc, avx2);
                if let Some((hb, ab)) = &mut mirror {
                    scatter(line_b, pts, &hb[k0..k0 + pts.len()], geom(-mo), ab, avx2);
                }
            },
        );
    }

    /// The first pass of every line (kernels up to level `simd`), each line handed to
    /// `pass2(line values, mirrored line values, outer index, its points, ordinal of its first
    /// point, avx2 available)`. With `mirror` the same first pass (same weights, same order) also runs on
    /// the grid reflected in its row index, `a_row → −a_row` (the grid must then hold the extra
    /// row `a_row = off` that [`padded_ext_grid`] adds); otherwise the mirrored line is empty.
    #[inline(always)]
    fn eval_lines(
        &self,
        grid: &ExtGrid<C64>,
        simd: Simd,
        mirror: bool,
        mut pass2: impl FnMut(&[C64], &[C64], i64, &[PlanPt], usize, bool),
    ) {
        assert!(
            grid.n == self.n && grid.e == self.e && grid.len == self.len,
            "grid geometry differs from the plan"
        );
        let len = self.len;
        let off = self.n / 2 + self.e;
        assert!(
            !mirror || grid.data.len() >= (len + 1) * len,
            "a mirrored evaluation needs the grid row a_row = off"
        );
        let data = as_f64(&grid.data[..]);
        // the line values (and their mirror) and the per-line weights: lent, zero-filled
        let nb = if mirror { self.max_cols } else { 0 };
        crate::scratch::lend_parts([self.max_cols, nb], |[line, line_b]: [&mut [C64]; 2]| {
            crate::scratch::zeroed(6 * self.max_cols, |wbuf| {
                // which kernels this CPU runs, decided once for the whole evaluation
                #[cfg(target_arch = "x86_64")]
                let (avx, avx2) = (
                    simd >= Simd::Avx && std::arch::is_x86_feature_detected!("avx"),
                    simd >= Simd::Avx2 && std::arch::is_x86_feature_detected!("avx2"),
                );
                #[cfg(not(target_arch = "x86_64"))]
                let (avx, avx2) = (false, false);
                let mut k = 0usize;
                for ln in &self.lines {
                    let line = &mut line[..ln.ncols];
                    let line_b = &mut line_b[..if mirror { ln.ncols } else { 0 }];
                    let mut filled = 0usize;
                    for run in &self.runs[ln.runs.0..ln.runs.1] {
                        line[filled..run.c].fill(C64::default());
                        if mirror {
                            line_b[filled..run.c].fill(C64::default());
                        }
                        filled = run.e;
                        let m = run.e - run.c;
                        // tap row k is grid storage row r0 + k; its reflection is row 2·off − r0 − k
                        let (r0, col) = (run.base / len, run.base % len);
                        let at = |r: usize| &data[2 * (r * len + col)..2 * (r * len + col + m)];
                        let ws: &[f64] = match run.wstep {
                            0 => &self.w1[run.w..run.w + 6],
                            1 => &self.w1[run.w..run.w + 6 * m],
                            _ => {
                                // the weights of quintic_weights(s·ac + t), tap-major
                                let ws = &mut wbuf[..6 * m];
                                let ac0 = ln.c0 + run.c as i64;
                                #[cfg(target_arch = "x86_64")]
                                if avx {
                                    // SAFETY: `avx`: the CPU supports AVX (checked at the top).
                                    unsafe { line_weights_avx(ws, self.s, ln.t, ac0, m) };
                                } else {
                                    line_weights(ws, self.s, ln.t, ac0, m);
                                }
                                #[cfg(not(target_arch = "x86_64"))]
                                line_weights(ws, self.s, ln.t, ac0, m);
                                ws
                            }
                        };
                        let rows: [&[f64]; 6] = std::array::from_fn(|kk| at(r0 + kk));
                        let seg = as_f64_mut(&mut line[run.c..run.e]);
                        first_pass(seg, &rows, ws, run.wstep == 0, m, avx, avx2);
                        if mirror {
                            let rows: [&[f64]; 6] = std::array::from_fn(|kk| at(2 * off - r0 - kk));
                            let seg = as_f64_mut(&mut line_b[run.c..run.e]);
                            first_pass(seg, &rows, ws, run.wstep == 0, m, avx, avx2);
                        }
                    }
                    line[filled..].fill(C64::default());
                    if mirror {
                        line_b[filled..].fill(C64::default());
                    }
                    let pts = &self.pts[ln.pts.0..ln.pts.1];
                    pass2(line, line_b, ln.mo, pts, k, avx2);
                    k += pts.len();
                }
            })
        })
    }

    /// [`MappedPlan::eval_indexed`] with the output indices: `sink(m_col, m_row, v)` in the
    /// order of [`eval_mapped`].
    pub(crate) fn eval(&self, grid: &ExtGrid<C64>, mut sink: impl FnMut(i64, i64, C64)) {
        let pts: Vec<(i64, i64)> = self.points().collect();
        self.eval_indexed(grid, |k, v| sink(pts[k].0, pts[k].1, v));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn good_sizes() {
        assert_eq!(good_fft_size(128), 128);
        assert_eq!(good_fft_size(129), 192);
        assert_eq!(good_fft_size(176), 192);
        assert_eq!(good_fft_size(96), 96);
        assert_eq!(good_fft_size(97), 128);
    }

    #[test]
    fn svd_of_scaled_rotation() {
        let th: f64 = 0.3;
        let m = [
            [0.2 * th.cos(), -0.2 * th.sin()],
            [0.2 * th.sin(), 0.2 * th.cos()],
        ];
        let (a, b) = singular_values(m);
        assert!((a - 0.2).abs() < 1e-14 && (b - 0.2).abs() < 1e-14);
        let (a, b) = singular_values([[0.3, 0.0], [0.0, 0.1]]);
        assert!((a - 0.3).abs() < 1e-14 && (b - 0.1).abs() < 1e-14);
    }

    /// The padded DFT and the mapped evaluation reproduce a direct non-uniform DFT of a small
    /// smooth image (Gaussian blob σ = 1.8 px, 16×16 padded 4×) at sheared frequencies to 1e-5 of F(0).
    #[test]
    fn mapped_eval_matches_direct_sum() {
        let (nr, nc) = (16usize, 16usize);
        let img: Vec<C64> = (0..nr * nc)
            .map(|i| {
                let (r, c) = ((i / nc) as f64 - 7.5, (i % nc) as f64 - 7.3);
                C64::new(
                    (-(r * r + c * c + 0.3 * r * c) / (2.0 * 1.8 * 1.8)).exp(),
                    0.0,
                )
            })
            .collect();
        let n = 64;
        let dft = padded_dft(&img, nr, nc, n, true);
        let g = ext_grid(&dft, n, 6, (7.5, 7.5), |_, _, v| v);
        let f0: f64 = img.iter().map(|v| v.re).sum();
        let th: f64 = 0.0;
        let a = [
            [
                2.0 * (1.01 * th.cos() - 0.02 * th.sin()),
                2.0 * (0.02 * th.cos() - 0.99 * th.sin()),
            ],
            [
                2.0 * (1.01 * th.sin() + 0.02 * th.cos()),
                2.0 * (0.02 * th.sin() + 0.99 * th.cos()),
            ],
        ];
        let mut maxerr: f64 = 0.0;
        let mut count = 0;
        eval_mapped(
            &g,
            a,
            (-12, 12),
            (-12, 12),
            |_, _| true,
            |mc, mr, v| {
                let qc = 2.0 * PI / n as f64 * (a[0][0] * mc as f64 + a[0][1] * mr as f64);
                let qr = 2.0 * PI / n as f64 * (a[1][0] * mc as f64 + a[1][1] * mr as f64);
                let mut s = C64::new(0.0, 0.0);
                for r in 0..nr {
                    for c in 0..nc {
                        let ph = -(qc * (c as f64 - 7.5) + qr * (r as f64 - 7.5));
                        s += img[r * nc + c] * C64::from_polar(1.0, ph);
                    }
                }
                s *= lanczos15_uval(qc / (2.0 * PI)) * lanczos15_uval(qr / (2.0 * PI));
                maxerr = maxerr.max((s - v).norm() / f0);
                count += 1;
            },
        );
        assert_eq!(count, 25 * 25);
        // Measured 6.5e-6 (Quintic k-interpolation at 4× padding; GalSim quotes ~1e-5).
        assert!(maxerr < 1e-5, "max error {maxerr}");
    }
    /// The stamp grid equals the direct sum `Σ_p z_p e^{-2πi a·(p − o)/n}` at every grid
    /// point, margin included (square and non-square stamps, odd and even sizes, origins at
    /// the centre and off it), to 1e-12 of `Σ|z|`.
    #[test]
    fn padded_ext_grid_is_the_shifted_dft() {
        let mut rng = crate::SfRng::from_seed(9);
        for (nr, nc, n, o) in [
            (20usize, 20usize, 64usize, (10usize, 10usize)),
            (13, 17, 48, (8, 6)),
            (9, 9, 32, (0, 0)),
            (8, 8, 32, (7, 3)),
        ] {
            let img: Vec<C64> = (0..nr * nc)
                .map(|_| C64::new(rng.normal(), rng.normal()))
                .collect();
            let g = padded_ext_grid(&img, nr, nc, n, 6, o, Vec::new());
            assert_eq!((g.n, g.e, g.len), (n, 6, n + 12));
            let norm: f64 = img.iter().map(|v| v.norm()).sum();
            let h = 2.0 * PI / n as f64;
            assert_eq!(g.data.len(), (g.len + 1) * g.len);
            for ar in g.lo()..=g.hi() + 1 {
                for ac in g.lo()..=g.hi() {
                    let mut want = C64::new(0.0, 0.0);
                    for r in 0..nr {
                        for c in 0..nc {
                            let ph = -h
                                * (ac as f64 * (c as f64 - o.0 as f64)
                                    + ar as f64 * (r as f64 - o.1 as f64));
                            want += img[r * nc + c] * C64::from_polar(1.0, ph);
                        }
                    }
                    let o = g.off();
                    let d = (g.data[((ar + o) as usize) * g.len + (ac + o) as usize] - want).norm();
                    assert!(d < 1e-12 * norm, "({ac}, {ar}): {d:e}");
                }
            }
        }
    }

    /// A kept plan evaluates any grid of its geometry exactly as the one-shot path does:
    /// same points, same order, bit-identical values; `points()` lists them in `eval` order.
    #[test]
    fn plan_reuse_is_bit_identical() {
        let n = 32;
        let mk = |seed: u64| -> ExtGrid {
            let mut rng = crate::SfRng::from_seed(seed);
            let img: Vec<C64> = (0..64)
                .map(|_| C64::new(rng.normal(), rng.normal()))
                .collect();
            let dft = padded_dft(&img, 8, 8, n, false);
            ext_grid(&dft, n, 6, (3.5, 3.5), |_, _, v| v)
        };
        // a slanted map (per-column first-pass weights, like the g2 shears) and a diagonal one
        // (one weight set per run, like the g1 shears)
        for a in [[[2.02, 0.03], [0.01, 1.97]], [[2.02, 0.0], [0.0, 1.97]]] {
            let inside = |x: f64, y: f64| x * x + y * y < 15.0 * 15.0;
            let plan = MappedPlan::new(n, 6, a, (-8, 8), (-8, 8), inside);
            let pts: Vec<(i64, i64)> = plan.points().collect();
            assert!(pts.len() > 100);
            // the same plan with its first-pass weights recomputed at each evaluation (what plans
            // above STORED_WEIGHTS_MAX do)
            let mut recomputed = plan.clone();
            recomputed.recompute_weights();
            // (a diagonal map has one shared weight set per run and nothing to recompute)
            let slanted = a[1][0] != 0.0;
            assert!(
                !slanted
                    || (recomputed.runs.iter().all(|r| r.wstep == 2) && recomputed.w1.is_empty())
            );
            assert!(slanted || plan.runs.iter().all(|r| r.wstep == 0));
            for seed in [1, 2] {
                let g = mk(seed);
                let mut direct = Vec::new();
                eval_mapped(&g, a, (-8, 8), (-8, 8), inside, |c, r, v| {
                    direct.push((c, r, v))
                });
                // the direct path uses the SIMD kernels where the CPU has them; the portable loops
                // must give the same bits
                for (simd, p) in [Simd::None, Simd::Avx, Simd::Avx2]
                    .into_iter()
                    .flat_map(|l| [(l, &plan), (l, &recomputed)])
                {
                    let mut planned = Vec::new();
                    let push = |k: usize, v: C64| planned.push((pts[k].0, pts[k].1, v));
                    p.eval_indexed_with(&g, simd, push);
                    assert_eq!(direct.len(), planned.len());
                    // the fused scatter equals the indexed evaluation with the same sink
                    let no = 16usize;
                    let h: Vec<C64> = (0..pts.len())
                        .map(|k| C64::new(0.3 + 0.01 * k as f64, -0.7))
                        .collect();
                    let at = |(c, r): (i64, i64)| {
                        let w = |m: i64| wrap_index(m, no as i64);
                        w(r) * no + w(c)
                    };
                    let mut want = vec![C64::new(0.5, 0.25); no * no];
                    p.eval_indexed_with(&g, Simd::None, |k, v| {
                        want[at(pts[k])] += v * h[k];
                    });
                    let mut got = vec![C64::new(0.5, 0.25); no * no];
                    p.eval_scatter_with(&g, simd, &h, no, &mut got, None);
                    for (x, y) in want.iter().zip(&got) {
                        assert_eq!(x.re.to_bits(), y.re.to_bits(), "scatter, simd {simd:?}");
                        assert_eq!(x.im.to_bits(), y.im.to_bits(), "scatter, simd {simd:?}");
                    }
                    for (d, p) in direct.iter().zip(&planned) {
                        assert_eq!((d.0, d.1), (p.0, p.1));
                        assert_eq!(d.2.re.to_bits(), p.2.re.to_bits(), "simd {simd:?}");
                        assert_eq!(d.2.im.to_bits(), p.2.im.to_bits(), "simd {simd:?}");
                    }
                }
            }
        }
    }

    /// A plan evaluated on the row-reflected grid (the mirror of `eval_scatter`) gives the
    /// evaluation at the reflected map `F·A·F`, F = diag(1, −1), at the reflected points:
    /// equal to a plan of `F·A·F` to rounding, and bit-identical across SIMD levels.
    #[test]
    fn mirrored_plan_is_the_reflected_map() {
        let n = 32;
        let mut rng = crate::SfRng::from_seed(4);
        let img: Vec<C64> = (0..64)
            .map(|_| C64::new(rng.normal(), rng.normal()))
            .collect();
        let g = padded_ext_grid(&img, 8, 8, n, 6, (4, 4), Vec::new());
        let a = [[2.02, 0.03], [0.03, 1.97]];
        let faf = [[2.02, -0.03], [-0.03, 1.97]];
        let inside = |x: f64, y: f64| x * x + y * y < 15.0 * 15.0;
        let pa = MappedPlan::new(n, 6, a, (-8, 8), (-8, 8), inside);
        let pb = MappedPlan::new(n, 6, faf, (-8, 8), (-8, 8), inside);
        let pts: Vec<(i64, i64)> = pa.points().collect();
        let np = pts.len();
        let unit = vec![C64::new(1.0, 0.0); np];
        let no = 32usize; // > 2·8 + 1: no two points share a wrapped slot
        let at = |c: i64, r: i64| wrap_index(r, no as i64) * no + wrap_index(c, no as i64);
        let mut want = std::collections::HashMap::new();
        pb.eval(&g, |c, r, v| {
            want.insert((c, r), v);
        });
        let mut first: Option<Vec<C64>> = None;
        for simd in [Simd::None, Simd::Avx, Simd::Avx2] {
            let zero = vec![C64::default(); no * no];
            let (mut acc, mut acc_b) = (zero.clone(), zero.clone());
            pa.eval_scatter_with(&g, simd, &unit, no, &mut acc, Some((&unit, &mut acc_b)));
            // the unmirrored half is the plain evaluation
            let mut plain = zero.clone();
            pa.eval_scatter_with(&g, simd, &unit, no, &mut plain, None);
            assert!(acc.iter().zip(&plain).all(|(x, y)| x == y));
            let scale = acc_b.iter().map(|v| v.norm()).fold(0.0, f64::max);
            let mut common = 0;
            for &(c, r) in &pts {
                if let Some(w) = want.get(&(c, -r)) {
                    common += 1;
                    let d = (acc_b[at(c, -r)] - w).norm();
                    assert!(d < 1e-12 * scale, "point ({c}, {r}): {d:e}");
                }
            }
            assert_eq!(
                common,
                want.len().min(np),
                "{common} of {np} points in common"
            );
            match &first {
                None => first = Some(acc_b),
                Some(f) => {
                    for (x, y) in f.iter().zip(&acc_b) {
                        assert_eq!(x.re.to_bits(), y.re.to_bits(), "simd {simd:?}");
                        assert_eq!(x.im.to_bits(), y.im.to_bits(), "simd {simd:?}");
                    }
                }
            }
        }
    }
}
