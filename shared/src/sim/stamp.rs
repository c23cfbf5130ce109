//! The stamp rule: the smallest multiple of 32 pixels whose square holds 99.5 % of the flux of
//! the sheared, elongated object convolved with the PSF (and the pixel), at its offset.
//!
//! For a Gaussian galaxy and a Gaussian PSF the convolved object is an elliptical Gaussian of
//! covariance `C = σ_g² S Sᵀ + σ_p² I + (p²/12) I` (S the shear matrix of the total shear, p the
//! pixel scale: the pixel's own variance), and the fraction inside the box is computed exactly
//! up to quadrature error (< 1e-9): `F = ∫ du φ(u) [Φ((v₊ − μ(u))/s) − Φ((v₋ − μ(u))/s)]`,
//! with the conditional mean `μ(u) = (C_uv/C_uu) u` and `s² = C_vv − C_uv²/C_uu`, by composite
//! Simpson over `u`.
//!
//! APPROXIMATION for the other models: they are replaced by the Gaussian of the same second
//! moment (exponential: σ² = 3 h², h = hlr/1.678 347; de Vaucouleurs: σ² = 10.84 hlr², from
//! ⟨r²⟩ = Γ(16)/(Γ(8) b⁸) hlr² with b = 7.669 25; a bulge + disk + knots sum: the flux-weighted
//! σ², knots as a Gaussian of the disk's hlr), a Moffat PSF by the Gaussian of the same FWHM,
//! the Roman PSF by the Gaussian of its adaptive second moments.
//! A heavy-tailed profile is not a Gaussian, so for those the 99.5 % is only indicative.

use super::{GalaxyModel, PsfModel, SimSpec};
use crate::error::{Error, Result};
use crate::shape::{FWHM_PER_SIGMA, HLR_PER_SIGMA, shear_compose, shear_matrix};

/// Complementary error function, relative accuracy ~1e-14 (series below 2.5, continued fraction
/// above).
pub fn erfc(x: f64) -> f64 {
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x < 2.5 {
        return 1.0 - erf_series(x);
    }
    // Continued fraction erfc(x) = e^{−x²}/√π · 1/(x + (1/2)/(x + 1/(x + (3/2)/(x + ...)))),
    // evaluated from the tail; 60 levels converge to machine precision for x ≥ 2.5.
    let mut f = x;
    for k in (1..=60).rev() {
        f = x + (k as f64 * 0.5) / f;
    }
    (-x * x).exp() / (std::f64::consts::PI.sqrt() * f)
}

/// Error function (see [`erfc`]).
pub fn erf(x: f64) -> f64 {
    if x.abs() < 2.5 {
        erf_series(x)
    } else {
        1.0 - erfc(x)
    }
}

fn erf_series(x: f64) -> f64 {
    // erf x = 2/√π Σ (−1)^n x^{2n+1} / (n! (2n+1)); at |x| < 2.5 the largest term is ~e^{6.25}/..,
    // so about 3 digits are lost to cancellation: ~1e-13 absolute.
    let x2 = x * x;
    let mut term = x;
    let mut sum = x;
    let mut n = 0.0;
    loop {
        n += 1.0;
        term *= -x2 / n;
        let add = term / (2.0 * n + 1.0);
        sum += add;
        if add.abs() < 1e-17 * sum.abs() {
            break;
        }
    }
    sum * std::f64::consts::FRAC_2_SQRT_PI
}

/// Fast erfc, fractional error < 1.2e-7 everywhere (the Chebyshev-fitted exponential form of
/// Press et al., Numerical Recipes, `erfcc`); used by the stamp rule, where ~1e-7 on a 99.5 %
/// threshold is irrelevant and the accurate [`erfc`] would dominate the cost of an object.
#[inline]
fn erfc_fast(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// Standard normal CDF (via [`erfc_fast`]).
#[inline]
fn phi_cdf(x: f64) -> f64 {
    0.5 * erfc_fast(-x / std::f64::consts::SQRT_2)
}

/// Fraction of a 2-d Gaussian of covariance `[[C_uu, C_uv], [C_uv, C_vv]]` (any unit) centred at
/// `centre = (u0, v0)` that falls inside the box `|u| ≤ half, |v| ≤ half`. Absolute accuracy
/// about 1e-7 (the fast erfc and the 48-interval quadrature; checked against the analytic
/// round case and a direct 2-d sum).
pub fn gaussian_box_fraction(cov: [[f64; 2]; 2], half: f64, centre: (f64, f64)) -> f64 {
    let (cuu, cuv, cvv) = (cov[0][0], cov[0][1], cov[1][1]);
    let su = cuu.sqrt();
    let slope = cuv / cuu;
    let s = (cvv - cuv * cuv / cuu).max(0.0).sqrt();
    // Integrate over u' = u − u0 on [−half − u0, half − u0], clipped to ±9σ (φ < 3e-18 beyond).
    let lo = (-half - centre.0).max(-9.0 * su);
    let hi = (half - centre.0).min(9.0 * su);
    if hi <= lo {
        return 0.0;
    }
    let (vlo, vhi) = (-half - centre.1, half - centre.1);
    let f = |u: f64| {
        let dens = (-0.5 * u * u / cuu).exp() / (su * (2.0 * std::f64::consts::PI).sqrt());
        let mu = slope * u;
        let p = if s > 0.0 {
            phi_cdf((vhi - mu) / s) - phi_cdf((vlo - mu) / s)
        } else if (vlo..=vhi).contains(&mu) {
            1.0
        } else {
            0.0
        };
        dens * p
    };
    // Composite Simpson with h ≤ 18σ/48 = 0.375σ: the integrand is analytic and decays like a
    // Gaussian, so the only error comes from the box edges, where it is already ≤ φ(3σ); the
    // test `box_fraction_matches_analytic_and_direct_integral` checks it.
    let n = 48;
    let h = (hi - lo) / n as f64;
    let mut acc = f(lo) + f(hi);
    for i in 1..n {
        acc += if i % 2 == 1 { 4.0 } else { 2.0 } * f(lo + i as f64 * h);
    }
    acc * h / 3.0
}

/// Variance per axis (arcsec²) of the Gaussian standing in for a round galaxy model.
pub fn galaxy_sigma2(model: &GalaxyModel) -> f64 {
    const EXP_HLR_PER_H: f64 = 1.678_346_990_016_661_7;
    const DEV_S2_PER_HLR2: f64 = 10.84;
    let gauss = |hlr: f64| (hlr / HLR_PER_SIGMA).powi(2);
    let exp = |hlr: f64| 3.0 * (hlr / EXP_HLR_PER_H).powi(2);
    match *model {
        GalaxyModel::Gaussian { hlr } => gauss(hlr),
        GalaxyModel::Exponential { hlr } => exp(hlr),
        GalaxyModel::DeVaucouleurs { hlr } => DEV_S2_PER_HLR2 * hlr * hlr,
        GalaxyModel::BulgeDiskKnots {
            disk_hlr,
            bulge_hlr,
            bulge_frac,
            knot_frac,
            ..
        } => {
            let disk_frac = 1.0 - bulge_frac - knot_frac;
            bulge_frac * DEV_S2_PER_HLR2 * bulge_hlr * bulge_hlr
                + disk_frac * exp(disk_hlr)
                + knot_frac * gauss(disk_hlr)
        }
    }
}

/// Variance per axis (arcsec²) of the Gaussian standing in for the PSF; `band` is the spec's
/// (used by a Roman PSF without its own band).
///
/// The Roman optical PSF stands in as the Gaussian of its adaptive (Gaussian-weighted) second
/// moments, `σ² = T_admom/2` (H158, SCA 1: σ = 0.052″), measured once per PSF on its oversampled image
/// ([`crate::roman::RomanOptics`]). APPROXIMATION: its Airy wings and diffraction spikes hold
/// more flux far out than that Gaussian (about 5 % beyond a 3.6″ box in H158); for the presets'
/// 1″ galaxies the stamp is set by the galaxy.
///
/// # Errors
/// [`Error::Config`] for a Roman PSF with a bad SCA or position.
pub fn psf_sigma2(model: &PsfModel, band: crate::render::Band) -> Result<f64> {
    match *model {
        PsfModel::Gaussian { hlr } => Ok((hlr / HLR_PER_SIGMA).powi(2)),
        PsfModel::Moffat { fwhm, .. } => Ok((fwhm / FWHM_PER_SIGMA).powi(2)),
        PsfModel::Roman { .. } => Ok(model.roman(band)?.map(|p| p.sigma2()).unwrap_or(f64::NAN)),
    }
}

/// Covariance (arcsec², in (u, v)) of the Gaussian stand-in of the object with intrinsic
/// ellipticity `g` under applied shear `applied`, convolved with the PSF and the pixel.
///
/// # Errors
/// [`Error::Config`] for a bad Roman PSF; [`Error::InvalidInput`] when the total |g| ≥ 1.
pub fn object_covariance(
    spec: &SimSpec,
    g: [f64; 2],
    applied: (f64, f64),
) -> Result<[[f64; 2]; 2]> {
    covariance_of(spec, &spec.galaxy, g, applied)
}

/// [`object_covariance`] of galaxy model `galaxy` (an object's own size) in `spec`'s PSF,
/// band and pixel.
fn covariance_of(
    spec: &SimSpec,
    galaxy: &GalaxyModel,
    g: [f64; 2],
    applied: (f64, f64),
) -> Result<[[f64; 2]; 2]> {
    let (t1, t2) = shear_compose((g[0], g[1]), applied);
    if t1 * t1 + t2 * t2 >= 1.0 {
        return Err(Error::InvalidInput(format!(
            "total shear ({t1}, {t2}) has |g| >= 1"
        )));
    }
    let s = shear_matrix(t1, t2);
    let sg = galaxy_sigma2(galaxy);
    let extra = psf_sigma2(&spec.psf, spec.band)? + spec.pixel_scale * spec.pixel_scale / 12.0;
    // S is symmetric, so S Sᵀ = S².
    let ss = [
        [
            s[0][0] * s[0][0] + s[0][1] * s[1][0],
            s[0][0] * s[0][1] + s[0][1] * s[1][1],
        ],
        [
            s[1][0] * s[0][0] + s[1][1] * s[1][0],
            s[1][0] * s[0][1] + s[1][1] * s[1][1],
        ],
    ];
    Ok([
        [sg * ss[0][0] + extra, sg * ss[0][1]],
        [sg * ss[1][0], sg * ss[1][1] + extra],
    ])
}

/// The stamp side (pixels) for an object: the smallest multiple of `spec.stamp_multiple` whose
/// square, centred on the stamp's true centre, holds `spec.stamp_flux_fraction` of the flux of
/// the object at its `offset` (row, col; pixels) in EVERY realisation in `applied` (the stamp
/// is shared by the four realisations so they can share the pixel noise), capped at
/// `spec.stamp_max`. `spec.stamp_override` wins when set.
///
/// # Errors
/// As [`object_covariance`].
pub fn stamp_size(
    spec: &SimSpec,
    g: [f64; 2],
    offset: [f64; 2],
    applied: &[(f64, f64)],
) -> Result<usize> {
    stamp_size_of(spec, &spec.galaxy, g, offset, applied)
}

/// [`stamp_size`] for galaxy model `galaxy` instead of `spec.galaxy` (an object with its own
/// size, `sim.size`).
///
/// # Errors
/// As [`object_covariance`].
pub fn stamp_size_of(
    spec: &SimSpec,
    galaxy: &GalaxyModel,
    g: [f64; 2],
    offset: [f64; 2],
    applied: &[(f64, f64)],
) -> Result<usize> {
    if let Some(n) = spec.stamp_override {
        return Ok(n);
    }
    let p = spec.pixel_scale;
    let covs: Vec<[[f64; 2]; 2]> = applied
        .iter()
        .map(|&a| covariance_of(spec, galaxy, g, a))
        .collect::<Result<_>>()?;
    // u is the column direction, v the row direction (simple Jacobian).
    let centre = (offset[1] * p, offset[0] * p);
    let mult = spec.stamp_multiple.max(1);
    let mut n = mult;
    while n < spec.stamp_max {
        let half = 0.5 * n as f64 * p;
        // The box fraction is at most either marginal fraction (two erfc each): a cheap test
        // that skips most sizes that are too small.
        let marginal = |var: f64, c0: f64| {
            let s = (2.0 * var).sqrt();
            0.5 * (erfc_fast((-half - c0) / s) - erfc_fast((half - c0) / s))
        };
        let frac = spec.stamp_flux_fraction;
        if covs
            .iter()
            .any(|c| marginal(c[0][0], centre.0) < frac || marginal(c[1][1], centre.1) < frac)
        {
            n += mult;
            continue;
        }
        if covs
            .iter()
            .all(|c| gaussian_box_fraction(*c, half, centre) >= frac)
        {
            return Ok(n);
        }
        n += mult;
    }
    Ok(spec.stamp_max)
}
