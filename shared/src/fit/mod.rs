//! Gaussian-mixture models, Levenberg–Marquardt fits with priors, adaptive moments.
//!
//! * [`gmix`]: [`Gauss2D`], [`GMix`] (construction, convolution, exact rendering).
//! * [`fit_psf`]: one-Gaussian LM fit of a PSF image; [`fit_gauss`]: the PSF-convolved `gauss`
//!   galaxy model fitted jointly over bands and epochs with optional [`Priors`].
//! * [`admom`], [`admom_psf`]: ngmix adaptive moments.
//!
//! Conventions are ngmix's (`metacal-ngmix.md` §0, §4, §5): sky coordinates (v, u) in arcsec
//! relative to each Jacobian's reference pixel, `T = Irr + Icc` in arcsec², model pixels are the
//! density at the pixel centre times the pixel area, pixels with weight ≤ 0 are dropped.
//!
//! ## Where this differs from ngmix, on purpose
//! * LM is our own normal-equation Levenberg–Marquardt (private module `lm`): Marquardt
//!   damping with the Newton-decrement stop by default, or MINPACK's `lmder` logic (private
//!   module `minpack`, same path and `nfev` as scipy up to rounding) on request; both solve
//!   the normal equations instead of a QR factorisation.
//! * For an epoch with one convolved Gaussian and uniform weights (metacal's `gauss` target
//!   PSF on a simulated stamp), each LM step takes one cheap pixel pass for the exact χ²,
//!   gradient and S/N sums and the closed-form continuum `JᵀJ` (module `fastgrad`, ~2e-9
//!   relative to the pixel sum; the full sum is used within 2σ of a stamp edge, and a
//!   covariance within 3σ takes the exact pixel-sum `JᵀJ` from fifteen moments). ngmix sums
//!   `JᵀJ` over pixels.
//! * [`Convergence::Tight`] (the default) stops on the Newton decrement instead of MINPACK's
//!   relative tolerances, making the result independent of the start
//!   ([`Convergence::TightSecant`]: the same stop, quasi-Newton steps near the minimum);
//!   [`Convergence::Minpack`] reproduces MINPACK's `lmder` (what ngmix runs) on the normal
//!   equations, tested against scipy's `leastsq` (module `minpack`).
//! * The prior rows use analytic derivatives (ngmix forward-differences them).
//! * The fast model uses the v2.4.1 hard `χ² < 25` cut, not HEAD's apodised window, and our
//!   own table+polynomial exp (relative error ~5e-9, below ngmix's 2e-6).
//! * `s² = Σ_pixels r² / (npix − npar)` over every pixel residual: ngmix's `s_sq` skips the
//!   first pixel residual and adds one empty slot (off-by-one, §4.4); we do not reproduce it.
//!   The relative difference is `O(1/npix)`.
//! * No flag for `T ≤ 0` at a converged galaxy solution (ngmix allows it; the PSF-convolved
//!   model is still valid). With the default priors T is bounded below by 1e-5 anyway.
//! * Adaptive moments also require the centroid to have converged (see [`admom`]).
//! * Pixel loops only visit the box that contains `χ² < 25` of the model (the model is exactly
//!   zero elsewhere, whose residuals enter through a precomputed `Σ (d·sqrt(w))²`).

// `!(x > 0.0)` is used on purpose throughout: it is true for NaN, which must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod fastexp;
pub(crate) mod fastgrad;
pub mod gmix;
pub(crate) mod lm;
pub(crate) mod minpack;
pub(crate) mod model;
pub(crate) mod pixels;
pub mod prior;

pub use gmix::{GMix, Gauss2D};
pub use prior::Priors;
mod gauss;
mod psf;

pub use gauss::{Convergence, GaussFit, Stopping, fit_gauss, fit_gauss_from};
pub use psf::{PsfFit, fit_psf};
mod admom;

pub use admom::{AdmomResult, admom, admom_psf};

#[cfg(test)]
mod tests;
