//! Sérsic profiles: `I(r) ∝ exp(−b_n (r/hlr)^{1/n})`, with a numerically tabulated Hankel
//! transform.
//!
//! For a unit-flux, unit-hlr profile, substituting `u = b r^{1/n}` gives
//!
//! ```text
//! f̃(k) = 2π ∫ I(r) J0(kr) r dr = (1/Γ(2n)) ∫₀^∞ e^{−u} u^{2n−1} J0(k (u/b)^n) du,
//! ```
//!
//! a smooth integrand, integrated with 12-point Gauss–Legendre panels that each span at most 2π
//! of the Bessel phase, out to where the remaining flux `Q(2n, U)` is below 1e-11. The table is
//! a natural cubic spline in ln k on 1e-3 ≤ k·hlr ≤ 1e4 (step 0.02 in ln k). Below it the
//! moment series `1 − k²⟨r²⟩/4 + k⁴⟨r⁴⟩/64 − k⁶⟨r⁶⟩/2304` is used; above `K_NUMERIC` the
//! large-k series obtained by transforming the small-r expansion of I term by term,
//!
//! ```text
//! f̃(k) ≈ Σ_{m≥1} −2A (−b)^m/m! · 2^{α+1} Γ(1+α/2)² sin(πα/2) · k^{−α−2},  α = m/n,
//! ```
//!
//! (terms with even integer α vanish; for n = 1 this is the exact expansion of the exponential's
//! transform). The tests check n = 0.5 against a Gaussian and n = 1 against the exponential.
//! Tables are built once per index, lazily, and shared by all threads.

use super::analytic::{FOLDING_THRESHOLD, MAXK_THRESHOLD, STEPK_MINIMUM_HLR};
use super::special::{UniformSpline, bessel_j0, gamma_p, gamma_q, gauss_legendre, ln_gamma};
use std::cell::RefCell;
use std::f64::consts::PI;
use std::sync::{OnceLock, RwLock};

const LN_K_MIN: f64 = -6.907_755_278_982_137; // ln 1e-3
const LN_K_MAX: f64 = 9.210_340_371_976_184; // ln 1e4
const LN_K_STEP: f64 = 0.02;
/// Above this k·hlr the large-k series replaces the numerical integral (they agree to ~1e-10
/// from k·hlr ≈ 3 for n ≤ 4 and to ~1e-9 at 12 for n = 6).
const K_NUMERIC: f64 = 12.0;

/// Everything about a unit-flux, unit-hlr Sérsic profile of one index.
#[derive(Debug)]
pub(crate) struct SersicInfo {
    n: f64,
    b: f64,
    /// Central surface brightness A of the unit profile.
    norm: f64,
    /// ⟨r²⟩, ⟨r⁴⟩, ⟨r⁶⟩ of the unit profile.
    moments: [f64; 3],
    spline: UniformSpline,
    /// Large-k series coefficients (c_m, exponent α_m + 2).
    asym: Vec<(f64, f64)>,
    maxk: f64,
    stepk: f64,
}

/// b_n solving P(2n, b) = 1/2.
pub(crate) fn sersic_b(n: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 4.0 * n + 2.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if gamma_p(2.0 * n, mid) < 0.5 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

impl SersicInfo {
    fn build(n: f64) -> SersicInfo {
        let b = sersic_b(n);
        let two_n = 2.0 * n;
        let lng2n = ln_gamma(two_n);
        let norm = (two_n * b.ln() - (2.0 * PI * n).ln() - lng2n).exp();
        let moment = |j: f64| (ln_gamma(two_n + two_n * j) - lng2n - two_n * j * b.ln()).exp();
        let moments = [moment(1.0), moment(2.0), moment(3.0)];

        // Large-k series coefficients.
        let mut asym = Vec::new();
        for m in 1..400 {
            let alpha = m as f64 / n;
            let s = (PI * alpha / 2.0).sin();
            if s.abs() < 1e-12 {
                continue;
            }
            let ln_mag = (2.0 * norm).ln() + m as f64 * b.ln() - ln_gamma(m as f64 + 1.0)
                + (alpha + 1.0) * 2f64.ln()
                + 2.0 * ln_gamma(1.0 + alpha / 2.0);
            let sign = -(if m % 2 == 0 { 1.0 } else { -1.0 }) * s.signum();
            asym.push((sign * ln_mag.exp() * s.abs(), alpha + 2.0));
        }

        // Upper limit of the u integral.
        let mut umax = two_n + 10.0;
        while gamma_q(two_n, umax) > 1e-11 {
            umax *= 1.2;
        }
        let (gx, gw) = gauss_legendre(12);
        let numeric = |k: f64| -> f64 {
            let bn = b.powf(-n);
            let phase = |u: f64| k * bn * u.powf(n);
            let mut sum = 0.0;
            let mut u0 = 0.0;
            while u0 < umax {
                let mut du = (umax - u0).min(0.5);
                while phase(u0 + du) - phase(u0) > 2.0 * PI && du > 1e-12 {
                    du *= 0.5;
                }
                let (mid, half) = (u0 + 0.5 * du, 0.5 * du);
                for (x, w) in gx.iter().zip(&gw) {
                    let u = mid + half * x;
                    let amp = (-u + (two_n - 1.0) * u.ln() - lng2n).exp();
                    sum += w * half * amp * bessel_j0(phase(u));
                }
                u0 += du;
            }
            sum
        };
        let nk = ((LN_K_MAX - LN_K_MIN) / LN_K_STEP).round() as usize + 1;
        let mut vals = Vec::with_capacity(nk);
        for i in 0..nk {
            let k = (LN_K_MIN + i as f64 * LN_K_STEP).exp();
            vals.push(if k <= K_NUMERIC {
                numeric(k)
            } else {
                asym_eval(&asym, k)
            });
        }
        let spline = UniformSpline::new(LN_K_MIN, LN_K_STEP, vals.clone());

        // maxk: the last tabulated k with |f̃| above threshold, refined by bisection.
        let mut maxk = LN_K_MAX.exp();
        if let Some(i) = vals.iter().rposition(|v| v.abs() > MAXK_THRESHOLD)
            && i + 1 < nk
        {
            let (mut lo, mut hi) = (
                LN_K_MIN + i as f64 * LN_K_STEP,
                LN_K_MIN + (i + 1) as f64 * LN_K_STEP,
            );
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if spline.eval(mid).abs() > MAXK_THRESHOLD {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            maxk = hi.exp();
        }
        // stepk: radius enclosing 1 − folding_threshold of the flux.
        let (mut lo, mut hi) = (0.0f64, 1e3f64);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if gamma_p(two_n, b * mid.powf(1.0 / n)) < 1.0 - FOLDING_THRESHOLD {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let stepk = PI / hi.max(STEPK_MINIMUM_HLR);
        SersicInfo {
            n,
            b,
            norm,
            moments,
            spline,
            asym,
            maxk,
            stepk,
        }
    }

    #[inline]
    fn kvalue(&self, k: f64) -> f64 {
        if k < 1e-3 {
            let k2 = k * k;
            1.0 - k2 * self.moments[0] / 4.0 + k2 * k2 * self.moments[1] / 64.0
                - k2 * k2 * k2 * self.moments[2] / 2304.0
        } else if k < 1e4 {
            self.spline.eval(k.ln())
        } else {
            asym_eval(&self.asym, k)
        }
    }
}

fn asym_eval(asym: &[(f64, f64)], k: f64) -> f64 {
    let lnk = k.ln();
    let mut s = 0.0;
    let mut last = f64::INFINITY;
    for &(c, p) in asym {
        let t = c * (-p * lnk).exp();
        s += t;
        let a = t.abs();
        if a < 1e-18 && a < last {
            break;
        }
        last = a;
    }
    s
}

static DEVAUC: OnceLock<&'static SersicInfo> = OnceLock::new();
static OTHERS: RwLock<Vec<(u64, &'static SersicInfo)>> = RwLock::new(Vec::new());
thread_local! {
    static LOCAL: RefCell<Vec<(u64, &'static SersicInfo)>> = const { RefCell::new(Vec::new()) };
}

/// Whether index `n` is supported (0.5 ≤ n ≤ 6); other indices evaluate to NaN, so a drawing
/// fails with an error instead of building a bad table.
pub(crate) fn supported(n: f64) -> bool {
    (0.5..=6.0).contains(&n)
}

/// The (cached) table for index `n`.
pub(crate) fn info(n: f64) -> &'static SersicInfo {
    if n == 4.0 {
        return DEVAUC.get_or_init(|| Box::leak(Box::new(SersicInfo::build(4.0))));
    }
    super::special::cached_table(&OTHERS, &LOCAL, n, || SersicInfo::build(n))
}

/// Unit-flux, unit-hlr Fourier transform at |k|·hlr = `k`.
#[inline]
pub(crate) fn unit_kvalue(n: f64, k: f64) -> f64 {
    if !supported(n) {
        return f64::NAN;
    }
    info(n).kvalue(k)
}

/// Unit-flux, unit-hlr surface brightness at r/hlr = `r`.
pub(crate) fn unit_xvalue(n: f64, r: f64) -> f64 {
    if !supported(n) {
        return f64::NAN;
    }
    let i = info(n);
    i.norm * (-i.b * r.powf(1.0 / i.n)).exp()
}

/// maxk·hlr.
pub(crate) fn unit_maxk(n: f64) -> f64 {
    if !supported(n) {
        return f64::NAN;
    }
    info(n).maxk
}

/// stepk·hlr.
pub(crate) fn unit_stepk(n: f64) -> f64 {
    if !supported(n) {
        return f64::NAN;
    }
    info(n).stepk
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn b_n_known_values() {
        // GalSim / Ciotti & Bertin: b_1 = 1.678347, b_4 = 7.669249.
        assert!((sersic_b(1.0) - 1.678_346_990_016_661).abs() < 1e-10);
        assert!(
            (sersic_b(4.0) - 7.669_249_443_8).abs() < 1e-6,
            "{}",
            sersic_b(4.0)
        );
        assert!((sersic_b(0.5) - std::f64::consts::LN_2).abs() < 1e-12);
    }

    #[test]
    fn n1_matches_exponential_transform() {
        // Unit-hlr exponential: r0 = 1/b_1, f̃ = (1 + k² r0²)^{−3/2}.
        let r0 = 1.0 / sersic_b(1.0);
        for &k in &[
            0.0005, 0.01, 0.3, 1.0, 3.0, 10.0, 39.0, 41.0, 200.0, 5e3, 2e4,
        ] {
            let exact = (1.0 + k * k * r0 * r0).powf(-1.5);
            let got = unit_kvalue(1.0, k);
            assert!((got - exact).abs() < 2e-8, "k={k}: {got} vs {exact}");
        }
    }

    #[test]
    fn n_half_matches_gaussian_transform() {
        let sigma = 1.0 / (2.0 * std::f64::consts::LN_2).sqrt();
        for &k in &[0.0005, 0.1, 1.0, 2.5, 5.0, 8.0, 60.0] {
            let exact = (-0.5 * k * k * sigma * sigma).exp();
            let got = unit_kvalue(0.5, k);
            assert!((got - exact).abs() < 2e-8, "k={k}: {got} vs {exact}");
        }
    }

    #[test]
    fn devaucouleurs_numeric_and_series_agree_at_the_switch() {
        // The tabulated values just below K_NUMERIC come from the integral, those above from the
        // series; both sides of the switch must agree with the series evaluated directly.
        let i = info(4.0);
        for &k in &[5.0, 11.0, 13.0, 30.0] {
            let s = asym_eval(&i.asym, k);
            let t = i.kvalue(k);
            assert!((s - t).abs() < 1e-8, "k={k}: series {s} table {t}");
        }
    }
}
