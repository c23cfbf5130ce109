//! Roman photometry: AB magnitudes to electrons.
//!
//! Constants (all from `docs/roman-galsim.md`, which summarises `galsim.roman` at GalSim HEAD
//! `ee177aa5`, i.e. after GalSim PR #1017, Oct 2023):
//! * collecting area 3.757e4 cm² (`galsim.roman.collecting_area`, "Cycle 7"; section 1);
//! * exposure time 139.8 s (`galsim.roman.exptime`; section 1; it was 140.25 s before PR #1017);
//! * gain 1.0 e-/ADU (section 1), so electrons = ADU;
//! * zero points (section 2 table, column "zp for 1 e-/s"): the AB magnitude giving 1 e-/s
//!   through the band. The document computed them by integrating the effective-area curves of
//!   `share/roman/Roman_effarea_20210614.txt` (effective area in m², 5 nm grid) against a flat
//!   f_ν AB spectrum; it quotes the GalSim-convention AB zero point (mag 0 = 1 photon/cm²/s)
//!   and `zp_1e/s = zp_AB + 2.5 log10(37570)`, agreeing with GalSim's thinned tables to
//!   ±0.003 mag. We use the stated values, not our own integration (the effective-area file is
//!   not in this repository).
//!
//! So `electrons = exptime · 10^{−0.4 (mag − zp_1e/s)}`.
//!
//! The sky level of the paper's simple simulations (Table 3: 5714.36 e-/arcsec² per exposure,
//! 11428.72 for `doublesky`) is [`PAPER_SKY_LEVEL`]; at 0.11″ pixels that is 69.14 e-/pixel.

use serde::{Deserialize, Serialize};

/// Roman collecting area in cm² (galsim.roman.collecting_area).
pub const COLLECTING_AREA_CM2: f64 = 3.757e4;
/// Roman exposure time in s (galsim.roman.exptime, GalSim ≥ PR #1017).
pub const EXPTIME_S: f64 = 139.8;
/// Detector gain in e-/ADU (galsim.roman.gain).
pub const GAIN: f64 = 1.0;
/// Nominal Roman pixel scale in arcsec (galsim.roman.pixel_scale).
pub const PIXEL_SCALE_ARCSEC: f64 = 0.11;
/// Sky level of the paper's simple simulations, e-/arcsec² per exposure (Table 3).
pub const PAPER_SKY_LEVEL: f64 = 5714.36;

/// Roman WFI imaging bands used by the weak-lensing survey.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Band {
    /// Y106.
    Y106,
    /// J129.
    J129,
    /// H158.
    H158,
    /// F184.
    F184,
}

impl Band {
    /// AB magnitude that gives 1 e-/s through the band with the full collecting area
    /// (roman-galsim.md section 2, computed from Roman_effarea_20210614.txt).
    pub fn zero_point_1e_per_s(self) -> f64 {
        match self {
            Band::Y106 => 26.461,
            Band::J129 => 26.477,
            Band::H158 => 26.511,
            Band::F184 => 26.059,
        }
    }

    /// GalSim-convention AB zero point (mag 0 = 1 photon/cm²/s through the bandpass),
    /// roman-galsim.md section 2.
    pub fn zero_point_galsim(self) -> f64 {
        match self {
            Band::Y106 => 15.024,
            Band::J129 => 15.040,
            Band::H158 => 15.074,
            Band::F184 => 14.622,
        }
    }

    /// Effective wavelength in nm (roman-galsim.md section 2).
    pub fn effective_wavelength_nm(self) -> f64 {
        match self {
            Band::Y106 => 1059.5,
            Band::J129 => 1293.6,
            Band::H158 => 1579.1,
            Band::F184 => 1841.8,
        }
    }
}

/// Electrons collected in one 139.8 s exposure from a source of AB magnitude `mag_ab`.
pub fn mag_to_electrons(mag_ab: f64, band: Band) -> f64 {
    EXPTIME_S * 10f64.powf(-0.4 * (mag_ab - band.zero_point_1e_per_s()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_points_are_consistent() {
        // zp_1e/s = zp_GalSim + 2.5 log10(collecting area) to the quoted 1e-3 mag rounding.
        for b in [Band::Y106, Band::J129, Band::H158, Band::F184] {
            let d =
                b.zero_point_1e_per_s() - b.zero_point_galsim() - 2.5 * COLLECTING_AREA_CM2.log10();
            assert!(d.abs() < 1.5e-3, "{b:?}: {d}");
        }
    }

    #[test]
    fn electrons_at_zero_point_and_scaling() {
        // At mag = zp_1e/s, 1 e-/s for 139.8 s.
        assert!((mag_to_electrons(26.511, Band::H158) - 139.8).abs() < 1e-9);
        // 2.5 magnitudes brighter = 10× more electrons.
        let r = mag_to_electrons(20.0, Band::J129) / mag_to_electrons(22.5, Band::J129);
        assert!((r - 10.0).abs() < 1e-12);
        // The roman_imsim header value ZPTMAG = 2.5 log10(139.8 × 37570) = 16.801 (section 2):
        // a 16.801 + zp_GalSim magnitude source gives 1 e- per exposure.
        let zpt = 2.5 * (EXPTIME_S * COLLECTING_AREA_CM2).log10();
        assert!((zpt - 16.801).abs() < 5e-4);
        let e = mag_to_electrons(Band::H158.zero_point_galsim() + zpt, Band::H158);
        assert!((e - 1.0).abs() < 2e-3);
    }
}
