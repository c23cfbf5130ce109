//! The Roman Space Telescope optical PSF (galsim.roman's `getPSF`, achromatic).
//!
//! * constants of the telescope and focal plane ([`DIAMETER_M`], [`OBSCURATION`],
//!   [`PIXEL_SCALE`], ...);
//! * [`bandpass`]: the Y106, J129, H158, F184 effective-area curves (GalSim's
//!   `Roman_effarea_20210614.txt`), effective wavelengths, band edges and the sampling factor
//!   `Q = λ_min N_f / p` ([`sampling_factor`]);
//! * [`zernike`]: Noll Zernike polynomials and the Cycle-9 field tables (Z4–Z22 bilinear in
//!   the SCA position, as GalSim);
//! * [`pupil`]: the entrance-pupil masks of GalSim's share/roman, binned 4×4 as
//!   `getPSF(pupil_bin=4)` does;
//! * [`optics`]: the optical transfer function (OTF) by FFT at one wavelength;
//! * [`RomanPsf`]: a [`Psf`](crate::profile::Psf) whose k-values are the OTF (bicubic on a
//!   k-grid), rotated by a position angle or any local WCS Jacobian, built once per
//!   (band, SCA, position) in a process-wide bounded cache ([`optics_cached`]).
//!
//! Data files live in `shared/data/roman/` (provenance and licence in its README) and are
//! compiled into the library, so a worker needs no data directory.

pub mod bandpass;
pub mod optics;
mod psf;
pub mod pupil;
pub mod zernike;

pub mod meds_model;
pub use bandpass::{BandInfo, band_info, sampling_factor};
pub use optics::{OpticsKey, RomanOptics, optics_cached};
pub use psf::{RomanPsf, quintic_ft};

/// Telescope diameter in m (galsim.roman.diameter, GalSim ≥ 2.5).
pub const DIAMETER_M: f64 = 2.36;
/// Linear central obscuration (galsim.roman.obscuration).
pub const OBSCURATION: f64 = 0.32;
/// Nominal pixel scale, arcsec per pixel (galsim.roman.pixel_scale).
pub const PIXEL_SCALE: f64 = 0.11;
/// Detector pixel pitch in mm (galsim.roman.pixel_scale_mm; 10 µm).
pub const PIXEL_PITCH_MM: f64 = 0.01;
/// Focal ratio used by the paper's sampling factor (Sec. 2.1: N_f = 7.8).
pub const FOCAL_RATIO: f64 = 7.8;
/// Number of sensor chip assemblies.
pub const N_SCA: u8 = 18;
/// Active pixels per SCA side (galsim.roman.n_pix).
pub const N_PIX: usize = 4088;
/// The SCA centre in GalSim's 1-based pixel coordinates (`n_pix/2`), the default field point.
pub const SCA_CENTER: f64 = 2044.0;
/// Wavelength (nm) at which the Zernike tables give the aberrations in waves
/// (galsim.roman.roman_psfs.zemax_wavelength).
pub const ZEMAX_WAVELENGTH_NM: f64 = 1293.0;
/// Arcsec per radian.
pub const ARCSEC_PER_RAD: f64 = 180.0 * 3600.0 / std::f64::consts::PI;

#[cfg(test)]
mod tests;
