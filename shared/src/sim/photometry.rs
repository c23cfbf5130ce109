//! Roman bands and magnitudes → electrons for the simulation: the band and zero points are
//! those of [`crate::render::photometry`] (roman-galsim.md §1–2: GalSim's AB convention,
//! collecting area 37 570 cm², H158 zero point 26.511 for 1 e⁻/s); the simulation only adds
//! an explicit exposure time.

pub use crate::render::Band;

/// Roman collecting area in cm² (GalSim `roman.collecting_area`, "Cycle 7").
pub const COLLECTING_AREA_CM2: f64 = 37_570.0;

/// Electrons collected from an AB magnitude in `band` over `exptime` seconds.
pub fn mag_to_electrons(mag: f64, band: Band, exptime: f64) -> f64 {
    exptime * 10f64.powf(-0.4 * (mag - band.zero_point_1e_per_s()))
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
        // The tabulated zero points agree with zp_GalSim + 2.5 log10(area) to the quoted 1e-3 mag.
        assert!((mag_to_electrons(zpt, Band::H158, 139.8) - 1.0).abs() < 2e-3);
        // 5 mag fainter is 100× fewer electrons.
        let r =
            mag_to_electrons(20.0, Band::H158, 139.8) / mag_to_electrons(25.0, Band::H158, 139.8);
        assert!((r - 100.0).abs() < 1e-9);
    }
}
