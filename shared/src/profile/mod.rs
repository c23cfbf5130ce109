//! Surface-brightness profiles with analytic Fourier transforms.
//!
//! PLACEHOLDER (interface only, being implemented): the signatures below are the contract the
//! rest of the crate codes against.

use num_complex::Complex64;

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
