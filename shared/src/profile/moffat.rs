//! Untruncated Moffat profiles `I(r) = (β−1)/(π r0²) (1 + r²/r0²)^{−β}`.
//!
//! The Fourier transform of the unit-flux, unit-r0 profile is
//! `f̃(k) = 2^{1−ν} k^ν K_ν(k) / Γ(ν)` with ν = β − 1 (Hankel transform of `(1 + r²)^{−β}`).
//! `k^ν K_ν(k)` comes from its integral representation ([`x_pow_nu_bessel_k`]); it is tabulated
//! once per β on |k| ≤ 40 (step 0.01, cubic spline through the even extension, so k = 0 is an
//! interior point), evaluated directly below k = 0.05 when β < 2 (the `k^{2ν}` term is then a
//! cusp a spline cannot follow), and from the large-k expansion of K_ν above the table
//! (f̃ < 1e-14 there).

use super::analytic::{FOLDING_THRESHOLD, MAXK_THRESHOLD, STEPK_MINIMUM_HLR};
use super::special::{UniformSpline, ln_gamma, x_pow_nu_bessel_k};
use std::cell::RefCell;
use std::f64::consts::PI;
use std::sync::RwLock;

const K_STEP: f64 = 0.01;
const K_TABLE_MAX: f64 = 40.0;
const K_DIRECT: f64 = 0.05;
/// Mirrored nodes below k = 0.
const K_MIRROR: usize = 8;

#[derive(Debug)]
pub(crate) struct MoffatInfo {
    beta: f64,
    /// 2^{1−ν}/Γ(ν).
    pref: f64,
    spline: UniformSpline,
    maxk: f64,
    stepk: f64,
}

impl MoffatInfo {
    fn build(beta: f64) -> MoffatInfo {
        let nu = beta - 1.0;
        let pref = ((1.0 - nu) * 2f64.ln() - ln_gamma(nu)).exp();
        let direct = |k: f64| {
            if k == 0.0 {
                1.0
            } else {
                pref * x_pow_nu_bessel_k(nu, k)
            }
        };
        let nk = (K_TABLE_MAX / K_STEP).round() as usize + 1;
        let vals: Vec<f64> = (0..nk).map(|i| direct(i as f64 * K_STEP)).collect();
        let mut ext: Vec<f64> = (1..=K_MIRROR).rev().map(|i| vals[i]).collect();
        ext.extend_from_slice(&vals);
        let spline = UniformSpline::new(-(K_MIRROR as f64) * K_STEP, K_STEP, ext);
        // f̃ decreases monotonically: bisect for the threshold.
        let i = vals
            .iter()
            .position(|&v| v < MAXK_THRESHOLD)
            .unwrap_or(nk - 1)
            .max(1);
        let (mut lo, mut hi) = ((i - 1) as f64 * K_STEP, i as f64 * K_STEP);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if direct(mid) > MAXK_THRESHOLD {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let maxk = hi;
        // GalSim SBMoffat: R = folding_threshold^{1/(2(1−β))}, the flux-fraction radius with
        // the 1 in (1 + R²) neglected; at least 5 hlr.
        let r = FOLDING_THRESHOLD.powf(0.5 / (1.0 - beta));
        let hlr = (2f64.powf(1.0 / (beta - 1.0)) - 1.0).sqrt();
        let stepk = PI / r.max(STEPK_MINIMUM_HLR * hlr);
        MoffatInfo {
            beta,
            pref,
            spline,
            maxk,
            stepk,
        }
    }

    #[inline]
    fn kvalue(&self, k: f64) -> f64 {
        if k < K_TABLE_MAX {
            if k < K_DIRECT && self.beta < 2.0 {
                if k == 0.0 {
                    return 1.0;
                }
                return self.pref * x_pow_nu_bessel_k(self.beta - 1.0, k);
            }
            self.spline.eval(k)
        } else {
            // K_ν(k) ≈ sqrt(π/2k) e^{−k} [1 + (4ν²−1)/(8k) + (4ν²−1)(4ν²−9)/(2(8k)²)].
            let nu = self.beta - 1.0;
            let mu = 4.0 * nu * nu;
            let z = 8.0 * k;
            let series = 1.0 + (mu - 1.0) / z + (mu - 1.0) * (mu - 9.0) / (2.0 * z * z);
            self.pref * k.powf(nu) * (PI / (2.0 * k)).sqrt() * (-k).exp() * series
        }
    }
}

static CACHE: RwLock<Vec<(u64, &'static MoffatInfo)>> = RwLock::new(Vec::new());
thread_local! {
    static LOCAL: RefCell<Vec<(u64, &'static MoffatInfo)>> = const { RefCell::new(Vec::new()) };
}

fn info(beta: f64) -> &'static MoffatInfo {
    super::special::cached_table(&CACHE, &LOCAL, beta, || MoffatInfo::build(beta))
}

/// Unit-flux, unit-r0 Fourier transform at |k|·r0 = `k`.
#[inline]
pub(crate) fn unit_kvalue(beta: f64, k: f64) -> f64 {
    if !(beta.is_finite() && beta > 1.0) {
        return f64::NAN;
    }
    info(beta).kvalue(k)
}

/// maxk·r0.
pub(crate) fn unit_maxk(beta: f64) -> f64 {
    if !(beta.is_finite() && beta > 1.0) {
        return f64::NAN;
    }
    info(beta).maxk
}

/// stepk·r0.
pub(crate) fn unit_stepk(beta: f64) -> f64 {
    if !(beta.is_finite() && beta > 1.0) {
        return f64::NAN;
    }
    info(beta).stepk
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_three_halves_is_exponential_in_k() {
        // For β = 3/2 the transform is exactly e^{−k r0}.
        for &k in &[0.0, 0.01, 0.2, 1.0, 3.3, 10.0, 30.0, 70.0] {
            let got = unit_kvalue(1.5, k);
            assert!((got - (-k).exp()).abs() < 1e-10, "k={k}: {got}");
        }
    }

    #[test]
    fn integer_beta_and_table_edges() {
        // β = 3 (ν = 2, integer): compare the table with the direct integral near k = 0,
        // mid-range and across the switch to the large-k expansion at 40.
        let b = 3.0;
        let pref = ((1.0 - 2.0) * 2f64.ln() - ln_gamma(2.0)).exp();
        for &k in &[0.001, 0.013, 0.049, 0.051, 1.234, 9.0, 39.99, 40.01, 55.0] {
            let want = pref * x_pow_nu_bessel_k(2.0, k);
            let got = unit_kvalue(b, k);
            assert!(
                (got - want).abs() < 1e-10 * want.max(1e-6),
                "k={k}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn beta_five_halves_closed_form() {
        // ν = 3/2: K_{3/2}(k) = sqrt(π/2k) e^{−k}(1 + 1/k), so f̃ = (1 + k) e^{−k}.
        for &k in &[0.0, 0.03, 0.5, 2.0, 7.7, 25.0] {
            let got = unit_kvalue(2.5, k);
            let exact = (1.0 + k) * (-k).exp();
            assert!((got - exact).abs() < 1e-10, "k={k}: {got} vs {exact}");
        }
        // maxk solves (1 + k) e^{−k} = 1e-3.
        let mk = unit_maxk(2.5);
        assert!(((1.0 + mk) * (-mk).exp() - 1e-3).abs() < 1e-9);
    }
}
