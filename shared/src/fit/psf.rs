//! One-Gaussian LM fit of a PSF image (ngmix `Fitter('gauss')` + `SimplePSFGuesser`).

use super::gauss::finish;
use super::gmix::GMix;
use super::lm::{LmConfig, levmar};
use super::model::{Epoch, GaussModel, Pixels};
use crate::observation::PsfObs;
use crate::rng::SfRng;
use crate::row::flags;
use crate::shape::FWHM_PER_SIGMA;

/// Result of [`fit_psf`].
#[derive(Clone, Debug, PartialEq)]
pub struct PsfFit {
    /// The fitted Gaussian in the PSF Jacobian's sky frame (empty on failure).
    pub gmix: GMix,
    /// Reduced shear of the fit.
    pub g: [f64; 2],
    /// `T` in arcsec² (includes the pixel response if the image does).
    pub t: f64,
    /// Flux (image units).
    pub flux: f64,
    /// `shearfarm::row::flags`; `PSF_FAILURE` plus a reason on failure.
    pub flags: u32,
    /// Function evaluations of the last try.
    pub nfev: u32,
}

/// Fits one (unconvolved) Gaussian `[v, u, g1, g2, T, F]` to a PSF image.
///
/// Guesses as `SimplePSFGuesser`: centre `U(±0.01)`″, g `U(±0.05)`,
/// `T = 2 (3.5·scale / 2.3548)² × U(0.9, 1.1)`, flux = image sum × `U(0.9, 1.1)`; up to `ntry`
/// tries. No priors; LM defaults (ftol = xtol = 1e-5, maxfev 4000).
pub fn fit_psf(psf: &PsfObs, rng: &mut SfRng, ntry: u32) -> PsfFit {
    let fail = |f: u32, nfev: u32| PsfFit {
        gmix: GMix { gauss: Vec::new() },
        g: [f64::NAN; 2],
        t: f64::NAN,
        flux: f64::NAN,
        flags: f | flags::PSF_FAILURE,
        nfev,
    };
    let pix = match Pixels::new(&psf.image, &psf.weight, &psf.jacobian) {
        Ok(p) => p,
        Err(f) => return fail(f, 0),
    };
    let sum = pix.sum();
    let ep = match Epoch::new(pix, None, 0) {
        Ok(e) => e,
        Err(f) => return fail(f, 0),
    };
    let mut model = GaussModel::new(vec![ep], 1, None);
    let sigma = 3.5 * psf.jacobian.scale() / FWHM_PER_SIGMA;
    let tguess = 2.0 * sigma * sigma;
    let cfg = LmConfig::default();
    let mut last = fail(0, 0);
    for _ in 0..ntry.max(1) {
        let x0 = [
            rng.uniform_range(-0.01, 0.01),
            rng.uniform_range(-0.01, 0.01),
            rng.uniform_range(-0.05, 0.05),
            rng.uniform_range(-0.05, 0.05),
            tguess * rng.uniform_range(0.9, 1.1),
            sum * rng.uniform_range(0.9, 1.1),
        ];
        let out = levmar(&mut model, &x0, &cfg);
        let res = finish(&mut model, out, flags::PSF_FAILURE);
        let p = &res.pars;
        let gm = GMix::gauss(p[0], p[1], p[2], p[3], p[4], p[5]);
        let mut f = res.flags;
        if gm.is_err() {
            f |= flags::PSF_FAILURE | flags::RANGE_ERROR;
        }
        let out = PsfFit {
            gmix: gm.unwrap_or(GMix { gauss: Vec::new() }),
            g: [p[2], p[3]],
            t: p[4],
            flux: p[5],
            flags: f,
            nfev: res.nfev,
        };
        if f == 0 {
            return out;
        }
        last = out;
    }
    last
}
