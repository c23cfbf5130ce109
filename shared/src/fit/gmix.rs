//! Gaussian mixtures in sky coordinates (ngmix conventions, `metacal-ngmix.md` §0, §4.1–4.3).
//!
//! A [`Gauss2D`] holds a flux `p`, a centre `(v, u)` in arcsec relative to a Jacobian's
//! reference pixel and a covariance `[[irr, irc], [irc, icc]]` in arcsec² over (v, u).

use crate::error::{Error, Result};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::shape::{e_to_g, g_to_e};

/// One elliptical Gaussian: flux, centre (arcsec, sky), covariance (arcsec²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gauss2D {
    /// Flux (image units, e.g. electrons).
    pub p: f64,
    /// Centre v (row direction on the sky), arcsec.
    pub v: f64,
    /// Centre u (column direction on the sky), arcsec.
    pub u: f64,
    /// `<v²>` in arcsec².
    pub irr: f64,
    /// `<uv>` in arcsec².
    pub irc: f64,
    /// `<u²>` in arcsec².
    pub icc: f64,
}

impl Gauss2D {
    /// Determinant `irr·icc − irc²` (arcsec⁴).
    #[inline]
    pub fn det(&self) -> f64 {
        self.irr * self.icc - self.irc * self.irc
    }
}

/// A sum of Gaussians.
#[derive(Clone, Debug, PartialEq)]
pub struct GMix {
    /// The components.
    pub gauss: Vec<Gauss2D>,
}

impl GMix {
    /// A single Gaussian with centre `(v, u)` (arcsec), reduced shear `(g1, g2)`, size
    /// `T = Irr + Icc` (arcsec²) and `flux`.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] if `|g| ≥ 1`, `T ≤ 0` or any input is not finite.
    pub fn gauss(v: f64, u: f64, g1: f64, g2: f64, t: f64, flux: f64) -> Result<GMix> {
        if ![v, u, g1, g2, t, flux].iter().all(|x| x.is_finite()) {
            return Err(Error::InvalidInput("non-finite Gaussian parameter".into()));
        }
        if t <= 0.0 {
            return Err(Error::InvalidInput(format!("Gaussian T = {t} <= 0")));
        }
        let (e1, e2) =
            g_to_e(g1, g2).ok_or_else(|| Error::InvalidInput(format!("|g| >= 1: ({g1}, {g2})")))?;
        let (irr, irc, icc) = crate::shape::e_to_moments(e1, e2, t);
        // the component list from the thread's pool (see `GMix::recycle`)
        let mut gauss = crate::scratch::take(1);
        gauss.push(Gauss2D {
            p: flux,
            v,
            u,
            irr,
            irc,
            icc,
        });
        Ok(GMix { gauss })
    }

    /// Gives the component list back to the thread's pool (what the per-object path does
    /// with its PSF mixtures, so that it allocates none once warm).
    pub(crate) fn recycle(self) {
        crate::scratch::recycle(self.gauss);
    }

    /// Total flux `Σ p`.
    pub fn flux(&self) -> f64 {
        self.gauss.iter().map(|g| g.p).sum()
    }

    /// Flux-weighted centre `(v, u)` in arcsec; `(0, 0)` for a zero-flux mixture.
    pub fn centroid(&self) -> (f64, f64) {
        let f = self.flux();
        if f == 0.0 {
            return (0.0, 0.0);
        }
        let v = self.gauss.iter().map(|g| g.p * g.v).sum::<f64>() / f;
        let u = self.gauss.iter().map(|g| g.p * g.u).sum::<f64>() / f;
        (v, u)
    }

    /// Total second moments `(Irr, Irc, Icc)` about the centroid (arcsec²), including the
    /// spread of the component centres; NaN for a zero-flux mixture.
    pub fn moments(&self) -> (f64, f64, f64) {
        let f = self.flux();
        let (vc, uc) = self.centroid();
        let (mut irr, mut irc, mut icc) = (0.0, 0.0, 0.0);
        for g in &self.gauss {
            let (dv, du) = (g.v - vc, g.u - uc);
            irr += g.p * (g.irr + dv * dv);
            irc += g.p * (g.irc + dv * du);
            icc += g.p * (g.icc + du * du);
        }
        (irr / f, irc / f, icc / f)
    }

    /// `T = Irr + Icc` of the whole mixture (arcsec²).
    pub fn t(&self) -> f64 {
        let (irr, _, icc) = self.moments();
        irr + icc
    }

    /// Reduced shear `(g1, g2)` of the whole mixture's second moments; `(NaN, NaN)` if undefined.
    pub fn g(&self) -> (f64, f64) {
        let (irr, irc, icc) = self.moments();
        let (e1, e2, _) = crate::shape::moments_to_e(irr, irc, icc);
        e_to_g(e1, e2).unwrap_or((f64::NAN, f64::NAN))
    }

    /// Convolution with a PSF mixture as ngmix `gmix_convolve_fill`: the PSF is normalised to
    /// unit flux and its flux-weighted centre is removed, so the object keeps its flux and centre.
    /// Components are ordered object-major (n_obj × n_psf).
    pub fn convolve(&self, psf: &GMix) -> GMix {
        let pf = psf.flux();
        let (pv, pu) = psf.centroid();
        let mut out = Vec::with_capacity(self.gauss.len() * psf.gauss.len());
        for o in &self.gauss {
            for p in &psf.gauss {
                out.push(Gauss2D {
                    p: o.p * p.p / pf,
                    v: o.v + (p.v - pv),
                    u: o.u + (p.u - pu),
                    irr: o.irr + p.irr,
                    irc: o.irc + p.irc,
                    icc: o.icc + p.icc,
                });
            }
        }
        GMix { gauss: out }
    }

    /// Renders the mixture on an `nrow × ncol` grid: the density at each pixel centre (exact
    /// `exp`, no truncation) times the pixel area, so the image sums to ≈ flux. Components with a
    /// non-positive determinant contribute nothing.
    pub fn render(&self, nrow: usize, ncol: usize, jac: &Jacobian) -> Image {
        let area = jac.area();
        let comps: Vec<_> = self
            .gauss
            .iter()
            .filter(|g| g.det() > 1e-200)
            .map(|g| {
                let det = g.det();
                (
                    g,
                    g.p * area / (2.0 * std::f64::consts::PI * det.sqrt()),
                    1.0 / det,
                )
            })
            .collect();
        Image::from_fn(nrow, ncol, |r, c| {
            let (v, u) = jac.vu(r as f64, c as f64);
            let mut s = 0.0;
            for (g, norm, idet) in &comps {
                let (dv, du) = (v - g.v, u - g.u);
                let chi2 = (g.icc * dv * dv - 2.0 * g.irc * dv * du + g.irr * du * du) * idet;
                s += norm * (-0.5 * chi2).exp();
            }
            s
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_moments_and_shape_round_trip() {
        let gm = GMix::gauss(0.1, -0.2, 0.2, -0.1, 0.5, 3.0).unwrap();
        assert!((gm.t() - 0.5).abs() < 1e-14);
        let (g1, g2) = gm.g();
        assert!((g1 - 0.2).abs() < 1e-12 && (g2 + 0.1).abs() < 1e-12);
        assert_eq!(gm.flux(), 3.0);
        assert!(GMix::gauss(0.0, 0.0, 0.8, 0.7, 1.0, 1.0).is_err());
        assert!(GMix::gauss(0.0, 0.0, 0.0, 0.0, 0.0, 1.0).is_err());
    }

    /// Known answer: convolving Gaussians adds covariances; an off-centre PSF does not move the
    /// object and the PSF flux is normalised out.
    #[test]
    fn convolve_adds_covariances() {
        let o = GMix::gauss(0.1, 0.2, 0.1, 0.0, 0.4, 5.0).unwrap();
        let mut p = GMix::gauss(0.3, -0.1, 0.0, 0.05, 0.2, 7.0).unwrap();
        p.gauss.push(Gauss2D {
            p: 7.0,
            v: 0.5,
            u: -0.1,
            irr: 0.2,
            irc: 0.0,
            icc: 0.2,
        });
        let c = o.convolve(&p);
        assert_eq!(c.gauss.len(), 2);
        assert!((c.flux() - 5.0).abs() < 1e-12);
        let (v, u) = c.centroid();
        assert!((v - 0.1).abs() < 1e-12 && (u - 0.2).abs() < 1e-12);
        let expect_t = o.t() + p.t();
        assert!(
            (c.t() - expect_t).abs() < 1e-12,
            "{} vs {}",
            c.t(),
            expect_t
        );
    }

    /// Known answer: a well-sampled rendered Gaussian sums to its flux and has its moments.
    #[test]
    fn render_sums_to_flux() {
        let jac = Jacobian::new(40.0, 41.0, 0.1, 0.01, -0.01, 0.1);
        let gm = GMix::gauss(0.05, -0.03, 0.1, 0.2, 0.3, 10.0).unwrap();
        let im = gm.render(81, 83, &jac);
        assert!((im.sum() - 10.0).abs() < 1e-8, "sum {}", im.sum());
        let (mut sv, mut s) = (0.0, 0.0);
        for r in 0..81 {
            for c in 0..83 {
                let (v, _) = jac.vu(r as f64, c as f64);
                sv += im.get(r, c) * v;
                s += im.get(r, c);
            }
        }
        assert!((sv / s - 0.05).abs() < 1e-10);
    }
}
