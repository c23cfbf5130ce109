//! Surface-brightness profiles with analytic Fourier transforms.
//!
//! [`Profile`](crate::profile::Profile) holds the analytic profiles (Gaussian, exponential,
//! Sérsic/de Vaucouleurs, Moffat with or without truncation, point-source knots, pixel box),
//! their sums and transformations (shear, shift, flux, dilation, rotation, general linear maps);
//! [`Convolution`](crate::profile::Convolution) multiplies the k-values of any
//! [`KValue`](crate::profile::KValue) components. Conventions: positions (u, v) in arcsec, k in
//! rad/arcsec, `f̃(k) = ∫ f(x) e^{−i k·x} d²x`, surface brightness in flux per arcsec². maxk and
//! stepk follow GalSim's default GSParams (`maxk_threshold` 1e-3, `folding_threshold` 5e-3,
//! `stepk_minimum_hlr` 5).

use num_complex::Complex64;

mod analytic;
mod convolution;
mod moffat;
mod moffat_trunc;
mod sersic;
pub mod special;

pub use analytic::{EXP_HLR_PER_R0, FOLDING_THRESHOLD, MAXK_THRESHOLD, Profile, STEPK_MINIMUM_HLR};
pub(crate) use analytic::{sinc_half, singular_values};
pub use convolution::Convolution;

/// Anything that can be evaluated in Fourier space: galaxies, PSFs (analytic or image-based,
/// e.g. the Roman optical PSF), pixels. `ku`, `kv` are in radians per arcsec, conjugate to the
/// sky coordinates (u, v); the transform convention is `f̃(k) = ∫ f(x) e^{−i k·x} d²x`, so
/// `kvalue(0, 0) = flux`.
pub trait KValue: Send + Sync {
    /// Fourier transform at (ku, kv).
    fn kvalue(&self, ku: f64, kv: f64) -> Complex64;
    /// Total flux.
    fn flux(&self) -> f64;
    /// Largest |k| (rad/arcsec) where |f̃| exceeds 1e-3 of the flux (GalSim maxk_threshold).
    fn maxk(&self) -> f64;
    /// k-spacing (rad/arcsec) fine enough that the profile does not alias (GalSim stepk).
    fn stepk(&self) -> f64;
}

/// A PSF model. It is a [`KValue`]; the Roman optical PSF implements it too.
pub trait Psf: KValue {}

#[cfg(test)]
mod tests;
