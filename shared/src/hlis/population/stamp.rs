//! The HLIS stamp rule, measured on the rendered profile.
//!
//! The profile (already sheared) ⊗ PSF ⊗ pixel is drawn by FFT ([`draw_fft`], GalSim's
//! `method='auto'`) on an odd stamp with the object on the centre of the central pixel, and the
//! flux of the centred odd `o × o` boxes is summed ring by ring. The smallest `o` holding
//! `flux_fraction` of the total flux (profile flux × PSF flux) gives the stamp side `o + 1`:
//!
//! **The side is even** — as roman_imsim's power-of-two stamps and MEDS box sizes (even boxes
//! also keep FFT sizes friendly) — and the `+ 1` is what makes the rule hold wherever the object
//! sits: an object within half a pixel of the even stamp's centre (any sub-pixel offset) still
//! has its whole `o × o` box inside the stamp.
//!
//! Drawing: the stamp is drawn `2m + 1` pixels wide to measure boxes up to `m`, so the FFT
//! period is at least `2m + 2` pixels and flux wrapping around the periodic grid can only come
//! from beyond 1.5 m of the centre; `m` starts at 63 (the minimum FFT size, 128, costs nothing
//! more) and doubles until the fraction is reached or the box would exceed `max`.

use crate::error::{Error, Result};
use crate::jacobian::Jacobian;
use crate::profile::{KValue, Profile};
use crate::render::draw_fft;

/// Smallest box (odd side) measured by the first drawing.
const FIRST_BOX: usize = 63;

/// Stamp side (pixels, **even**; see the module docs) that holds `flux_fraction` of the flux
/// of `profile` (already sheared, before the PSF) convolved with `psf` and the pixel of
/// `pixel_scale` arcsec, measured on the drawn profile; `None` when it would exceed `max`
/// (roman_imsim drops objects needing more than 256 pixels) — and also when the inputs are
/// invalid or the drawing fails; [`try_stamp_size`] tells those apart.
pub fn stamp_size(
    profile: &Profile,
    psf: &dyn KValue,
    pixel_scale: f64,
    flux_fraction: f64,
    max: usize,
) -> Option<usize> {
    try_stamp_size(profile, psf, pixel_scale, flux_fraction, max)
        .ok()
        .flatten()
}

/// [`stamp_size`] with errors: `Ok(None)` only when the stamp would exceed `max`.
///
/// # Errors
/// [`Error::InvalidInput`] for a non-positive pixel scale, a fraction outside (0, 1), `max`
/// below 2, a non-finite or non-positive total flux; rendering errors of [`draw_fft`].
pub fn try_stamp_size(
    profile: &Profile,
    psf: &dyn KValue,
    pixel_scale: f64,
    flux_fraction: f64,
    max: usize,
) -> Result<Option<usize>> {
    if !(pixel_scale.is_finite() && pixel_scale > 0.0) {
        return Err(Error::InvalidInput(format!(
            "stamp size: pixel scale {pixel_scale} must be > 0"
        )));
    }
    if !(flux_fraction > 0.0 && flux_fraction < 1.0) {
        return Err(Error::InvalidInput(format!(
            "stamp size: flux fraction {flux_fraction} must be in (0, 1)"
        )));
    }
    if max < 2 {
        return Err(Error::InvalidInput(format!(
            "stamp size: max {max} must be >= 2"
        )));
    }
    profile.validate()?;
    let total = profile.total_flux() * psf.flux();
    if !(total.is_finite() && total > 0.0) {
        return Err(Error::InvalidInput(format!(
            "stamp size: total flux {total} must be finite and > 0"
        )));
    }
    let target = flux_fraction * total;
    // Largest odd box whose even stamp (box + 1) fits in `max`.
    let largest = if max.is_multiple_of(2) {
        max - 1
    } else {
        max - 2
    };
    let mut m = FIRST_BOX.min(largest);
    loop {
        let side = 2 * m + 1;
        let c = (side - 1) as f64 / 2.0;
        let jac = Jacobian::from_scale(c, c, pixel_scale);
        let comps: [&dyn KValue; 2] = [profile, psf];
        let img = draw_fft(&comps, side, side, &jac, true)?;
        if !img.all_finite() {
            return Err(Error::Render("stamp size: non-finite pixels".into()));
        }
        let mid = (side - 1) / 2;
        // Ring sums: box of odd side o = 2r + 1 around the centre pixel.
        let mut sum = 0.0;
        for r in 0..=m / 2 {
            let lo = mid - r;
            let hi = mid + r;
            if r == 0 {
                sum += img.get(mid, mid);
            } else {
                for col in lo..=hi {
                    sum += img.get(lo, col) + img.get(hi, col);
                }
                for row in lo + 1..hi {
                    sum += img.get(row, lo) + img.get(row, hi);
                }
            }
            if sum >= target {
                let o = 2 * r + 1;
                return Ok(if o < max { Some(o + 1) } else { None });
            }
        }
        if m >= largest {
            return Ok(None);
        }
        m = (2 * m + 1).min(largest);
    }
}
