//! ngmix adaptive moments (`admom/admom_nb.py`, `metacal-ngmix.md` §5.2).
//!
//! Iterates a Gaussian weight W to the Gaussian-equivalent covariance of the object: each
//! iteration recentres (centroid pass), measures the W-weighted second moments M with the new
//! centre, stops when the shape `e` of M moved by less than `etol` and its size by less than
//! `Ttol` (relative), and otherwise replaces W by `(M⁻¹ − W⁻¹)⁻¹`. Weights use the fast exp and
//! are zero for `χ² ≥ 25`.
//!
//! One deliberate deviation from ngmix: convergence also requires the centroid pass to have
//! moved the centre by less than `etol·sqrt(T_W)`. ngmix tests only e and T, so with a guess
//! offset by half a pixel it stops while the centre still halves its error every iteration; the
//! extra test costs a few iterations and makes e, T and the centre converge to ~1e-8 on a
//! noiseless Gaussian.

use super::fastexp::FastExp;
use super::model::{CHI2_MAX, Pixels};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::observation::{Observation, PsfObs};
use crate::rng::SfRng;
use crate::row::flags;
use crate::shape::{e_to_g, g_to_e};

/// Result of [`admom`] / [`admom_psf`].
///
/// On failure (`flags ≠ 0`) the values are those of the last iteration, NaN where undefined.
#[derive(Clone, Debug, PartialEq)]
pub struct AdmomResult {
    /// Distortion `e = ((Icc − Irr)/T, 2 Irc/T)` of the converged weight.
    pub e: [f64; 2],
    /// Reduced shear equivalent of `e`.
    pub g: [f64; 2],
    /// `T = Irr + Icc` of the converged weight (Gaussian-equivalent, post-PSF), arcsec².
    pub t: f64,
    /// Error on `T` (arcsec²): 4 × the ratio error of `Σ K d r² / Σ K d`.
    pub t_err: f64,
    /// Flux of the weight-shaped template fit, `Σ K d / (area · norm_W · Σ K²)` (image units).
    pub flux: f64,
    /// `Σ K d / sqrt(Σ K² σ²)`.
    pub s2n: f64,
    /// `Σ K d χ⁴ / Σ K d`; 2 for a Gaussian.
    pub rho4: f64,
    /// Centre v (arcsec, relative to the Jacobian centre).
    pub v: f64,
    /// Centre u (arcsec).
    pub u: f64,
    /// Iterations used.
    pub niter: u32,
    /// `shearfarm::row::flags` (`MAXITER`, `CEN_SHIFT`, `RANGE_ERROR` for a singular or
    /// non-positive moment matrix, input flags); 0 on success.
    pub flags: u32,
    /// Errors on `e`: 2 × the ratio errors of the shape sums.
    pub e_err: [f64; 2],
}

/// Adaptive-moment settings (ngmix defaults).
#[derive(Clone, Copy, Debug)]
struct AdmomConfig {
    maxiter: u32,
    shiftmax: f64,
    etol: f64,
    ttol: f64,
}

const DEFAULTS: AdmomConfig = AdmomConfig {
    maxiter: 200,
    shiftmax: 5.0,
    etol: 1e-5,
    ttol: 1e-3,
};

/// Adaptive moments of a galaxy observation. `guess_t` (arcsec²) seeds the weight as ngmix's
/// `AdmomFitter` does: centre `U(±scale/2)`, g `U(±0.3)`, `T = guess_t·(1 + U(±0.1))`.
/// Defaults: maxiter 200, shiftmax 5″ (sky units), etol 1e-5, Ttol 1e-3.
pub fn admom(obs: &Observation, guess_t: f64, rng: &mut SfRng) -> AdmomResult {
    run(&obs.image, &obs.weight, &obs.jacobian, guess_t, rng, 0)
}

/// Adaptive moments of a PSF image; failures also set `PSF_FAILURE`.
pub fn admom_psf(psf: &PsfObs, guess_t: f64, rng: &mut SfRng) -> AdmomResult {
    run(
        &psf.image,
        &psf.weight,
        &psf.jacobian,
        guess_t,
        rng,
        flags::PSF_FAILURE,
    )
}

fn failed(flags: u32) -> AdmomResult {
    let nan = f64::NAN;
    AdmomResult {
        e: [nan; 2],
        g: [nan; 2],
        t: nan,
        t_err: nan,
        flux: nan,
        s2n: nan,
        rho4: nan,
        v: nan,
        u: nan,
        niter: 0,
        flags,
        e_err: [nan; 2],
    }
}

/// `sqrt(var(a/b))` to first order.
fn ratio_err(a: f64, b: f64, var_a: f64, var_b: f64, cov_ab: f64) -> f64 {
    let q = a / b;
    ((var_a - 2.0 * q * cov_ab + q * q * var_b) / (b * b))
        .max(0.0)
        .sqrt()
}

fn run(
    image: &Image,
    weight: &Image,
    jac: &Jacobian,
    guess_t: f64,
    rng: &mut SfRng,
    fail: u32,
) -> AdmomResult {
    let pix = match Pixels::new(image, weight, jac) {
        Ok(p) => p,
        Err(f) => return failed(f | fail),
    };
    if !(guess_t > 0.0 && guess_t.is_finite()) {
        return failed(flags::NONFINITE_INPUT | fail);
    }
    let cfg = DEFAULTS;
    let fe = FastExp::new();
    let scale = jac.scale();
    let (v0, u0) = (
        rng.uniform_range(-0.5 * scale, 0.5 * scale),
        rng.uniform_range(-0.5 * scale, 0.5 * scale),
    );
    let (gg1, gg2) = (rng.uniform_range(-0.3, 0.3), rng.uniform_range(-0.3, 0.3));
    let t0 = guess_t * (1.0 + rng.uniform_range(-0.1, 0.1));
    let (e1, e2) = g_to_e(gg1, gg2).unwrap_or((0.0, 0.0));
    let (mut irr, mut irc, mut icc) = crate::shape::e_to_moments(e1, e2, t0);
    let (mut cv, mut cu) = (v0, u0);
    let (mut e1old, mut e2old, mut told) = (f64::NAN, f64::NAN, f64::NAN);
    let mut fl = 0;
    let n = pix.len();
    let mut niter = 0;
    let mut converged = false;
    while niter < cfg.maxiter {
        niter += 1;
        let det = irr * icc - irc * irc;
        if !(det > 1e-200) {
            fl |= flags::RANGE_ERROR;
            break;
        }
        let (ivv, ivu, iuu) = (icc / det, -irc / det, irr / det);
        let pb = pix.box_of(std::iter::once((cv, cu, irr, irc, icc)), CHI2_MAX);
        let kern = |dv: f64, du: f64| {
            let chi2 = dv * (ivv * dv + ivu * du) + du * (ivu * dv + iuu * du);
            if chi2 < CHI2_MAX {
                fe.exp_neg(0.5 * chi2)
            } else {
                0.0
            }
        };
        // centroid pass
        let (mut sw, mut sv, mut su) = (0.0, 0.0, 0.0);
        pix.for_each_in(pb, |i| {
            let kd = kern(pix.v[i] - cv, pix.u[i] - cu) * pix.d[i];
            sw += kd;
            sv += kd * pix.v[i];
            su += kd * pix.u[i];
        });
        if !(sw > 0.0) {
            fl |= flags::RANGE_ERROR;
            break;
        }
        let (nv, nu) = (sv / sw, su / sw);
        let shift = ((nv - cv).powi(2) + (nu - cu).powi(2)).sqrt();
        cv = nv;
        cu = nu;
        if (cv - v0).abs() > cfg.shiftmax || (cu - u0).abs() > cfg.shiftmax {
            fl |= flags::CEN_SHIFT;
            break;
        }
        // moment pass
        let pb = pix.box_of(std::iter::once((cv, cu, irr, irc, icc)), CHI2_MAX);
        let (mut s2, mut s3, mut s4, mut s5) = (0.0, 0.0, 0.0, 0.0);
        pix.for_each_in(pb, |i| {
            let (dv, du) = (pix.v[i] - cv, pix.u[i] - cu);
            let kd = kern(dv, du) * pix.d[i];
            s2 += kd * (du * du - dv * dv);
            s3 += kd * 2.0 * dv * du;
            s4 += kd * (du * du + dv * dv);
            s5 += kd;
        });
        if !(s5 > 0.0 && s4 > 0.0) {
            fl |= flags::RANGE_ERROR;
            break;
        }
        let (m1, m2, tm) = (s2 / s5, s3 / s5, s4 / s5);
        let (me1, me2) = (m1 / tm, m2 / tm);
        if (me1 - e1old).abs() < cfg.etol
            && (me2 - e2old).abs() < cfg.etol
            && (tm / told - 1.0).abs() < cfg.ttol
            && shift < cfg.etol * (irr + icc).sqrt()
        {
            converged = true;
            break;
        }
        e1old = me1;
        e2old = me2;
        told = tm;
        // de-weight: W ← (M⁻¹ − W⁻¹)⁻¹
        let (mrr, mrc, mcc) = (0.5 * (tm - m1), 0.5 * m2, 0.5 * (tm + m1));
        let mdet = mrr * mcc - mrc * mrc;
        if !(mdet > 1e-200) {
            fl |= flags::RANGE_ERROR;
            break;
        }
        // inverse matrices in (v, u): [[a, b], [b, c]]
        let (na, nb, nc) = (mcc / mdet - ivv, -mrc / mdet - ivu, mrr / mdet - iuu);
        let ndet = na * nc - nb * nb;
        if !(ndet > 1e-200) || !(na > 0.0) {
            fl |= flags::RANGE_ERROR;
            break;
        }
        irr = nc / ndet;
        irc = -nb / ndet;
        icc = na / ndet;
    }
    if !converged && fl & (flags::RANGE_ERROR | flags::CEN_SHIFT) == 0 {
        fl |= flags::MAXITER;
    }
    let mut res = failed(fl);
    res.niter = niter;
    res.v = cv;
    res.u = cu;
    let t = irr + icc;
    let det = irr * icc - irc * irc;
    if !(det > 1e-200) {
        res.flags |= flags::RANGE_ERROR | fail;
        return res;
    }
    // final sums with the converged weight
    let (ivv, ivu, iuu) = (icc / det, -irc / det, irr / det);
    let (mut s2, mut s3, mut s4, mut s5, mut sk2, mut r4) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut c22, mut c33, mut c44, mut c55, mut c24, mut c34, mut c45) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..n {
        let (dv, du) = (pix.v[i] - cv, pix.u[i] - cu);
        let chi2 = dv * (ivv * dv + ivu * du) + du * (ivu * dv + iuu * du);
        if chi2 >= CHI2_MAX {
            continue;
        }
        let k = fe.exp_neg(0.5 * chi2);
        let kd = k * pix.d[i];
        let (f2, f3, f4) = (du * du - dv * dv, 2.0 * dv * du, du * du + dv * dv);
        s2 += kd * f2;
        s3 += kd * f3;
        s4 += kd * f4;
        s5 += kd;
        r4 += kd * chi2 * chi2;
        sk2 += k * k;
        let var = k * k / (pix.ierr[i] * pix.ierr[i]);
        c22 += var * f2 * f2;
        c33 += var * f3 * f3;
        c44 += var * f4 * f4;
        c55 += var;
        c24 += var * f2 * f4;
        c34 += var * f3 * f4;
        c45 += var * f4;
    }
    let e = [(icc - irr) / t, 2.0 * irc / t];
    res.e = e;
    res.g = e_to_g(e[0], e[1])
        .map(|(a, b)| [a, b])
        .unwrap_or([f64::NAN; 2]);
    res.t = t;
    let norm = 1.0 / (2.0 * std::f64::consts::PI * det.sqrt());
    res.flux = s5 / (pix.area * norm * sk2);
    res.s2n = s5 / c55.sqrt();
    res.rho4 = r4 / s5;
    res.t_err = 4.0 * ratio_err(s4, s5, c44, c55, c45);
    res.e_err = [
        2.0 * ratio_err(s2, s4, c22, c44, c24),
        2.0 * ratio_err(s3, s4, c33, c44, c34),
    ];
    if res.flags != 0 {
        res.flags |= fail;
    }
    res
}
