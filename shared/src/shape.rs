//! Reduced-shear ellipticities and their algebra (ngmix/GalSim conventions).
//!
//! * `g1 + i g2 = |g| e^{2iβ}`, with `|g| = (a − b)/(a + b)`.
//! * `|e| = 2|g| / (1 + |g|²)`; both components scale by the same factor.
//! * Composition `g' = (g + s) / (1 + s* g)` (complex).
//! * Shear matrix acting on positions, `S = (1 − |g|²)^(−1/2) [[1 + g1, g2], [g2, 1 − g1]]`, det 1,
//!   in (x = u, y = v).

/// Reduced shear → distortion `e`. Returns `None` for `|g| ≥ 1`.
pub fn g_to_e(g1: f64, g2: f64) -> Option<(f64, f64)> {
    let g2sq = g1 * g1 + g2 * g2;
    if g2sq >= 1.0 {
        return None;
    }
    if g2sq == 0.0 {
        return Some((0.0, 0.0));
    }
    let f = 2.0 / (1.0 + g2sq);
    Some((g1 * f, g2 * f))
}

/// Distortion `e` → reduced shear. Returns `None` for `|e| ≥ 1`.
pub fn e_to_g(e1: f64, e2: f64) -> Option<(f64, f64)> {
    let e = (e1 * e1 + e2 * e2).sqrt();
    if e >= 1.0 {
        return None;
    }
    if e == 0.0 {
        return Some((0.0, 0.0));
    }
    let g = (e.atanh() / 2.0).tanh();
    Some((e1 * g / e, e2 * g / e))
}

/// Adds shear `s` to ellipticity `g`: `(g + s)/(1 + s* g)`.
pub fn shear_compose(g: (f64, f64), s: (f64, f64)) -> (f64, f64) {
    let (g1, g2) = g;
    let (s1, s2) = s;
    let a = 1.0 + g1 * s1 + g2 * s2;
    let b = g2 * s1 - g1 * s2;
    let den = a * a + b * b;
    (
        (a * (g1 + s1) + b * (g2 + s2)) / den,
        (a * (g2 + s2) - b * (g1 + s1)) / den,
    )
}

/// Shear matrix `[[a, b], [c, d]]` acting on (u, v) positions; determinant 1.
///
/// # Panics
/// If `|g| ≥ 1`.
pub fn shear_matrix(g1: f64, g2: f64) -> [[f64; 2]; 2] {
    let gsq = g1 * g1 + g2 * g2;
    assert!(gsq < 1.0, "shear |g| = {} >= 1", gsq.sqrt());
    let f = 1.0 / (1.0 - gsq).sqrt();
    [[f * (1.0 + g1), f * g2], [f * g2, f * (1.0 - g1)]]
}

/// Second moments `(Irr, Irc, Icc)` from `(e1, e2, T)`: `Irr = (1−e1)T/2`, `Irc = e2 T/2`,
/// `Icc = (1+e1)T/2`.
pub fn e_to_moments(e1: f64, e2: f64, t: f64) -> (f64, f64, f64) {
    (0.5 * (1.0 - e1) * t, 0.5 * e2 * t, 0.5 * (1.0 + e1) * t)
}

/// `(e1, e2, T)` from second moments: `T = Irr + Icc`, `e1 = (Icc − Irr)/T`, `e2 = 2 Irc/T`.
pub fn moments_to_e(irr: f64, irc: f64, icc: f64) -> (f64, f64, f64) {
    let t = irr + icc;
    ((icc - irr) / t, 2.0 * irc / t, t)
}

/// FWHM / σ of a Gaussian, `2 sqrt(2 ln 2)`.
pub const FWHM_PER_SIGMA: f64 = 2.354_820_045_030_949_3;
/// Half-light radius / σ of a Gaussian, `sqrt(2 ln 2)`.
pub const HLR_PER_SIGMA: f64 = 1.177_410_022_515_474_7;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn e_g_round_trip() {
        let (e1, e2) = g_to_e(0.3, -0.2).unwrap();
        let g = (0.3f64 * 0.3 + 0.2 * 0.2).sqrt();
        let e = (e1 * e1 + e2 * e2).sqrt();
        assert!((e - 2.0 * g / (1.0 + g * g)).abs() < 1e-15);
        let (g1, g2) = e_to_g(e1, e2).unwrap();
        assert!((g1 - 0.3).abs() < 1e-14 && (g2 + 0.2).abs() < 1e-14);
        assert!(g_to_e(0.8, 0.7).is_none());
    }

    #[test]
    fn composition_with_zero_and_inverse() {
        let g = (0.1, 0.05);
        assert_eq!(shear_compose(g, (0.0, 0.0)), g);
        assert_eq!(shear_compose((0.0, 0.0), g), g);
        // Composing with the negative returns to round.
        let r = shear_compose(g, (-0.1, -0.05));
        assert!(r.0.abs() < 1e-15 && r.1.abs() < 1e-15);
        // Collinear shears add like tanh of summed rapidities.
        let r = shear_compose((0.2, 0.0), (0.3, 0.0));
        assert!((r.0 - (0.5 / 1.06)).abs() < 1e-15 && r.1.abs() < 1e-15);
    }

    #[test]
    fn shear_matrix_properties() {
        let m = shear_matrix(0.2, -0.1);
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        assert!((det - 1.0).abs() < 1e-14);
        // A circle of radius 1 maps to an ellipse with axis ratio (1-|g|)/(1+|g|).
        let g = (0.05f64).sqrt();
        // eigenvalues of a symmetric matrix
        let tr = m[0][0] + m[1][1];
        let disc = ((m[0][0] - m[1][1]).powi(2) + 4.0 * m[0][1] * m[1][0]).sqrt();
        let (l1, l2) = ((tr + disc) / 2.0, (tr - disc) / 2.0);
        assert!((l2 / l1 - (1.0 - g) / (1.0 + g)).abs() < 1e-14);
        // Shearing moments: M' = S M S^T of a round unit Gaussian gives e = g -> e (distortion).
        let (irr, irc, icc) = {
            // positions (u, v): S acting on (u, v); Icc = <u^2>, Irr = <v^2>
            let s = m;
            let cuu = s[0][0] * s[0][0] + s[0][1] * s[0][1];
            let cvv = s[1][0] * s[1][0] + s[1][1] * s[1][1];
            let cuv = s[0][0] * s[1][0] + s[0][1] * s[1][1];
            (cvv, cuv, cuu)
        };
        let (e1, e2, _) = moments_to_e(irr, irc, icc);
        let (ge1, ge2) = g_to_e(0.2, -0.1).unwrap();
        assert!((e1 - ge1).abs() < 1e-14 && (e2 - ge2).abs() < 1e-14);
    }
}
