//! Truncated Moffat profiles: `I(r) = A (1 + r²/r0²)^{−β}` for r < R, zero beyond, with the
//! flux referring to the truncated profile (GalSim's default `flux_untruncated=False`).
//!
//! The transform of the unit-r0, unit-flux profile, `f̃(k) = 2πA ∫₀^R (1+r²)^{−β} J0(kr) r dr`,
//! is integrated with 8-point Gauss–Legendre panels no wider than 0.25 r0 or π/k and tabulated
//! once per (β, R) on 0 ≤ k ≤ K (step min(0.1, 2π/(16R)), i.e. ≥ 16 nodes per period of the
//! edge ringing; cubic spline through the even extension). The hard edge makes f̃ ring with
//! an envelope `E(k) ≈ 2π A (1+R²)^{−β} R (2/(π k R))^{1/2} / k`; K is where E falls to 1e-6
//! (at least 30/r0, at most 100/r0) and f̃ is taken as zero beyond it: the neglected ringing
//! is below 1.3e-5 of the flux even for R = 3 r0 at β = 2.5 (and drawings stop at maxk, where
//! |f̃| = 1e-3, long before).

use super::analytic::{FOLDING_THRESHOLD, MAXK_THRESHOLD, STEPK_MINIMUM_HLR};
use super::special::{UniformSpline, bessel_j0, gauss_legendre};
use std::cell::RefCell;
use std::f64::consts::PI;
use std::sync::RwLock;

const K_MIRROR: usize = 8;

#[derive(Debug)]
pub(crate) struct TruncInfo {
    /// Central surface brightness A of the unit profile.
    norm: f64,
    kmax_table: f64,
    spline: UniformSpline,
    maxk: f64,
    stepk: f64,
    hlr: f64,
}

/// Half-light radius (units of r0) of a Moffat truncated at `r` r0: the enclosed fraction is
/// `(1 − (1+r²)^{1−β}) / (1 − (1+R²)^{1−β})`.
pub(crate) fn trunc_hlr(beta: f64, rt: f64) -> f64 {
    let e = 1.0 - beta;
    (((1.0 + (1.0 + rt * rt).powf(e)) / 2.0).powf(1.0 / e) - 1.0).sqrt()
}

impl TruncInfo {
    fn build(beta: f64, rt: f64) -> TruncInfo {
        let norm = (beta - 1.0) / (PI * (1.0 - (1.0 + rt * rt).powf(1.0 - beta)));
        let (gx, gw) = gauss_legendre(8);
        // Nodes and weights·amplitude for a layout of `np` equal panels on [0, R]; rebuilt only
        // when the panel count (which grows with k) changes.
        let layout = |np: usize| -> (Vec<f64>, Vec<f64>) {
            let h = rt / np as f64;
            let mut r = Vec::with_capacity(8 * np);
            let mut c = Vec::with_capacity(8 * np);
            for i in 0..np {
                let mid = (i as f64 + 0.5) * h;
                for (x, w) in gx.iter().zip(&gw) {
                    let ri = mid + 0.5 * h * x;
                    r.push(ri);
                    c.push(2.0 * PI * norm * w * 0.5 * h * (1.0 + ri * ri).powf(-beta) * ri);
                }
            }
            (r, c)
        };
        let mut cur: (usize, Vec<f64>, Vec<f64>) = (0, Vec::new(), Vec::new());
        let mut ft = |k: f64| -> f64 {
            if k == 0.0 {
                return 1.0;
            }
            let np = (rt / 0.25f64.min(PI / k)).ceil() as usize;
            if np != cur.0 {
                let (r, c) = layout(np);
                cur = (np, r, c);
            }
            cur.1
                .iter()
                .zip(&cur.2)
                .map(|(r, c)| c * bessel_j0(k * r))
                .sum()
        };
        let edge = 2.0 * PI * norm * (1.0 + rt * rt).powf(-beta) * rt * (2.0 / (PI * rt)).sqrt();
        let kmax_table = (edge / 1e-6).powf(2.0 / 3.0).clamp(30.0, 100.0);
        let k_step = 0.1f64.min(2.0 * PI / (16.0 * rt));
        let nk = (kmax_table / k_step).ceil() as usize + 1;
        let vals: Vec<f64> = (0..nk).map(|i| ft(i as f64 * k_step)).collect();
        let maxk = match vals.iter().rposition(|v| v.abs() > MAXK_THRESHOLD) {
            Some(i) if i + 1 < nk => (i + 1) as f64 * k_step,
            Some(_) => kmax_table,
            None => k_step,
        };
        let mut ext: Vec<f64> = (1..=K_MIRROR).rev().map(|i| vals[i]).collect();
        ext.extend_from_slice(&vals);
        let spline = UniformSpline::new(-(K_MIRROR as f64) * k_step, k_step, ext);
        let kmax_table = (nk - 1) as f64 * k_step;
        let hlr = trunc_hlr(beta, rt);
        // GalSim SBMoffat: the untruncated folding radius, capped at the truncation, ≥ 5 hlr.
        let r = FOLDING_THRESHOLD.powf(0.5 / (1.0 - beta)).min(rt);
        let stepk = PI / r.max(STEPK_MINIMUM_HLR * hlr);
        TruncInfo {
            norm,
            kmax_table,
            spline,
            maxk,
            stepk,
            hlr,
        }
    }
}

type Key = (u64, u64);
static CACHE: RwLock<Vec<(Key, &'static TruncInfo)>> = RwLock::new(Vec::new());
thread_local! {
    static LOCAL: RefCell<Vec<(Key, &'static TruncInfo)>> = const { RefCell::new(Vec::new()) };
}

/// Whether (β, R/r0) is supported: β > 1 and R > 0 finite.
pub(crate) fn supported(beta: f64, rt: f64) -> bool {
    beta.is_finite() && beta > 1.0 && rt.is_finite() && rt > 0.0
}

fn info(beta: f64, rt: f64) -> &'static TruncInfo {
    let key = (beta.to_bits(), rt.to_bits());
    if let Some(i) = LOCAL.with(|l| l.borrow().iter().find(|(k, _)| *k == key).map(|(_, i)| *i)) {
        return i;
    }
    let found = CACHE
        .read()
        .ok()
        .and_then(|v| v.iter().find(|(k, _)| *k == key).map(|(_, i)| *i));
    let i = match found {
        Some(i) => i,
        None => {
            let built: &'static TruncInfo = Box::leak(Box::new(TruncInfo::build(beta, rt)));
            match CACHE.write() {
                Ok(mut v) => {
                    if let Some((_, i)) = v.iter().find(|(k, _)| *k == key) {
                        *i
                    } else {
                        v.push((key, built));
                        built
                    }
                }
                Err(_) => built,
            }
        }
    };
    LOCAL.with(|l| l.borrow_mut().push((key, i)));
    i
}

/// Unit-flux, unit-r0 transform at |k| r0 = `k` (NaN if unsupported).
#[inline]
pub(crate) fn unit_kvalue(beta: f64, rt: f64, k: f64) -> f64 {
    if !supported(beta, rt) {
        return f64::NAN;
    }
    let i = info(beta, rt);
    if k >= i.kmax_table {
        0.0
    } else {
        i.spline.eval(k)
    }
}

/// Unit-flux, unit-r0 surface brightness at r/r0 = `r`.
pub(crate) fn unit_xvalue(beta: f64, rt: f64, r: f64) -> f64 {
    if !supported(beta, rt) {
        return f64::NAN;
    }
    if r >= rt {
        0.0
    } else {
        info(beta, rt).norm * (1.0 + r * r).powf(-beta)
    }
}

/// (maxk·r0, stepk·r0, hlr/r0).
pub(crate) fn unit_sizes(beta: f64, rt: f64) -> (f64, f64, f64) {
    if !supported(beta, rt) {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let i = info(beta, rt);
    (i.maxk, i.stepk, i.hlr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncated_transform_tends_to_untruncated_and_is_normalised() {
        // Truncated at R = 15 r0, β = 3.5 misses (1 + 225)^{−2.5} = 1.3e-6 of the flux: the
        // transform must agree with the untruncated one to ~1e-5.
        for &k in &[0.0, 0.5, 2.0, 6.0, 11.0] {
            let got = unit_kvalue(3.5, 15.0, k);
            let want = super::super::moffat::unit_kvalue(3.5, k);
            assert!((got - want).abs() < 1e-5, "k={k}: {got} vs {want}");
        }
        assert!((unit_kvalue(2.5, 3.0, 0.0) - 1.0).abs() < 1e-12);
        // Half-light radius: numerical enclosed flux of the truncated profile.
        let (beta, rt) = (3.0, 2.5);
        let h = trunc_hlr(beta, rt);
        let (x, w) = gauss_legendre(8);
        let np = 200;
        let mut s = 0.0;
        for i in 0..np {
            let mid = (i as f64 + 0.5) * h / np as f64;
            for (xi, wi) in x.iter().zip(&w) {
                let r = mid + 0.5 * h / np as f64 * xi;
                s += wi * 0.5 * h / np as f64 * 2.0 * PI * r * unit_xvalue(beta, rt, r);
            }
        }
        assert!((s - 0.5).abs() < 1e-10, "enclosed {s}");
    }
}
