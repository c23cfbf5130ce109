//! The [`Profile`] enum: analytic galaxy and PSF profiles and their transformations.

use super::{KValue, Psf, moffat, moffat_trunc, sersic};
use crate::error::{Error, Result};
use crate::rng::SfRng;
use crate::shape::{FWHM_PER_SIGMA, HLR_PER_SIGMA, shear_matrix};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// GalSim `maxk_threshold`: maxk is where |f̃(k)| falls to this fraction of the flux.
pub const MAXK_THRESHOLD: f64 = 1e-3;
/// GalSim `folding_threshold`: stepk keeps all but this fraction of the flux inside π/stepk.
pub const FOLDING_THRESHOLD: f64 = 5e-3;
/// GalSim `stepk_minimum_hlr`: π/stepk is at least this many half-light radii.
pub const STEPK_MINIMUM_HLR: f64 = 5.0;
/// Half-light radius of an exponential in units of its scale radius: (1 + x) e^{−x} = 1/2.
pub const EXP_HLR_PER_R0: f64 = 1.678_346_990_016_661;

/// An analytic surface-brightness profile on the sky (u, v) in arcsec, fluxes in electrons.
///
/// Transformations follow GalSim: a [`Profile::Transformed`] evaluates to
/// `flux_scale / |det J| · f(J⁻¹(x − offset))` in real space and
/// `flux_scale · f̃(Jᵀk) e^{−i k·offset}` in Fourier space.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Profile {
    /// Round Gaussian, `F/(2πσ²) exp(−r²/2σ²)`.
    Gaussian {
        /// σ in arcsec.
        sigma: f64,
        /// Total flux.
        flux: f64,
    },
    /// Round exponential disk, `F/(2π r0²) exp(−r/r0)`.
    Exponential {
        /// Scale radius r0 in arcsec (hlr = 1.67835 r0).
        scale_radius: f64,
        /// Total flux.
        flux: f64,
    },
    /// Round untruncated Sérsic profile `∝ exp(−b_n (r/hlr)^{1/n})`; its Fourier transform is a
    /// numerically tabulated Hankel transform (built once per index n). Supported 0.5 ≤ n ≤ 6.
    Sersic {
        /// Sérsic index (4 = de Vaucouleurs).
        n: f64,
        /// Half-light radius in arcsec.
        hlr: f64,
        /// Total flux.
        flux: f64,
    },
    /// Round untruncated Moffat `F (β−1)/(π r0²) (1 + r²/r0²)^{−β}`, β > 1.
    Moffat {
        /// Moffat β.
        beta: f64,
        /// Scale radius r0 in arcsec (FWHM = 2 r0 sqrt(2^{1/β} − 1)).
        scale_radius: f64,
        /// Total flux.
        flux: f64,
    },
    /// Moffat truncated at radius `trunc` (GalSim `Moffat(trunc=...)` with the default
    /// `flux_untruncated=False`: `flux` is the flux inside `trunc`).
    MoffatTruncated {
        /// Moffat β (> 1).
        beta: f64,
        /// Scale radius r0 in arcsec (FWHM = 2 r0 sqrt(2^{1/β} − 1) of the untruncated shape).
        scale_radius: f64,
        /// Truncation radius in arcsec.
        trunc: f64,
        /// Flux inside the truncation radius.
        flux: f64,
    },
    /// Point sources (GalSim `RandomKnots`), each carrying `flux / positions.len()`.
    Knots {
        /// (u, v) positions in arcsec.
        positions: Vec<[f64; 2]>,
        /// Total flux.
        flux: f64,
    },
    /// A square box of side `width` arcsec with uniform surface brightness.
    Pixel {
        /// Side in arcsec.
        width: f64,
        /// Total flux.
        flux: f64,
    },
    /// A sum of profiles.
    Sum(Vec<Profile>),
    /// A linear map, shift and flux rescaling of another profile.
    Transformed {
        /// The untransformed profile.
        inner: Box<Profile>,
        /// Linear map J on (u, v) positions: a point x of `inner` moves to `J x + offset`.
        jac: [[f64; 2]; 2],
        /// Shift (du, dv) in arcsec.
        offset: [f64; 2],
        /// Flux multiplier.
        flux_scale: f64,
    },
}

fn matmul(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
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

/// Singular values (major, minor) of a 2×2 matrix, as GalSim's Transformation computes them.
pub(crate) fn singular_values(j: [[f64; 2]; 2]) -> (f64, f64) {
    let h1 = (j[0][0] + j[1][1]).hypot(j[0][1] - j[1][0]);
    let h2 = (j[0][0] - j[1][1]).hypot(j[0][1] + j[1][0]);
    (0.5 * (h1 + h2), 0.5 * (h1 - h2).abs())
}

impl Profile {
    /// Gaussian of standard deviation `sigma` arcsec.
    pub fn gaussian_sigma(sigma: f64, flux: f64) -> Profile {
        Profile::Gaussian { sigma, flux }
    }

    /// Gaussian of half-light radius `hlr` arcsec.
    pub fn gaussian_hlr(hlr: f64, flux: f64) -> Profile {
        Profile::Gaussian {
            sigma: hlr / HLR_PER_SIGMA,
            flux,
        }
    }

    /// Gaussian of full width at half maximum `fwhm` arcsec.
    pub fn gaussian_fwhm(fwhm: f64, flux: f64) -> Profile {
        Profile::Gaussian {
            sigma: fwhm / FWHM_PER_SIGMA,
            flux,
        }
    }

    /// Exponential disk of half-light radius `hlr` arcsec.
    pub fn exponential_hlr(hlr: f64, flux: f64) -> Profile {
        Profile::Exponential {
            scale_radius: hlr / EXP_HLR_PER_R0,
            flux,
        }
    }

    /// De Vaucouleurs (Sérsic n = 4) profile of half-light radius `hlr` arcsec.
    pub fn devaucouleurs_hlr(hlr: f64, flux: f64) -> Profile {
        Profile::Sersic { n: 4.0, hlr, flux }
    }

    /// Sérsic profile of index `n` (0.5 ≤ n ≤ 6) and half-light radius `hlr` arcsec.
    pub fn sersic_hlr(n: f64, hlr: f64, flux: f64) -> Profile {
        Profile::Sersic { n, hlr, flux }
    }

    /// Untruncated Moffat profile of index `beta` (> 1) and FWHM `fwhm` arcsec.
    pub fn moffat_fwhm(beta: f64, fwhm: f64, flux: f64) -> Profile {
        let r0 = fwhm / (2.0 * (2f64.powf(1.0 / beta) - 1.0).sqrt());
        Profile::Moffat {
            beta,
            scale_radius: r0,
            flux,
        }
    }

    /// Moffat of index `beta` and FWHM `fwhm` arcsec truncated at `trunc` arcsec (GalSim
    /// `Moffat(beta, fwhm=..., trunc=...)`; `trunc = 0` means untruncated, as in GalSim).
    pub fn moffat_fwhm_truncated(beta: f64, fwhm: f64, trunc: f64, flux: f64) -> Profile {
        let r0 = fwhm / (2.0 * (2f64.powf(1.0 / beta) - 1.0).sqrt());
        if trunc == 0.0 {
            return Profile::Moffat {
                beta,
                scale_radius: r0,
                flux,
            };
        }
        Profile::MoffatTruncated {
            beta,
            scale_radius: r0,
            trunc,
            flux,
        }
    }

    /// GalSim `RandomKnots`: `npoints` point sources drawn from a round Gaussian of half-light
    /// radius `hlr` arcsec, each with flux `flux / npoints`.
    pub fn knots(npoints: usize, hlr: f64, flux: f64, rng: &mut SfRng) -> Profile {
        let sigma = hlr / HLR_PER_SIGMA;
        let positions = (0..npoints)
            .map(|_| [sigma * rng.normal(), sigma * rng.normal()])
            .collect();
        Profile::Knots { positions, flux }
    }

    /// Unit-flux square box of side `scale` arcsec (a pixel response).
    pub fn pixel(scale: f64) -> Profile {
        Profile::Pixel {
            width: scale,
            flux: 1.0,
        }
    }

    /// Sum of profiles.
    pub fn sum(parts: Vec<Profile>) -> Profile {
        Profile::Sum(parts)
    }

    /// A point source (delta function) of flux `flux` at the origin (one knot).
    pub fn point_source(flux: f64) -> Profile {
        Profile::Knots {
            positions: vec![[0.0, 0.0]],
            flux,
        }
    }

    /// Like [`Profile::shear`], but returns an error instead of panicking for |g| ≥ 1 or a
    /// non-finite shear.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] naming the shear.
    pub fn try_shear(self, g1: f64, g2: f64) -> Result<Profile> {
        if !(g1.is_finite() && g2.is_finite()) || g1 * g1 + g2 * g2 >= 1.0 {
            return Err(Error::InvalidInput(format!(
                "shear ({g1}, {g2}) needs |g| < 1"
            )));
        }
        Ok(self.shear(g1, g2))
    }

    /// Checks every parameter: finite, positive sizes, Moffat β > 1, Sérsic 0.5 ≤ n ≤ 6,
    /// non-singular finite transformations, finite fluxes and positions.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] naming the first bad parameter.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: f64| Err(Error::InvalidInput(format!("profile {what} = {v}")));
        let size = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                bad(what, v)
            }
        };
        let fl = |v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                bad("flux", v)
            }
        };
        match self {
            Profile::Gaussian { sigma, flux } => size("sigma", *sigma).and(fl(*flux)),
            Profile::Exponential { scale_radius, flux } => {
                size("scale_radius", *scale_radius).and(fl(*flux))
            }
            Profile::Sersic { n, hlr, flux } => {
                if !(0.5..=6.0).contains(n) {
                    return bad("Sersic n (supported 0.5..=6)", *n);
                }
                size("hlr", *hlr).and(fl(*flux))
            }
            Profile::Moffat {
                beta,
                scale_radius,
                flux,
            } => {
                if !(beta.is_finite() && *beta > 1.0) {
                    return bad("Moffat beta (must be > 1)", *beta);
                }
                size("scale_radius", *scale_radius).and(fl(*flux))
            }
            Profile::MoffatTruncated {
                beta,
                scale_radius,
                trunc,
                flux,
            } => {
                if !(beta.is_finite() && *beta > 1.0) {
                    return bad("Moffat beta (must be > 1)", *beta);
                }
                size("trunc", *trunc)?;
                size("scale_radius", *scale_radius).and(fl(*flux))
            }
            Profile::Knots { positions, flux } => {
                if let Some(p) = positions
                    .iter()
                    .find(|p| !(p[0].is_finite() && p[1].is_finite()))
                {
                    return bad("knot position u", p[0]).and(bad("knot position v", p[1]));
                }
                fl(*flux)
            }
            Profile::Pixel { width, flux } => size("pixel width", *width).and(fl(*flux)),
            Profile::Sum(parts) => parts.iter().try_for_each(|p| p.validate()),
            Profile::Transformed {
                inner,
                jac,
                offset,
                flux_scale,
            } => {
                let det = jac[0][0] * jac[1][1] - jac[0][1] * jac[1][0];
                if !(det.is_finite() && det != 0.0) {
                    return bad("transformation determinant", det);
                }
                if !(offset[0].is_finite() && offset[1].is_finite()) {
                    return bad("shift", offset[0] + offset[1]);
                }
                fl(*flux_scale)?;
                inner.validate()
            }
        }
    }

    /// Builds any lazily tabulated transform this profile needs (Sérsic, Moffat), so that the
    /// first drawing does not pay for it (0.1–0.5 s per Sérsic index, ~20 ms per Moffat β).
    pub fn prepare_tables(&self) {
        match self {
            Profile::Sersic { n, .. } if (0.5..=6.0).contains(n) => {
                let _ = sersic::unit_maxk(*n);
            }
            Profile::Moffat { beta, .. } if *beta > 1.0 => {
                let _ = moffat::unit_maxk(*beta);
            }
            Profile::MoffatTruncated {
                beta,
                scale_radius,
                trunc,
                ..
            } => {
                let _ = moffat_trunc::unit_sizes(*beta, trunc / scale_radius);
            }
            Profile::Sum(parts) => parts.iter().for_each(|p| p.prepare_tables()),
            Profile::Transformed { inner, .. } => inner.prepare_tables(),
            _ => {}
        }
    }

    /// Applies the linear map `m` and then adds `add_offset` (the whole profile, including any
    /// earlier shift, is mapped).
    fn map(self, m: [[f64; 2]; 2], add_offset: [f64; 2], fscale: f64) -> Profile {
        match self {
            Profile::Transformed {
                inner,
                jac,
                offset,
                flux_scale,
            } => {
                let o = [
                    m[0][0] * offset[0] + m[0][1] * offset[1],
                    m[1][0] * offset[0] + m[1][1] * offset[1],
                ];
                Profile::Transformed {
                    inner,
                    jac: matmul(m, jac),
                    offset: [o[0] + add_offset[0], o[1] + add_offset[1]],
                    flux_scale: flux_scale * fscale,
                }
            }
            other => Profile::Transformed {
                inner: Box::new(other),
                jac: m,
                offset: add_offset,
                flux_scale: fscale,
            },
        }
    }

    /// Shears by the reduced shear (g1, g2) with the area-preserving matrix of
    /// [`shear_matrix`] (GalSim `shear`). Requires |g| < 1 (a larger shear panics, as
    /// [`shear_matrix`] does).
    pub fn shear(self, g1: f64, g2: f64) -> Profile {
        self.map(shear_matrix(g1, g2), [0.0, 0.0], 1.0)
    }

    /// Shifts by (du, dv) arcsec.
    pub fn shift(self, du: f64, dv: f64) -> Profile {
        self.map([[1.0, 0.0], [0.0, 1.0]], [du, dv], 1.0)
    }

    /// The same profile with total flux `flux`. A zero-flux profile cannot be rescaled and is
    /// returned unchanged.
    pub fn with_flux(self, flux: f64) -> Profile {
        let f = self.total_flux();
        if f == 0.0 {
            return self;
        }
        self.scale_flux(flux / f)
    }

    /// Multiplies the flux by `s`.
    pub fn scale_flux(self, s: f64) -> Profile {
        match self {
            Profile::Gaussian { sigma, flux } => Profile::Gaussian {
                sigma,
                flux: flux * s,
            },
            Profile::Exponential { scale_radius, flux } => Profile::Exponential {
                scale_radius,
                flux: flux * s,
            },
            Profile::Sersic { n, hlr, flux } => Profile::Sersic {
                n,
                hlr,
                flux: flux * s,
            },
            Profile::Moffat {
                beta,
                scale_radius,
                flux,
            } => Profile::Moffat {
                beta,
                scale_radius,
                flux: flux * s,
            },
            Profile::MoffatTruncated {
                beta,
                scale_radius,
                trunc,
                flux,
            } => Profile::MoffatTruncated {
                beta,
                scale_radius,
                trunc,
                flux: flux * s,
            },
            Profile::Knots { positions, flux } => Profile::Knots {
                positions,
                flux: flux * s,
            },
            Profile::Pixel { width, flux } => Profile::Pixel {
                width,
                flux: flux * s,
            },
            Profile::Sum(parts) => {
                Profile::Sum(parts.into_iter().map(|p| p.scale_flux(s)).collect())
            }
            Profile::Transformed {
                inner,
                jac,
                offset,
                flux_scale,
            } => Profile::Transformed {
                inner,
                jac,
                offset,
                flux_scale: flux_scale * s,
            },
        }
    }

    /// Dilates by `s` keeping the flux (GalSim `dilate`).
    pub fn dilate(self, s: f64) -> Profile {
        self.map([[s, 0.0], [0.0, s]], [0.0, 0.0], 1.0)
    }

    /// Rotates by `theta` radians counter-clockwise in (u, v).
    pub fn rotate(self, theta: f64) -> Profile {
        let (s, c) = theta.sin_cos();
        self.map([[c, -s], [s, c]], [0.0, 0.0], 1.0)
    }

    /// General linear map `m` on (u, v) positions (`m[0] = [dudx, dudy]`, `m[1] = [dvdx, dvdy]`
    /// in GalSim's `transform` order), flux preserved.
    pub fn transform(self, m: [[f64; 2]; 2]) -> Profile {
        self.map(m, [0.0, 0.0], 1.0)
    }

    /// Total flux.
    pub fn total_flux(&self) -> f64 {
        match self {
            Profile::Gaussian { flux, .. }
            | Profile::Exponential { flux, .. }
            | Profile::Sersic { flux, .. }
            | Profile::Moffat { flux, .. }
            | Profile::MoffatTruncated { flux, .. }
            | Profile::Knots { flux, .. }
            | Profile::Pixel { flux, .. } => *flux,
            Profile::Sum(parts) => parts.iter().map(|p| p.total_flux()).sum(),
            Profile::Transformed {
                inner, flux_scale, ..
            } => inner.total_flux() * flux_scale,
        }
    }

    /// Surface brightness (flux per arcsec²) at (u, v) arcsec; `None` for profiles without a
    /// real-space form (knots).
    pub fn xvalue(&self, u: f64, v: f64) -> Option<f64> {
        match self {
            Profile::Gaussian { sigma, flux } => {
                let s2 = sigma * sigma;
                Some(flux / (2.0 * PI * s2) * (-(u * u + v * v) / (2.0 * s2)).exp())
            }
            Profile::Exponential {
                scale_radius: r0,
                flux,
            } => {
                let r = (u * u + v * v).sqrt();
                Some(flux / (2.0 * PI * r0 * r0) * (-r / r0).exp())
            }
            Profile::Sersic { n, hlr, flux } => {
                let r = (u * u + v * v).sqrt() / hlr;
                Some(flux / (hlr * hlr) * sersic::unit_xvalue(*n, r))
            }
            Profile::Moffat {
                beta,
                scale_radius: r0,
                flux,
            } => {
                let r2 = (u * u + v * v) / (r0 * r0);
                Some(flux * (beta - 1.0) / (PI * r0 * r0) * (1.0 + r2).powf(-beta))
            }
            Profile::MoffatTruncated {
                beta,
                scale_radius: r0,
                trunc,
                flux,
            } => {
                let r = (u * u + v * v).sqrt() / r0;
                Some(flux / (r0 * r0) * moffat_trunc::unit_xvalue(*beta, trunc / r0, r))
            }
            Profile::Knots { .. } => None,
            Profile::Pixel { width, flux } => {
                let h = 0.5 * width;
                Some(if u.abs() < h && v.abs() < h {
                    flux / (width * width)
                } else {
                    0.0
                })
            }
            Profile::Sum(parts) => {
                let mut s = 0.0;
                for p in parts {
                    s += p.xvalue(u, v)?;
                }
                Some(s)
            }
            Profile::Transformed {
                inner,
                jac,
                offset,
                flux_scale,
            } => {
                let det = jac[0][0] * jac[1][1] - jac[0][1] * jac[1][0];
                let (x, y) = (u - offset[0], v - offset[1]);
                let xi = (jac[1][1] * x - jac[0][1] * y) / det;
                let yi = (-jac[1][0] * x + jac[0][0] * y) / det;
                Some(flux_scale / det.abs() * inner.xvalue(xi, yi)?)
            }
        }
    }

    /// Half-light radius in arcsec for round single profiles (also through a flux-preserving
    /// similarity: dilation and rotation); `None` otherwise.
    pub fn half_light_radius(&self) -> Option<f64> {
        match self {
            Profile::Gaussian { sigma, .. } => Some(sigma * HLR_PER_SIGMA),
            Profile::Exponential { scale_radius, .. } => Some(scale_radius * EXP_HLR_PER_R0),
            Profile::Sersic { hlr, .. } => Some(*hlr),
            Profile::Moffat {
                beta, scale_radius, ..
            } => Some(scale_radius * (2f64.powf(1.0 / (beta - 1.0)) - 1.0).sqrt()),
            Profile::MoffatTruncated {
                beta,
                scale_radius,
                trunc,
                ..
            } => Some(scale_radius * moffat_trunc::trunc_hlr(*beta, trunc / scale_radius)),
            Profile::Transformed { inner, jac, .. } => {
                let (major, minor) = singular_values(*jac);
                if (major - minor).abs() <= 1e-12 * major {
                    inner.half_light_radius().map(|h| h * major)
                } else {
                    None
                }
            }
            _ => None,
        }
    }

    fn kvalue_impl(&self, ku: f64, kv: f64) -> Complex64 {
        match self {
            Profile::Gaussian { sigma, flux } => Complex64::new(
                flux * (-0.5 * sigma * sigma * (ku * ku + kv * kv)).exp(),
                0.0,
            ),
            Profile::Exponential {
                scale_radius: r0,
                flux,
            } => {
                let t = 1.0 + r0 * r0 * (ku * ku + kv * kv);
                Complex64::new(flux / (t * t.sqrt()), 0.0)
            }
            Profile::Sersic { n, hlr, flux } => {
                let k = hlr * (ku * ku + kv * kv).sqrt();
                Complex64::new(flux * sersic::unit_kvalue(*n, k), 0.0)
            }
            Profile::Moffat {
                beta,
                scale_radius: r0,
                flux,
            } => {
                let k = r0 * (ku * ku + kv * kv).sqrt();
                Complex64::new(flux * moffat::unit_kvalue(*beta, k), 0.0)
            }
            Profile::MoffatTruncated {
                beta,
                scale_radius: r0,
                trunc,
                flux,
            } => {
                let k = r0 * (ku * ku + kv * kv).sqrt();
                Complex64::new(flux * moffat_trunc::unit_kvalue(*beta, trunc / r0, k), 0.0)
            }
            Profile::Knots { positions, flux } => {
                if positions.is_empty() {
                    return Complex64::new(0.0, 0.0);
                }
                let each = flux / positions.len() as f64;
                let mut s = Complex64::new(0.0, 0.0);
                for p in positions {
                    let (sn, cs) = (-(ku * p[0] + kv * p[1])).sin_cos();
                    s += Complex64::new(cs, sn);
                }
                s * each
            }
            Profile::Pixel { width, flux } => {
                Complex64::new(flux * sinc_half(ku * width) * sinc_half(kv * width), 0.0)
            }
            Profile::Sum(parts) => parts.iter().map(|p| p.kvalue_impl(ku, kv)).sum(),
            Profile::Transformed {
                inner,
                jac,
                offset,
                flux_scale,
            } => {
                // f̃'(k) = A f̃(Jᵀ k) e^{−i k·x0}
                let kx = jac[0][0] * ku + jac[1][0] * kv;
                let ky = jac[0][1] * ku + jac[1][1] * kv;
                let base = inner.kvalue_impl(kx, ky) * *flux_scale;
                let ph = ku * offset[0] + kv * offset[1];
                if ph == 0.0 {
                    base
                } else {
                    let (s, c) = (-ph).sin_cos();
                    base * Complex64::new(c, s)
                }
            }
        }
    }

    fn maxk_impl(&self) -> f64 {
        match self {
            Profile::Gaussian { sigma, .. } => (-2.0 * MAXK_THRESHOLD.ln()).sqrt() / sigma,
            Profile::Exponential { scale_radius, .. } => {
                MAXK_THRESHOLD.powf(-1.0 / 3.0) / scale_radius
            }
            Profile::Sersic { n, hlr, .. } => sersic::unit_maxk(*n) / hlr,
            Profile::Moffat {
                beta, scale_radius, ..
            } => moffat::unit_maxk(*beta) / scale_radius,
            Profile::MoffatTruncated {
                beta,
                scale_radius,
                trunc,
                ..
            } => moffat_trunc::unit_sizes(*beta, trunc / scale_radius).0 / scale_radius,
            Profile::Knots { .. } => f64::INFINITY,
            Profile::Pixel { width, .. } => 2.0 / (MAXK_THRESHOLD * width),
            Profile::Sum(parts) => parts.iter().map(|p| p.maxk_impl()).fold(0.0, f64::max),
            Profile::Transformed { inner, jac, .. } => {
                let (_, minor) = singular_values(*jac);
                inner.maxk_impl() / minor
            }
        }
    }

    fn stepk_impl(&self) -> f64 {
        match self {
            Profile::Gaussian { sigma, .. } => {
                let r = (-2.0 * FOLDING_THRESHOLD.ln())
                    .sqrt()
                    .max(STEPK_MINIMUM_HLR * HLR_PER_SIGMA);
                PI / (r * sigma)
            }
            Profile::Exponential { scale_radius, .. } => {
                // R solves (1 + R) e^{−R} = folding_threshold (fixed-point iteration).
                let mut r = -FOLDING_THRESHOLD.ln();
                for _ in 0..50 {
                    r = (1.0 + r).ln() - FOLDING_THRESHOLD.ln();
                }
                PI / (r.max(STEPK_MINIMUM_HLR * EXP_HLR_PER_R0) * scale_radius)
            }
            Profile::Sersic { n, hlr, .. } => sersic::unit_stepk(*n) / hlr,
            Profile::Moffat {
                beta, scale_radius, ..
            } => moffat::unit_stepk(*beta) / scale_radius,
            Profile::MoffatTruncated {
                beta,
                scale_radius,
                trunc,
                ..
            } => moffat_trunc::unit_sizes(*beta, trunc / scale_radius).1 / scale_radius,
            Profile::Knots { positions, .. } => {
                let r = positions
                    .iter()
                    .map(|p| p[0].hypot(p[1]))
                    .fold(0.0, f64::max);
                if r > 0.0 { PI / r } else { f64::INFINITY }
            }
            Profile::Pixel { width, .. } => PI / width,
            Profile::Sum(parts) => parts
                .iter()
                .map(|p| p.stepk_impl())
                .fold(f64::INFINITY, f64::min),
            Profile::Transformed {
                inner, jac, offset, ..
            } => {
                let (major, _) = singular_values(*jac);
                let sk = inner.stepk_impl() / major;
                let shift = offset[0].abs().max(offset[1].abs());
                if shift > 0.0 {
                    PI / (PI / sk + shift)
                } else {
                    sk
                }
            }
        }
    }
}

/// sin(x/2)/(x/2), the Fourier transform of a unit-width box at k = x/width.
#[inline]
pub(crate) fn sinc_half(x: f64) -> f64 {
    let h = 0.5 * x;
    if h.abs() < 1e-4 {
        1.0 - h * h / 6.0
    } else {
        h.sin() / h
    }
}

impl KValue for Profile {
    fn kvalue(&self, ku: f64, kv: f64) -> Complex64 {
        self.kvalue_impl(ku, kv)
    }
    fn flux(&self) -> f64 {
        self.total_flux()
    }
    fn maxk(&self) -> f64 {
        self.maxk_impl()
    }
    fn stepk(&self) -> f64 {
        self.stepk_impl()
    }
}

impl Psf for Profile {}
