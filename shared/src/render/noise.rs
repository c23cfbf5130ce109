//! Pixel noise.

use crate::image::Image;
use crate::rng::SfRng;

/// Standard deviation of the sky noise per pixel, `sqrt(sky · area)`, for a sky level in
/// e-/arcsec² (per exposure) and a pixel area in arcsec² (Poisson sky in the Gaussian limit,
/// gain 1). The paper's 5714.36 e-/arcsec² at 0.11″ pixels gives `sqrt(69.14) = 8.315` e-.
pub fn sky_sigma_per_pixel(sky_level_e_per_arcsec2: f64, pixel_area_arcsec2: f64) -> f64 {
    (sky_level_e_per_arcsec2 * pixel_area_arcsec2)
        .max(0.0)
        .sqrt()
}

/// Adds independent Gaussian noise of standard deviation `sigma` to every pixel (row-major
/// order of draws).
pub fn add_gaussian_noise(img: &mut Image, sigma: f64, rng: &mut SfRng) {
    for v in img.data_mut() {
        *v += sigma * rng.normal();
    }
}

/// Adds the object's own Poisson noise: each pixel receives `Poisson(max(value, 0)) − max(value, 0)`
/// (zero-mean, variance `max(value, 0)` in electrons), row-major order of draws.
pub fn add_poisson_object_noise(img: &mut Image, rng: &mut SfRng) {
    for v in img.data_mut() {
        let lam = v.max(0.0);
        *v += rng.poisson(lam) - lam;
    }
}
