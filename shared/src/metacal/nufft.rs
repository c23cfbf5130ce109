//! The non-uniform-FFT k-interpolation of `metacal.interpolation = "nufft"`: a 6-tap
//! "exponential of semicircle" (ES) kernel on a stamp grid padded only 2× (the output grid
//! itself), with the stamp deapodised by the kernel's transform before the FFT.
//!
//! The quantity every type needs is the stamp's trigonometric sum at sheared frequencies,
//! `Z(a) = Σ_p z_p e^{−2πi a·(p − o)/n}` (continuous `a`, index units of an `n`-point grid).
//! GalSim tabulates it on a grid 4× the stamp and reads it with the Quintic kernel, which
//! multiplies the real-space stamp by the Quintic's transform (1 − 4e-4 at a 4×-padded
//! stamp's edge) and aliases a little. Here, per axis: with `φ` the ES kernel
//! `φ(t) = exp(β(√(1 − (t/3)²) − 1))` on `|t| ≤ 3` and `φ̂(ξ) = ∫ φ(t) e^{−2πitξ} dt`,
//! Poisson summation gives `Σ_j φ(a − j) G_j = Z(a) + (aliases)` exactly when
//! `G = DFT_n(z_p / φ̂((p − o)/n))`. The aliases are `φ̂` at `|ξ| ≥ 1 − 1/(2σ)` over `φ̂` at
//! `|ξ| ≤ 1/(2σ)`, `σ = n / stamp ≥ 2`: with `β = 2.3·6` they are ~1e-6 of the stamp's sum of
//! |pixels|, so the kernel error is far below GalSim's, on a grid a quarter of the size
//! (`operator::tests_exact`: per-pixel agreement with the exact transform).
//!
//! The weights have the Quintic's layout (six taps from `floor(x) − 2`), so every interpolation
//! plan and SIMD kernel of `kgrid` runs unchanged with them.

use std::f64::consts::PI;

/// The ES kernel's shape parameter for 6 taps on a 2×-oversampled grid (the standard choice
/// `β = 2.30·w` for `σ = 2`).
pub(crate) const ES_BETA: f64 = 2.30 * 6.0;

/// `φ(t)` for `|t| ≤ 3`, 0 beyond.
#[inline(always)]
fn es(t: f64) -> f64 {
    let u = t * (1.0 / 3.0);
    let r = 1.0 - u * u;
    if r <= 0.0 {
        return 0.0;
    }
    (ES_BETA * (r.sqrt() - 1.0)).exp()
}

/// The six ES weights of the taps `floor(x) − 2 ..= floor(x) + 3` for the fractional part
/// `f = x − floor(x)` (the layout of [`super::lanczos::quintic_weights_frac`]).
#[inline(always)]
pub(crate) fn es_weights_frac(f: f64) -> [f64; 6] {
    [
        es(f + 2.0),
        es(f + 1.0),
        es(f),
        es(f - 1.0),
        es(f - 2.0),
        es(f - 3.0),
    ]
}

/// `(floor(x) − 2, weights)`, as [`super::lanczos::quintic_weights`] for the Quintic.
#[inline(always)]
pub(crate) fn es_weights(x: f64) -> (i64, [f64; 6]) {
    let fl = x.floor();
    (fl as i64 - 2, es_weights_frac(x - fl))
}

/// Gauss–Legendre nodes and weights on [−1, 1] (Newton iteration on `P_n`).
fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    (1..=n)
        .map(|i| {
            let mut x = (PI * (i as f64 - 0.25) / (n as f64 + 0.5)).cos();
            let mut dp = 1.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                    p0 = p1;
                    p1 = p2;
                }
                dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
                let dx = p1 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            (x, 2.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}

/// `φ̂(ξ) = ∫ φ(t) e^{−2πitξ} dt` for each `ξ` (φ is even, so this is real). With
/// `t = 3 sin θ` the integrand `3 cos θ · e^{β(cos θ − 1)} · cos(6πξ sin θ)` is analytic on
/// `θ ∈ [0, π/2]`; 64 Gauss–Legendre nodes there give it to rounding for `|ξ| ≤ 1`.
pub(crate) fn es_transform(xis: &[f64]) -> Vec<f64> {
    let nodes = gauss_legendre(64);
    let half = PI / 4.0; // θ = half·(x + 1)
    let pts: Vec<(f64, f64)> = nodes
        .iter()
        .map(|&(x, w)| {
            let th = half * (x + 1.0);
            let (s, c) = th.sin_cos();
            (3.0 * s, w * half * 3.0 * c * (ES_BETA * (c - 1.0)).exp())
        })
        .collect();
    xis.iter()
        .map(|&xi| {
            2.0 * pts
                .iter()
                .map(|&(t, w)| w * (2.0 * PI * t * xi).cos())
                .sum::<f64>()
        })
        .collect()
}

/// Deapodisation factors `1 / φ̂((p − o)/n)` for the pixels `p = 0..len` of one stamp axis whose
/// DFT is taken about pixel `o` on an `n`-point grid.
pub(crate) fn deapodisation(len: usize, origin: usize, n: usize) -> Vec<f64> {
    let xis: Vec<f64> = (0..len)
        .map(|p| (p as f64 - origin as f64) / n as f64)
        .collect();
    es_transform(&xis).into_iter().map(|v| 1.0 / v).collect()
}

/// The 2-D deapodisation, row-major `nrow × ncol`, for interpolation plans whose first pass runs
/// along lines of slope `s` (`kgrid::MappedPlan::slope`): their kernel `φ(u)·φ(v − s·u)` has the
/// transform `φ̂(ξ + s·η)·φ̂(η)`, so pixel `(r, c)` at offsets `(x, y) = (c − o_col, r − o_row)`
/// is divided by `φ̂((x + s·y)/n)·φ̂(y/n)` (separable when `s = 0`).
pub(crate) fn deapodisation_2d(
    nrow: usize,
    ncol: usize,
    (o_col, o_row): (usize, usize),
    n: usize,
    s: f64,
) -> Vec<f64> {
    let fr = deapodisation(nrow, o_row, n);
    if s == 0.0 {
        let fc = deapodisation(ncol, o_col, n);
        return fr
            .iter()
            .flat_map(|&a| fc.iter().map(move |&b| a * b))
            .collect();
    }
    let xis: Vec<f64> = (0..nrow * ncol)
        .map(|i| {
            let (r, c) = (i / ncol, i % ncol);
            let (x, y) = (c as f64 - o_col as f64, r as f64 - o_row as f64);
            (x + s * y) / n as f64
        })
        .collect();
    es_transform(&xis)
        .into_iter()
        .enumerate()
        .map(|(i, v)| fr[i / ncol] / v)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quadrature against a brute-force midpoint sum of the kernel itself (10⁶ points on
    /// [−3, 3]; φ is continuous and tiny at the ends, so the midpoint rule is good to ~1e-10).
    #[test]
    fn es_transform_matches_direct_quadrature() {
        let m = 1_000_000;
        let h = 6.0 / m as f64;
        for xi in [0.0, 0.1, 0.25, 0.5, 0.8] {
            let direct: f64 = (0..m)
                .map(|i| {
                    let t = -3.0 + (i as f64 + 0.5) * h;
                    es(t) * (2.0 * PI * t * xi).cos() * h
                })
                .sum();
            let gl = es_transform(&[xi])[0];
            assert!(
                (gl - direct).abs() < 1e-9 * direct.abs().max(1e-3),
                "ξ = {xi}: {gl} against {direct}"
            );
        }
    }

    /// The identity the interpolation rests on, in 1-D: `Σ_j φ(a − j) DFT(z/φ̂)_j` equals the
    /// trigonometric sum `Σ_p z_p e^{−2πia(p−o)/n}` at non-integer `a` for a stamp half the grid
    /// (σ = 2): worst error 3.5e-6 of `Σ|z|` measured, tolerance 1e-5. GalSim's Quintic on a 4×
    /// grid, without deapodisation, misses the same sums by 2.2e-4 (Python check of the same
    /// formulas: ES 4e-6, Quintic 4× 2.2e-4, Quintic 2× 7e-3); asserted > 20× the ES error.
    #[test]
    fn es_interpolation_reproduces_the_trigonometric_sum() {
        let (len, o) = (32usize, 16usize);
        let z: Vec<f64> = (0..len)
            .map(|p| ((p * 7919 % 23) as f64 - 11.0) / 11.0)
            .collect();
        let abs_sum: f64 = z.iter().map(|v| v.abs()).sum();
        // worst |interpolated − exact| / Σ|z| over 200 frequencies, on an n-point grid
        let worst = |n: usize, d: &[f64], weights: &dyn Fn(f64) -> (i64, [f64; 6])| -> f64 {
            let g = |j: i64| -> (f64, f64) {
                let mut s = (0.0, 0.0);
                for p in 0..len {
                    let ph = -2.0 * PI * j as f64 * (p as f64 - o as f64) / n as f64;
                    s.0 += z[p] * d[p] * ph.cos();
                    s.1 += z[p] * d[p] * ph.sin();
                }
                s
            };
            let scale = n as f64 / 64.0;
            let mut worst: f64 = 0.0;
            for k in 0..200 {
                let a = (-20.0 + k as f64 * 0.2137) * scale;
                let (j0, w) = weights(a);
                let mut v = (0.0, 0.0);
                for (t, wt) in w.iter().enumerate() {
                    let gj = g(j0 + t as i64);
                    v.0 += wt * gj.0;
                    v.1 += wt * gj.1;
                }
                let mut e = (0.0, 0.0);
                for p in 0..len {
                    let ph = -2.0 * PI * a * (p as f64 - o as f64) / n as f64;
                    e.0 += z[p] * ph.cos();
                    e.1 += z[p] * ph.sin();
                }
                worst = worst.max(((v.0 - e.0).powi(2) + (v.1 - e.1).powi(2)).sqrt() / abs_sum);
            }
            worst
        };
        let es_err = worst(64, &deapodisation(len, o, 64), &es_weights);
        let quintic_err = worst(
            128,
            &vec![1.0; len],
            &super::super::lanczos::quintic_weights,
        );
        println!("ES on 2x: {es_err:e}; Quintic on 4x: {quintic_err:e}");
        assert!(es_err < 1e-5, "ES error {es_err:e}");
        assert!(
            quintic_err > 20.0 * es_err,
            "Quintic {quintic_err:e}, ES {es_err:e}"
        );
    }
}
