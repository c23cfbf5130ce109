//! Drawing profiles onto stamps: FFT with analytic k-values, point sampling, noise, photometry.
//!
//! * [`draw_fft`]: any convolution of
//!   [`KValue`](crate::profile::KValue) components, optionally with the pixel box (GalSim
//!   `method='fft'`/`'auto'`); [`draw_fft_profiles`]: the same
//!   for [`Profile`](crate::profile::Profile)s, with a fast path for Gaussians.
//! * [`draw_no_pixel`]: point sampling of a real-space-analytic
//!   profile (GalSim `method='no_pixel'`);
//!   [`draw_pixel_integrated`]: the same integrated over
//!   pixels.
//! * [`noise`]: sky and object noise;
//!   [`photometry`]: magnitudes to electrons.
//!
//! Pixel values are flux per pixel; the profile origin lands at the Jacobian's `(row0, col0)`.

mod fft;
pub mod noise;
pub mod photometry;
mod quadrature;
mod real;

pub use fft::{draw_fft, draw_fft_profiles, draw_fft_with, good_fft_size};
pub use noise::{add_gaussian_noise, add_poisson_object_noise, sky_sigma_per_pixel};
pub use photometry::{Band, mag_to_electrons};
pub use real::{draw_no_pixel, draw_pixel_integrated, draw_pixel_integrated_order};

#[cfg(test)]
mod tests;
