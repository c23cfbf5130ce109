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
//! interpolant factors). Storage is row-major (`[a_row][a_col]`): the first interpolation pass
//! runs along rows of constant tap index, which is contiguous and vectorises.

use super::lanczos::{lanczos15_uval, quintic_uval, quintic_weights};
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

/// `Σ_k v[k]·w[k]` over six taps, written out so that it compiles to straight-line code.
#[inline(always)]
fn dot6<T: KVal>(v: &[T], w: &[f64; 6]) -> T {
    let v: &[T; 6] = v.try_into().expect("six taps");
    (v[0] * w[0] + v[1] * w[1]) + (v[2] * w[2] + v[3] * w[3]) + (v[4] * w[4] + v[5] * w[5])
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
    /// `data[(a_row + off) * len + (a_col + off)]`, `off = n/2 + e`.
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
pub(crate) fn padded_dft(
    img: &[C64],
    nrow: usize,
    ncol: usize,
    n: usize,
    deapodize: bool,
) -> Vec<C64> {
    assert!(nrow <= n && ncol <= n);
    // Row transforms of the nonzero rows only.
    let mut rows = vec![C64::new(0.0, 0.0); nrow * n];
    for r in 0..nrow {
        rows[r * n..r * n + ncol].copy_from_slice(&img[r * ncol..(r + 1) * ncol]);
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
    let mut out = vec![C64::new(0.0, 0.0); n * n];
    for r in 0..nrow {
        for c in 0..n {
            out[c * n + r] = rows[r * n + c];
        }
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
    mut post: impl FnMut(i64, i64, C64) -> C64,
) -> ExtGrid {
    let len = n + 2 * e;
    let off = (n / 2 + e) as i64;
    let h = 2.0 * PI / n as f64;
    let (c_col, c_row) = center;
    // Separable factors per axis.
    let fac = |cent: f64| -> Vec<C64> {
        (0..len as i64)
            .map(|i| {
                let a = i - off;
                let q = h * a as f64;
                C64::from_polar(lanczos15_uval(a as f64 / n as f64), q * cent)
            })
            .collect()
    };
    let fc = fac(c_col);
    let fr = fac(c_row);
    let mut data = vec![C64::new(0.0, 0.0); len * len];
    for ic in 0..len {
        let ac = ic as i64 - off;
        let wc = ac.rem_euclid(n as i64) as usize;
        let col = &dft[wc * n..(wc + 1) * n];
        // (ir − off) mod n, kept incrementally
        let mut wr = (-off).rem_euclid(n as i64) as usize;
        for ir in 0..len {
            let ar = ir as i64 - off;
            let v = col[wr] * fc[ic] * fr[ir];
            data[ir * len + ic] = post(ac, ar, v);
            wr += 1;
            if wr == n {
                wr = 0;
            }
        }
    }
    ExtGrid { n, e, len, data }
}

/// Evaluates `grid` at the index-space points `a = A·m` for integer `m = (m_col, m_row)` with
/// `m_col ∈ [mc0, mc1]`, `m_row ∈ [mr0, mr1]`, keeping only points where `inside(a_col, a_row)`,
/// by two 1-D Quintic passes: along each output line the points `A·m` lie on a straight line in
/// the grid, so the grid is first interpolated along rows at that line's crossings of every
/// grid column, then along the line. This equals a 1-D interpolation of the grid function
/// restricted to the line and costs `~6·(columns + points)` per line instead of 36 per point.
/// Points whose stencil leaves the grid are returned as zero. Calls `sink(m_col, m_row, v)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn eval_mapped<T: KVal>(
    grid: &ExtGrid<T>,
    a: [[f64; 2]; 2],
    (mc0, mc1): (i64, i64),
    (mr0, mr1): (i64, i64),
    inside: impl Fn(f64, f64) -> bool,
    mut sink: impl FnMut(i64, i64, T),
) {
    // Choose the inner (varying) output axis so that A[0][inner] is the larger entry.
    let inner_is_col = a[0][0].abs() >= a[0][1].abs();
    let (ai, ao) = if inner_is_col { (0, 1) } else { (1, 0) };
    let (ir, or) = if inner_is_col {
        ((mc0, mc1), (mr0, mr1))
    } else {
        ((mr0, mr1), (mc0, mc1))
    };
    let s = a[1][ai] / a[0][ai];
    let (glo, ghi) = ((grid.lo() + 2) as f64, (grid.hi() - 3) as f64);
    let len = grid.len;
    let off = grid.off();
    let mut line: Vec<T> = Vec::with_capacity(len);
    let mut wbuf: Vec<(i64, [f64; 6])> = Vec::with_capacity(len);
    let mut pts: Vec<(i64, f64)> = Vec::with_capacity((ir.1 - ir.0 + 1) as usize);
    // When X does not depend on the outer index, the pass-2 weights are the same on every line.
    let x_fixed: Option<Vec<(i64, [f64; 6])>> = (a[0][ao] == 0.0).then(|| {
        (ir.0..=ir.1)
            .map(|mi| quintic_weights(a[0][ai] * mi as f64))
            .collect()
    });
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
        let c0 = (xmin.floor() as i64 - 2).max(grid.lo());
        let c1 = (xmax.floor() as i64 + 3).min(grid.hi());
        debug_assert!(c1 >= c0);
        // Pass 1: value on the line at every grid column c0..=c1. Tap rows j0..j0+6 are
        // constant over runs of columns (the line's slope is small), so each run is six
        // contiguous multiply-adds over a row segment.
        let ncols = (c1 - c0 + 1) as usize;
        line.clear();
        line.resize(ncols, T::default());
        wbuf.clear();
        if s == 0.0 {
            let jw = quintic_weights(t);
            wbuf.resize(ncols, jw);
        } else {
            wbuf.extend((c0..=c1).map(|ac| quintic_weights(s * ac as f64 + t)));
        }
        let mut c = 0usize;
        while c < ncols {
            let j0 = wbuf[c].0;
            let mut e = c + 1;
            while e < ncols && wbuf[e].0 == j0 {
                e += 1;
            }
            if j0 >= grid.lo() && j0 + 5 <= grid.hi() {
                let start = (c0 + c as i64 + off) as usize;
                let seg = &mut line[c..e];
                let ws = &wbuf[c..e];
                for k in 0..6 {
                    let base = ((j0 + k as i64 + off) as usize) * len + start;
                    let row = &grid.data[base..base + (e - c)];
                    if s == 0.0 {
                        let wk = ws[0].1[k];
                        for (l, g) in seg.iter_mut().zip(row) {
                            *l = *l + *g * wk;
                        }
                    } else {
                        for ((l, g), w) in seg.iter_mut().zip(row).zip(ws) {
                            *l = *l + *g * w.1[k];
                        }
                    }
                }
            }
            c = e;
        }
        // Pass 2: along the line.
        for &(mi, x) in &pts {
            let (i0, w) = match &x_fixed {
                Some(v) => v[(mi - ir.0) as usize],
                None => quintic_weights(x),
            };
            let b = (i0 - c0) as usize;
            let acc = dot6(&line[b..b + 6], &w);
            if inner_is_col {
                sink(mi, mo, acc)
            } else {
                sink(mo, mi, acc)
            }
        }
    }
}

/// GalSim's `InterpolatedImage` stepk for an image (world units, rad/arcsec): `R` is the
/// half-size (in pixels, to the pixel edge) of the smallest square centred on the true centre
/// that holds `(1 − 5e-3)` of the flux, grown one ring at a time; `R ← √(R² + 15²)` for the
/// Lanczos-15 range; `stepk = π/(R·min_scale)`.
pub(crate) fn interpolated_stepk(img: &[f64], nrow: usize, ncol: usize, min_scale: f64) -> f64 {
    let total: f64 = img.iter().sum();
    let (cr, cc) = ((nrow as f64 - 1.0) / 2.0, (ncol as f64 - 1.0) / 2.0);
    // Chebyshev distance of each pixel from the centre; rings are d0, d0+1, ...
    let mut best_r = (nrow.max(ncol) as f64) / 2.0;
    let dmax = cr.max(cc);
    let d0 = if nrow.max(ncol).is_multiple_of(2) {
        0.5
    } else {
        0.0
    };
    let mut d = d0;
    while d <= dmax + 1e-9 {
        let mut s = 0.0;
        for r in 0..nrow {
            if (r as f64 - cr).abs() > d + 1e-9 {
                continue;
            }
            for c in 0..ncol {
                if (c as f64 - cc).abs() <= d + 1e-9 {
                    s += img[r * ncol + c];
                }
            }
        }
        if s >= (1.0 - 5e-3) * total {
            best_r = d + 0.5;
            break;
        }
        d += 1.0;
    }
    let r = (best_r * best_r + 15.0 * 15.0).sqrt();
    PI / (r * min_scale)
}

/// GalSim's `InterpolatedImage` maxk (world units): scan square rings of the raw padded DFT
/// (no interpolant factor), remember the last ring with any `|F| > 1e-3·flux`, stop after 5
/// consecutive rings below; `maxk = min((last + 1)·dk, π) / max_scale` with `dk = 2π/n`.
pub(crate) fn interpolated_maxk(dft: &[C64], n: usize, flux: f64, max_scale: f64) -> f64 {
    let thr2 = (1e-3 * flux).powi(2);
    let no2 = (n / 2) as i64;
    let val = |ac: i64, ar: i64| -> f64 {
        let wc = ac.rem_euclid(n as i64) as usize;
        let wr = ar.rem_euclid(n as i64) as usize;
        dft[wc * n + wr].norm_sqr()
    };
    let mut last = 0i64;
    let mut below = 0;
    for ix in 0..no2 {
        let mut any = false;
        'ring: for a in -ix..=ix {
            for &(c, r) in &[(a, -ix), (a, ix), (-ix, a), (ix, a)] {
                if val(c, r) > thr2 {
                    any = true;
                    break 'ring;
                }
            }
        }
        if any {
            last = ix;
            below = 0;
        } else {
            below += 1;
            if below >= 5 {
                break;
            }
        }
    }
    let dk = 2.0 * PI / n as f64;
    (((last + 1) as f64) * dk).min(PI) / max_scale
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
}
