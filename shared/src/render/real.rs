//! Real-space drawing of profiles that are analytic in real space.

use super::quadrature::GaussLegendre;
use crate::error::{Error, Result};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::profile::Profile;

fn check(nrow: usize, ncol: usize, jac: &Jacobian) -> Result<()> {
    if nrow == 0 || ncol == 0 {
        return Err(Error::InvalidInput(format!("empty stamp {nrow}x{ncol}")));
    }
    let det = jac.det();
    if !(det.is_finite() && det != 0.0) {
        return Err(Error::InvalidInput(
            "singular or non-finite Jacobian".into(),
        ));
    }
    Ok(())
}

fn not_analytic() -> Error {
    Error::InvalidInput("profile has no real-space form (knots); draw it with draw_fft".into())
}

/// Point-sampled drawing (GalSim `method='no_pixel'`): the surface brightness at each pixel
/// centre times the pixel area |det J|, in flux per pixel. No pixel response is added.
///
/// # Errors
/// [`Error::InvalidInput`] for an empty stamp, a singular Jacobian or a profile without a
/// real-space form.
pub fn draw_no_pixel(profile: &Profile, nrow: usize, ncol: usize, jac: &Jacobian) -> Result<Image> {
    check(nrow, ncol, jac)?;
    let area = jac.area();
    let mut data = Vec::with_capacity(nrow * ncol);
    for r in 0..nrow {
        for c in 0..ncol {
            let (v, u) = jac.vu(r as f64, c as f64);
            data.push(profile.xvalue(u, v).ok_or_else(not_analytic)? * area);
        }
    }
    Image::from_vec(nrow, ncol, data)
}

/// Pixel-integrated drawing: the profile integrated over each (Jacobian-distorted) pixel with a
/// 10 × 10 Gauss–Legendre rule (see [`draw_pixel_integrated_order`]); the same as convolving
/// with the pixel box and point sampling. Accurate for profiles that are smooth on the pixel
/// scale (a Gaussian with σ ≥ 1 pixel to ~1e-12 of the peak); cusps (exponential, Sérsic) are
/// resolved less well in the pixel that holds them.
///
/// # Errors
/// As [`draw_no_pixel`].
pub fn draw_pixel_integrated(
    profile: &Profile,
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
) -> Result<Image> {
    draw_pixel_integrated_order(profile, nrow, ncol, jac, 10)
}

/// [`draw_pixel_integrated`] with an `order × order` Gauss–Legendre rule per pixel
/// (`order` is clamped to 1..=64).
///
/// # Errors
/// As [`draw_no_pixel`].
pub fn draw_pixel_integrated_order(
    profile: &Profile,
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    order: usize,
) -> Result<Image> {
    check(nrow, ncol, jac)?;
    let gl = GaussLegendre::new(order.clamp(1, 64));
    let area = jac.area();
    let mut data = Vec::with_capacity(nrow * ncol);
    for r in 0..nrow {
        for c in 0..ncol {
            let mut s = 0.0;
            for (a, wa) in gl.unit_interval() {
                for (b, wb) in gl.unit_interval() {
                    let (v, u) = jac.vu(r as f64 + a - 0.5, c as f64 + b - 0.5);
                    s += wa * wb * profile.xvalue(u, v).ok_or_else(not_analytic)?;
                }
            }
            data.push(s * area);
        }
    }
    Image::from_vec(nrow, ncol, data)
}
