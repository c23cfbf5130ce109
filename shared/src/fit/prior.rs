//! Priors of the galaxy fit, as residual rows `r = sqrt(−2 ln p)` (ngmix `PriorSimpleSep`,
//! `metacal-ngmix.md` §4.4).

use serde::{Deserialize, Serialize};

/// Separable priors of the `gauss` galaxy fit.
///
/// Rows added to the LM residual vector, in this order: the centroid (two rows, `v/σ` and
/// `u/σ` about the Jacobian centre), the shape (one Bernstein–Armstrong row), and flat priors on
/// T and on every band's flux (no row: a value out of range rejects the LM step, as ngmix's
/// `GMixRangeError` does).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Priors {
    /// Gaussian centroid prior width in arcsec (`CenPrior(0, 0, σ, σ)`).
    pub cen_sigma: f64,
    /// Bernstein–Armstrong shape prior width `σ` (`GPriorBA(σ)`), dimensionless.
    pub g_sigma: f64,
    /// Flat T prior `(min, max)` in arcsec²; strict inequalities.
    pub t_range: (f64, f64),
    /// Flat flux prior `(min, max)` per band, in image units (electrons); strict inequalities.
    pub flux_range: (f64, f64),
}

impl Default for Priors {
    /// The paper's priors (Yamamoto et al., Table 4), with the centroid prior as the code ran it.
    ///
    /// * **Centroid:** the table says "flat 0 < p < 0.11", but a flat prior on a positive offset
    ///   would forbid half the plane; `roman_imsim/shape_measurement.py` (v1.1, see
    ///   `meds-psc-roman-imsim.md` §C.7) uses a Gaussian `CenPrior` of σ = 0.11″, one Roman
    ///   pixel. We use that: `cen_sigma = 0.11`.
    /// * **Shape:** "Gaussian σ_|g| = 0.3" is in ngmix `GPriorBA(0.3)` (the Gaussian g prior has
    ///   no LM row, §4.4): `g_sigma = 0.3`.
    /// * **Size:** flat `1e-5 < T < 1e4` arcsec², the table's range. (The code used
    ///   `[1e-4, 1e2]`; the two give identical fits for every object that converges inside both.)
    /// * **Flux:** flat `0 < F < 1e6`, the table's range (the code used `[0, 1e5]`).
    ///
    /// The bulge-fraction prior of the table applies only to `bdf` fits, not to `gauss`.
    fn default() -> Self {
        Self {
            cen_sigma: 0.11,
            g_sigma: 0.3,
            t_range: (1e-5, 1e4),
            flux_range: (0.0, 1e6),
        }
    }
}

/// Bernstein–Armstrong (2014) g prior row: `ln p = 2 ln(1 − g²) − g²/(2σ²)` (peak 0), so
/// `r = sqrt(g²/σ² − 4 ln(1 − g²))`. Returns `(r, ∂r/∂g1, ∂r/∂g2)`, or `None` for `|g| ≥ 1`.
///
/// At `g = 0` the row is not differentiable (`r ∝ |g|`); the gradient returned there is 0.
pub fn ba_row(g1: f64, g2: f64, sigma: f64) -> Option<(f64, f64, f64)> {
    let gsq = g1 * g1 + g2 * g2;
    if !(gsq < 1.0) {
        return None;
    }
    let omg = 1.0 - gsq;
    let r2 = gsq / (sigma * sigma) - 4.0 * omg.ln();
    let r = r2.max(0.0).sqrt();
    if r <= 0.0 {
        return Some((0.0, 0.0, 0.0));
    }
    // d(r²)/dg_i = 2 g_i/σ² + 8 g_i/(1 − g²); dr = d(r²)/(2r)
    let c = (1.0 / (sigma * sigma) + 4.0 / omg) / r;
    Some((r, g1 * c, g2 * c))
}

/// ln p of the BA prior (unnormalised, peak 0); `-inf` for `|g| ≥ 1`.
pub fn ba_lnprob(g1: f64, g2: f64, sigma: f64) -> f64 {
    let gsq = g1 * g1 + g2 * g2;
    if gsq >= 1.0 {
        return f64::NEG_INFINITY;
    }
    2.0 * (1.0 - gsq).ln() - gsq / (2.0 * sigma * sigma)
}

#[inline]
pub(crate) fn in_flat(x: f64, range: (f64, f64)) -> bool {
    x > range.0 && x < range.1
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known answer: r² = −2 ln p, and the gradient matches a central difference.
    #[test]
    fn ba_prior_value_and_gradient() {
        let (g1, g2, s) = (0.2, -0.15, 0.3);
        let (r, d1, d2) = ba_row(g1, g2, s).unwrap();
        let gsq: f64 = g1 * g1 + g2 * g2;
        // hand value: g²/σ² − 4 ln(1 − g²) with g² = 0.0625
        let expect = 0.0625 / 0.09 - 4.0 * (1.0f64 - 0.0625).ln();
        assert!((r * r - expect).abs() < 1e-13);
        assert!((r * r + 2.0 * ba_lnprob(g1, g2, s)).abs() < 1e-13);
        assert!((gsq - 0.0625).abs() < 1e-15);
        let h = 1e-6;
        let n1 = (ba_row(g1 + h, g2, s).unwrap().0 - ba_row(g1 - h, g2, s).unwrap().0) / (2.0 * h);
        let n2 = (ba_row(g1, g2 + h, s).unwrap().0 - ba_row(g1, g2 - h, s).unwrap().0) / (2.0 * h);
        assert!(
            (d1 - n1).abs() < 1e-8 && (d2 - n2).abs() < 1e-8,
            "{d1} {n1} {d2} {n2}"
        );
        assert!(ba_row(0.8, 0.6, s).is_none());
        assert_eq!(ba_row(0.0, 0.0, s), Some((0.0, 0.0, 0.0)));
    }

    #[test]
    fn default_priors_are_the_papers() {
        let p = Priors::default();
        assert_eq!(p.cen_sigma, 0.11);
        assert_eq!(p.g_sigma, 0.3);
        assert!(in_flat(1.0, p.t_range) && !in_flat(2e4, p.t_range));
        assert!(!in_flat(0.0, p.flux_range) && in_flat(10.0, p.flux_range));
    }
}
