//! Roman bands and magnitudes → electrons.
//!
//! STAND-IN: `shearfarm::render::mag_to_electrons(mag, Band::H158)` is being written in the
//! render module; until it lands the simulation uses this local copy of the same formula. The
//! lead should make `sim` use render's `Band` and function and delete this file (the values
//! below are the ones render must reproduce; `tests::h158_zero_point` pins them).
//!
//! Source: `roman-galsim.md` §1–2 (GalSim `galsim.roman`, `Roman_effarea_20210614.txt`):
//! GalSim's AB zero-point convention (mag 0 = 1 photon cm⁻² s⁻¹ through the bandpass, gain 1)
//! with the collecting area 37 570 cm², so
//! `electrons = 10^(−0.4 (mag − zp_band)) · 37570 · exptime`; for H158, zp = 15.074, i.e.
//! 26.511 for 1 e⁻/s, and a 139.8 s exposure gives the roman_imsim ZPTMAG 16.801.

use serde::{Deserialize, Serialize};

/// Roman collecting area in cm² (GalSim `roman.collecting_area`, "Cycle 7").
pub const COLLECTING_AREA_CM2: f64 = 37_570.0;

/// Roman WFI imaging bands.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Band {
    /// Z087.
    Z087,
    /// Y106.
    Y106,
    /// J129.
    J129,
    /// H158 (the paper's simple simulations).
    #[default]
    H158,
    /// F184.
    F184,
    /// W146 (wide).
    W146,
    /// K213.
    K213,
}

impl Band {
    /// GalSim-convention AB zero point (photons cm⁻² s⁻¹ at mag 0), `roman-galsim.md` §2 table
    /// (±0.003 mag versus GalSim's thinned tables).
    pub fn ab_zero_point(self) -> f64 {
        match self {
            Band::Z087 => 14.964,
            Band::Y106 => 15.024,
            Band::J129 => 15.040,
            Band::H158 => 15.074,
            Band::F184 => 14.622,
            Band::W146 => 16.270,
            Band::K213 => 14.579,
        }
    }
}

/// Electrons collected from an AB magnitude in `band` over `exptime` seconds.
pub fn mag_to_electrons(mag: f64, band: Band, exptime: f64) -> f64 {
    10f64.powf(-0.4 * (mag - band.ab_zero_point())) * COLLECTING_AREA_CM2 * exptime
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn h158_zero_point() {
        // 1 e-/s at the "zp for 1 e-/s" of the table, 26.511 (= 15.074 + 2.5 log10 37570).
        let one = mag_to_electrons(26.511, Band::H158, 1.0);
        assert!((one - 1.0).abs() < 1e-3, "{one}");
        // ZPTMAG of a 139.8 s exposure: 2.5 log10(139.8 × 37570) = 16.801 above zp → 1 e-.
        let zpt = 15.074 + 2.5 * (139.8f64 * 37570.0).log10();
        assert!((zpt - (15.074 + 16.801)).abs() < 1e-3);
        assert!((mag_to_electrons(zpt, Band::H158, 139.8) - 1.0).abs() < 1e-12);
        // 5 mag fainter is 100× fewer electrons.
        let r =
            mag_to_electrons(20.0, Band::H158, 139.8) / mag_to_electrons(25.0, Band::H158, 139.8);
        assert!((r - 100.0).abs() < 1e-9);
    }
}
