//! Shear-bias estimators (m, c), the paired bootstrap and the Poisson bootstrap.
//!
//! # The estimator
//! The four shear realisations s = 0..4 apply (+g, 0), (−g, 0), (0, +g), (0, −g)
//! ([`crate::job::realisation_shear`]). For realisation s and component i, over the kept objects:
//!
//! * response `R_ii,s = mean[(g_i[ip] − g_i[im]) / (2·step)]` (metacal step, default 0.01);
//! * calibrated shear `ĝ_i,s = mean(g_i[noshear]) / R_ii,s` — the object count cancels, so
//!   `ĝ_i,s = 2·step · Σ g_i[noshear] / Σ (g_i[ip] − g_i[im])`, which is also what makes a
//!   weighted (bootstrap) version a ratio of weighted sums;
//! * `m1 = (ĝ_1,0 − ĝ_1,1)/(2g) − 1`, `c1 = (ĝ_1,0 + ĝ_1,1)/2`;
//!   `m2 = (ĝ_2,2 − ĝ_2,3)/(2g) − 1`, `c2 = (ĝ_2,2 + ĝ_2,3)/2`;
//! * cross terms (the names of the reference code, `des_analysis.py`, see
//!   `meds-psc-roman-imsim.md` C.10): `m12 = (ĝ_1,2 − ĝ_1,3)/(2g)` (the leak of an applied g2
//!   into the measured g1, no "−1"), `m21 = (ĝ_2,0 − ĝ_2,1)/(2g)`; and the additive bias measured
//!   in the realisations where that component has no applied shear, `c12 = (ĝ_1,2 + ĝ_1,3)/2`
//!   and `c21 = (ĝ_2,0 + ĝ_2,1)/2` (estimates of c1 and c2 that are independent of m1, m2).
//!   Every ĝ_i,s is calibrated by the diagonal response `R_ii,s` of its own realisation; the
//!   off-diagonal responses R12, R21 are reported, not used;
//! * an object counts only where it was measured without flags (`ShapeRow::flags() == 0`, all
//!   values finite) in all four realisations; everything else is dropped from all four.
//!
//! # Errors
//! * [`BiasAccumulator::bootstrap`]: the exact (multinomial) bootstrap. The resampling unit is
//!   the object, or the ring pair (objects 2k and 2k+1, when row 2k+1 has `ring_twin` set), and
//!   by default ([`Resampling::Paired`]) a unit is drawn jointly in all four realisations so the
//!   common shape and pixel noise keeps cancelling; R is recomputed in every replicate; the error
//!   is the standard deviation (N − 1) of the replicates. [`Resampling::Independent`] resamples
//!   each realisation on its own, the paper's convention (conservative: it ignores the pairing).
//! * [`PoissonBootstrap`]: each unit gets the weight Poisson(1) hashed from
//!   (seed, replicate, region, unit), the same in every realisation, and each replicate keeps
//!   16 weighted sums; accumulators from different jobs merge by addition, memory is
//!   O(replicates). This is what the coordinator can keep live at any scale.
//!
//! # Paired experiments
//! [`paired_bootstrap`] (exact) and [`PairedPoisson`] give Δm1, Δm2, Δc1, Δc2 of one variant
//! against a reference variant measured on the same objects and noise, with errors from the
//! same bootstrap replicates applied to both (see [`paired`]).

mod accumulator;
pub mod paired;
#[cfg(test)]
mod paired_tests;
mod poisson;
#[cfg(test)]
mod tests;

pub use accumulator::{BiasAccumulator, Resampling};
pub use paired::{PairedPoisson, PairedSummary, paired_bootstrap};
pub use poisson::{PoissonBootstrap, poisson1_from_uniform};

use serde::{Deserialize, Serialize};

/// Default metacal step of the estimator (matches `MeasureConfig::default().step`).
pub const DEFAULT_STEP: f64 = 0.01;

/// Default number of bootstrap replicates (the paper's).
pub const DEFAULT_REPLICATES: usize = 200;

/// m and c of one variant with bootstrap errors (the `summary.json` entry).
///
/// All errors are 0 in a point estimate ([`BiasAccumulator::estimate`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BiasSummary {
    /// Objects kept (unflagged in all four realisations).
    pub n_objects: u64,
    /// Objects seen but dropped because a row was flagged (or non-finite) in some realisation.
    pub n_flagged: u64,
    /// Objects seen, unflagged so far, but not yet measured in all four realisations.
    pub n_incomplete: u64,
    /// Resampling units kept (objects, or ring pairs counted once).
    pub n_units: u64,
    /// Bootstrap replicates behind the errors (0 for a point estimate).
    pub n_replicates: u64,
    /// Mean response R11 over realisations.
    pub r11: f64,
    /// Mean response R22 over realisations.
    pub r22: f64,
    /// Mean off-diagonal response R12 = ⟨(g1(2p) − g1(2m))/(2·step)⟩ over realisations.
    pub r12: f64,
    /// Mean off-diagonal response R21 = ⟨(g2(1p) − g2(1m))/(2·step)⟩ over realisations.
    pub r21: f64,
    /// Multiplicative bias, component 1.
    pub m1: f64,
    /// Bootstrap error of m1.
    pub m1_err: f64,
    /// Multiplicative bias, component 2.
    pub m2: f64,
    /// Bootstrap error of m2.
    pub m2_err: f64,
    /// Additive bias, component 1.
    pub c1: f64,
    /// Bootstrap error of c1.
    pub c1_err: f64,
    /// Additive bias, component 2.
    pub c2: f64,
    /// Bootstrap error of c2.
    pub c2_err: f64,
    /// Cross term: response of measured g1 to applied g2, `(ĝ_1,2 − ĝ_1,3)/(2g)`.
    pub m12: f64,
    /// Bootstrap error of m12.
    pub m12_err: f64,
    /// Cross term: response of measured g2 to applied g1, `(ĝ_2,0 − ĝ_2,1)/(2g)`.
    pub m21: f64,
    /// Bootstrap error of m21.
    pub m21_err: f64,
    /// Additive bias of g1 from the ±g2 realisations, `(ĝ_1,2 + ĝ_1,3)/2`.
    pub c12: f64,
    /// Bootstrap error of c12.
    pub c12_err: f64,
    /// Additive bias of g2 from the ±g1 realisations, `(ĝ_2,0 + ĝ_2,1)/2`.
    pub c21: f64,
    /// Bootstrap error of c21.
    pub c21_err: f64,
}

/// Number of sums per unit: for each realisation s, `[Σ g1, Σ g2, Σ Δ11, Σ Δ22]` at `4s..4s+4`,
/// where `Δii = g_i[ip] − g_i[im]` (not yet divided by `2·step`).
pub(crate) const NSUM: usize = 16;

/// Per-unit (or total) sums of the four realisations, layout as [`NSUM`].
pub(crate) type Sums = [f64; NSUM];

/// The eight bias statistics in a fixed order: m1, m2, c1, c2, m12, m21, c12, c21.
pub(crate) type Stat = [f64; 8];

/// Computes the statistics from sums; `None` when a response sum is zero or a value non-finite.
pub(crate) fn stat_from_sums(s: &Sums, shear: f64, step: f64) -> Option<Stat> {
    let gh = |i: usize, r: usize| -> f64 { 2.0 * step * s[4 * r + i] / s[4 * r + 2 + i] };
    let (g1p, g1m, g1p2, g1m2) = (gh(0, 0), gh(0, 1), gh(0, 2), gh(0, 3));
    let (g2p, g2m, g2p1, g2m1) = (gh(1, 2), gh(1, 3), gh(1, 0), gh(1, 1));
    let two_g = 2.0 * shear;
    let out = [
        (g1p - g1m) / two_g - 1.0,
        (g2p - g2m) / two_g - 1.0,
        0.5 * (g1p + g1m),
        0.5 * (g2p + g2m),
        (g1p2 - g1m2) / two_g,
        (g2p1 - g2m1) / two_g,
        0.5 * (g1p2 + g1m2),
        0.5 * (g2p1 + g2m1),
    ];
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// Writes a statistic into a summary (values, or errors when `errors`).
pub(crate) fn put_stat(sum: &mut BiasSummary, st: &Stat, errors: bool) {
    let f: [&mut f64; 8] = if errors {
        [
            &mut sum.m1_err,
            &mut sum.m2_err,
            &mut sum.c1_err,
            &mut sum.c2_err,
            &mut sum.m12_err,
            &mut sum.m21_err,
            &mut sum.c12_err,
            &mut sum.c21_err,
        ]
    } else {
        [
            &mut sum.m1,
            &mut sum.m2,
            &mut sum.c1,
            &mut sum.c2,
            &mut sum.m12,
            &mut sum.m21,
            &mut sum.c12,
            &mut sum.c21,
        ]
    };
    for (dst, v) in f.into_iter().zip(st) {
        *dst = *v;
    }
}

/// Standard deviation (N − 1 normalisation) of each statistic over replicates; replicates
/// that gave no statistic (a zero response sum) are skipped. `None` with fewer than 2.
pub(crate) fn replicate_std(reps: &[Option<Stat>]) -> Option<Stat> {
    let ok: Vec<&Stat> = reps.iter().flatten().collect();
    if ok.len() < 2 {
        return None;
    }
    let n = ok.len() as f64;
    let mut out = [0.0; 8];
    for (k, o) in out.iter_mut().enumerate() {
        let mean = ok.iter().map(|s| s[k]).sum::<f64>() / n;
        let var = ok.iter().map(|s| (s[k] - mean).powi(2)).sum::<f64>() / (n - 1.0);
        *o = var.sqrt();
    }
    Some(out)
}
