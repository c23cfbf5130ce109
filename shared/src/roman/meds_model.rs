//! The Roman PSF as a MEDS PSF model ([`crate::meds::PsfSource::Model`]): for files without a
//! `psf` HDU (roman_imsim), each cutout's PSF is drawn from its `sca` column.
//!
//! Choices (documented limits):
//! * the PSF is that of the SCA centre: the field dependence within an SCA is not followed, so
//!   the process-wide optics cache (24 entries) holds every SCA of a band at once (a build
//!   costs ~0.15–0.3 s; one per SCA per worker);
//! * the band is given by the caller (the file does not say it);
//! * the PSF turns with the cutout's WCS ([`RomanPsf::with_wcs`]) and is drawn with the pixel
//!   through that same Jacobian on a `PSF_STAMP × PSF_STAMP` stamp centred on its centre pixel.

use super::RomanPsf;
use crate::error::{Error, Result};
use crate::meds::{CutoutInfo, PsfModelFn};
use crate::observation::PsfObs;
use crate::profile::KValue;
use crate::render::{Band, draw_fft};
use std::sync::Arc;

/// Side of the PSF stamp drawn for a cutout (pixels; odd, so the centre is a pixel centre;
/// the same 65 pixels as the simulation's Roman PSF stamps).
pub const PSF_STAMP: usize = 65;

/// The PSF image of one cutout (see the module docs).
///
/// # Errors
/// [`Error::InvalidInput`] when the cutout has no `sca` in 1..=18 or a singular Jacobian.
pub fn cutout_psf(band: Band, info: &CutoutInfo) -> Result<PsfObs> {
    let sca = match info.sca {
        Some(s) if (1..=18).contains(&s) => s as u8,
        other => {
            return Err(Error::InvalidInput(format!(
                "Roman PSF model: cutout {} has sca {:?}, need 1..=18",
                info.icut, other
            )));
        }
    };
    let psf = RomanPsf::centre(band, sca)?.with_wcs(&info.jacobian)?;
    let c = (PSF_STAMP as f64 - 1.0) / 2.0;
    let jac = info.jacobian.with_center(c, c);
    let image = draw_fft(&[&psf as &dyn KValue], PSF_STAMP, PSF_STAMP, &jac, true)?;
    Ok(PsfObs::new(image, 1.0, jac))
}

/// [`cutout_psf`] in `band` as a MEDS PSF model.
pub fn meds_psf_model(band: Band) -> Arc<PsfModelFn> {
    Arc::new(move |info: &CutoutInfo| cutout_psf(band, info))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::jacobian::Jacobian;

    fn info(sca: Option<i64>, jac: Jacobian) -> CutoutInfo {
        CutoutInfo {
            icut: 1,
            file_id: 1,
            start_row: 0,
            box_size: 32,
            orig_row: 100.0,
            orig_col: 200.0,
            orig_start_row: 84,
            orig_start_col: 184,
            cutout_row: 16.0,
            cutout_col: 16.0,
            jacobian: jac,
            psf_shape: None,
            psf_start_row: None,
            psf_center: None,
            psf_derivs: None,
            sca,
            dither: Some(1),
            flags: 0,
            obs_index: None,
        }
    }

    /// On the simple 0.11″ WCS the model's PSF image is the simulation's Roman PSF stamp
    /// (same optics, same drawing) to rounding; a cutout without an SCA is an error.
    #[test]
    fn simple_wcs_matches_the_simulation_stamp() {
        let jac = Jacobian::from_scale(10.0, 12.0, 0.11);
        let got = cutout_psf(Band::H158, &info(Some(1), jac)).unwrap();
        let want = RomanPsf::centre(Band::H158, 1)
            .unwrap()
            .psf_stamp(PSF_STAMP, 0.11)
            .unwrap();
        let peak = want.data().iter().cloned().fold(0.0, f64::max);
        let worst = got
            .image
            .data()
            .iter()
            .zip(want.data())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-12 * peak.max(1.0), "worst {worst}, peak {peak}");
        assert!(cutout_psf(Band::H158, &info(None, jac)).is_err());
        assert!(cutout_psf(Band::H158, &info(Some(19), jac)).is_err());
    }
}
