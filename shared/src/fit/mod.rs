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

// `!(x > 0.0)` is used on purpose throughout: it is true for NaN, which must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod fastexp;
pub mod gmix;
pub(crate) mod lm;
pub(crate) mod model;
pub mod prior;

pub use gmix::{GMix, Gauss2D};
pub use prior::Priors;
mod gauss;
mod psf;

pub use gauss::{GaussFit, fit_gauss};
pub use psf::{PsfFit, fit_psf};
mod admom;

pub use admom::{AdmomResult, admom, admom_psf};

#[cfg(test)]
mod tests;
