//! Sky backgrounds of one Roman exposure: zodiacal light from GalSim's table (× the stray-light
//! factor) and the thermal background.
//!
//! * Zodiacal light: `shared/data/roman/roman_sky_backgrounds.txt`, a verbatim copy of GalSim
//!   2.8.5's `share/roman/roman_sky_backgrounds.txt` (Chris Hirata's Roman exposure-time
//!   calculator; units e-/s/arcsec², quantum efficiency included). 1932 rows: 46 ecliptic
//!   longitudes relative to the Sun (0–180° in 4° steps, the outer index) × 42 latitudes uniform
//!   in sin β from 0 to 1 (the inner index); −10 marks "too close to the Sun". The lookup is
//!   `galsim.roman.getSkyLevel`'s: bilinear in (x = 41 sin|β|, y = |λ_rel| / 4°), an error when
//!   the interpolated value exceeds the table maximum (a −10 corner counts as 1e6). At β = 90°
//!   or λ_rel = 180° GalSim would index past the table; we clamp to the last cell instead.
//! * Default position when none is given (GalSim's `world_pos=None`): β = 30°, λ_rel = 90°
//!   ([`EclipticPosition::GALSIM_DEFAULT`]).
//! * Stray light: `galsim.roman.stray_light_fraction` = 0.1; pipelines multiply the zodiacal
//!   level by 1.1 (roman_imsim `sca.py` and the older `detector.py::add_background`).
//! * Thermal: `galsim.roman.thermal_backgrounds` (GalSim ≥ PR #1017, from the Roman WFI
//!   technical page, Oct 2023), e-/pix/s: Y106 0, J129 0, H158 0.04, F184 0.17.
//!
//! See docs `roman-galsim.md` section 3 for the table and the computed default-position values.

use crate::error::{Error, Result};
use crate::render::Band;
use std::sync::OnceLock;

const TABLE: &str = include_str!("../../../data/roman/roman_sky_backgrounds.txt");
const N_LAT: usize = 42;
const N_LON: usize = 46;

/// `galsim.roman.stray_light_fraction`: the sky is multiplied by `1 + 0.1`.
pub const STRAY_LIGHT_FRACTION: f64 = 0.1;

/// Obliquity of the ecliptic in degrees at epoch 2025, GalSim's (`coord.util.ecliptic_obliquity`,
/// the JPL 2010 polynomial), used by `getSkyLevel` when no date is given.
pub const ECLIPTIC_OBLIQUITY_2025_DEG: f64 = 23.436_026_896_558_16;

/// A sky position in ecliptic coordinates relative to the Sun, degrees.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EclipticPosition {
    /// Ecliptic latitude β, degrees (only |β| matters).
    pub latitude_deg: f64,
    /// Ecliptic longitude relative to the Sun, degrees (only |λ_rel| wrapped to ±180° matters).
    pub longitude_deg: f64,
}

impl EclipticPosition {
    /// GalSim's default (`getSkyLevel(world_pos=None)`): β = 30°, λ_rel = 90°.
    pub const GALSIM_DEFAULT: EclipticPosition = EclipticPosition {
        latitude_deg: 30.0,
        longitude_deg: 90.0,
    };

    /// The ecliptic position of (RA, Dec) in degrees as `getSkyLevel(world_pos, date=None)`
    /// computes it: a rotation by the epoch-2025 obliquity (no precession), the Sun at λ = 0.
    pub fn from_equatorial(ra_deg: f64, dec_deg: f64) -> Self {
        let (sd, cd) = dec_deg.to_radians().sin_cos();
        let (sa, ca) = ra_deg.to_radians().sin_cos();
        let (x, y, z) = (cd * ca, cd * sa, sd);
        let (se, ce) = ECLIPTIC_OBLIQUITY_2025_DEG.to_radians().sin_cos();
        let ye = ce * y + se * z;
        let ze = -se * y + ce * z;
        EclipticPosition {
            latitude_deg: ze.clamp(-1.0, 1.0).asin().to_degrees(),
            longitude_deg: ye.atan2(x).to_degrees(),
        }
    }
}

impl Default for EclipticPosition {
    fn default() -> Self {
        Self::GALSIM_DEFAULT
    }
}

fn column_name(band: Band) -> &'static str {
    match band {
        Band::Y106 => "Y106",
        Band::J129 => "J129",
        Band::H158 => "H158",
        Band::F184 => "F184",
    }
}

/// The four bands' columns, each `N_LON × N_LAT` values in file order (row = ilon·42 + ilat).
fn parse_table() -> std::result::Result<[Vec<f64>; 4], String> {
    let mut lines = TABLE.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines
        .next()
        .ok_or("roman_sky_backgrounds: empty table")?
        .trim_start_matches('#')
        .split_whitespace()
        .collect();
    let bands = [Band::Y106, Band::J129, Band::H158, Band::F184];
    let mut cols = [0usize; 4];
    for (i, b) in bands.iter().enumerate() {
        cols[i] = header
            .iter()
            .position(|h| *h == column_name(*b))
            .ok_or_else(|| format!("roman_sky_backgrounds: no column {}", column_name(*b)))?;
    }
    let mut out: [Vec<f64>; 4] = Default::default();
    for (row, l) in lines.enumerate() {
        let f: Vec<&str> = l.split_whitespace().collect();
        for (i, &c) in cols.iter().enumerate() {
            let v = f
                .get(c)
                .and_then(|s| s.parse::<f64>().ok())
                .ok_or_else(|| format!("roman_sky_backgrounds: row {} column {c}", row + 2))?;
            out[i].push(v);
        }
    }
    if out[0].len() != N_LAT * N_LON {
        return Err(format!(
            "roman_sky_backgrounds: {} rows, expected {}",
            out[0].len(),
            N_LAT * N_LON
        ));
    }
    Ok(out)
}

fn table(band: Band) -> &'static [f64] {
    static CACHE: OnceLock<[Vec<f64>; 4]> = OnceLock::new();
    // The table is compiled in and checked by the tests: a parse failure is a build defect.
    let all = CACHE.get_or_init(|| parse_table().expect("embedded roman_sky_backgrounds table"));
    match band {
        Band::Y106 => &all[0],
        Band::J129 => &all[1],
        Band::H158 => &all[2],
        Band::F184 => &all[3],
    }
}

/// Zodiacal light (no stray light, no thermal) in e-/s/arcsec² for `band` at `pos`, interpolated
/// in GalSim's table exactly as `galsim.roman.getSkyLevel` does (divided by its exposure time).
///
/// # Errors
/// [`Error::InvalidInput`] for a non-finite position or one too close to the Sun (GalSim raises
/// "world_pos is too close to sun").
pub fn zodiacal_rate_at(band: Band, pos: EclipticPosition) -> Result<f64> {
    if !pos.latitude_deg.is_finite() || !pos.longitude_deg.is_finite() {
        return Err(Error::InvalidInput(format!(
            "sky position ({}, {}) is not finite",
            pos.latitude_deg, pos.longitude_deg
        )));
    }
    let t = table(band);
    let max_sky = t.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let at = |ilat: usize, ilon: usize| {
        let v = t[ilon * N_LAT + ilat];
        if v < 0.0 { 1e6 } else { v }
    };
    // wrap the longitude to [-180, 180) and use its absolute value
    let lon = (pos.longitude_deg + 180.0).rem_euclid(360.0) - 180.0;
    let xlat = pos.latitude_deg.to_radians().sin().abs() * (N_LAT - 1) as f64;
    let xlon = lon.abs() / 4.0;
    let ilat = (xlat.floor() as usize).min(N_LAT - 2);
    let ilon = (xlon.floor() as usize).min(N_LON - 2);
    let (fl, fo) = (xlat - ilat as f64, xlon - ilon as f64);
    let v = at(ilat, ilon) * (1.0 - fl) * (1.0 - fo)
        + at(ilat, ilon + 1) * (1.0 - fl) * fo
        + at(ilat + 1, ilon) * fl * (1.0 - fo)
        + at(ilat + 1, ilon + 1) * fl * fo;
    if v > max_sky {
        return Err(Error::InvalidInput(format!(
            "sky position (β = {}°, λ_rel = {}°) is too close to the Sun for Roman to observe",
            pos.latitude_deg, pos.longitude_deg
        )));
    }
    Ok(v)
}

/// Zodiacal light in e-/s/arcsec² at GalSim's default position (β = 30°, λ_rel = 90°), no
/// stray light.
pub fn zodiacal_rate(band: Band) -> f64 {
    // The default position is far from the Sun: the lookup cannot fail.
    zodiacal_rate_at(band, EclipticPosition::GALSIM_DEFAULT).unwrap_or(f64::NAN)
}

/// Sky background (zodiacal × (1 + [`STRAY_LIGHT_FRACTION`]), no thermal) in e-/arcsec² per
/// second for `band` at GalSim's default position (β = 30°, λ_rel = 90°).
pub fn sky_rate(band: Band) -> f64 {
    zodiacal_rate(band) * (1.0 + STRAY_LIGHT_FRACTION)
}

/// Sky background (zodiacal × (1 + stray-light fraction), no thermal) in e-/arcsec²/s for `band`
/// at `pos`.
///
/// # Errors
/// As [`zodiacal_rate_at`].
pub fn sky_rate_at(band: Band, pos: EclipticPosition) -> Result<f64> {
    Ok(zodiacal_rate_at(band, pos)? * (1.0 + STRAY_LIGHT_FRACTION))
}

/// Thermal background in e-/pixel/s for `band` (`galsim.roman.thermal_backgrounds`, GalSim ≥
/// PR #1017, from the Roman WFI technical page, Oct 2023).
pub fn thermal_rate(band: Band) -> f64 {
    match band {
        Band::Y106 => 0.0,
        Band::J129 => 0.0,
        Band::H158 => 0.04,
        Band::F184 => 0.17,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_parses_with_the_documented_layout() {
        let rows: Vec<Vec<f64>> = TABLE
            .lines()
            .skip(1)
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.split_whitespace().map(|s| s.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows.len(), 1932);
        // latitude is the inner index (uniform in sin β), longitude the outer (4° steps)
        assert_eq!(rows[1][0], 1.3976);
        assert_eq!(rows[41][0], 90.0);
        assert_eq!(rows[42][1], 4.0);
        assert_eq!(rows[1931][1], 180.0);
        for b in [Band::Y106, Band::J129, Band::H158, Band::F184] {
            assert_eq!(table(b).len(), 1932);
        }
    }

    /// roman-galsim.md section 3, "Default-position sky (computed, current table)": e-/s/arcsec²
    /// without stray light. The same numbers come out of GalSim 2.8.5's `getSkyLevel(bp,
    /// exptime=1)` (48.699825, 49.558425, 48.662775, 27.6888).
    #[test]
    fn default_position_matches_the_documented_table() {
        for (b, doc) in [
            (Band::Y106, 48.700),
            (Band::J129, 49.558),
            (Band::H158, 48.663),
            (Band::F184, 27.689),
        ] {
            let z = zodiacal_rate(b);
            assert!((z - doc).abs() < 6e-4, "{b:?}: {z} vs {doc}");
            assert!((sky_rate(b) - 1.1 * z).abs() < 1e-12);
            // per exposure (139.8 s) and per 0.0121 arcsec² pixel, the doc's other columns
            let per_exp = z * 139.8;
            let doc_exp = match b {
                Band::Y106 => 6808.2,
                Band::J129 => 6928.3,
                Band::H158 => 6803.1,
                Band::F184 => 3870.9,
            };
            assert!((per_exp - doc_exp).abs() < 0.1, "{b:?}: {per_exp}");
        }
    }

    /// The roman_imsim CVZ field (RA 61.24°, Dec −48.42°): ecliptic (36.501°, −66.594°) and
    /// H158 40.821 e-/s/arcsec² (section 3), values GalSim 2.8.5 gives for the same call.
    #[test]
    fn equatorial_position_and_sky_match_galsim() {
        let p = EclipticPosition::from_equatorial(61.24, -48.42);
        assert!((p.longitude_deg - 36.501_101_554_806).abs() < 1e-9, "{p:?}");
        assert!((p.latitude_deg + 66.594_445_909_122).abs() < 1e-9, "{p:?}");
        let h = zodiacal_rate_at(Band::H158, p).unwrap();
        assert!((h - 40.821_238_720_237).abs() < 1e-9, "{h}");
        let f = zodiacal_rate_at(Band::F184, p).unwrap();
        assert!((f - 23.280_048_735_198).abs() < 1e-9, "{f}");
        // GalSim's other sample points (RA, Dec) → (λ, β)
        let q = EclipticPosition::from_equatorial(200.0, -5.0);
        assert!((q.longitude_deg + 159.646_456_469_362).abs() < 1e-9);
        assert!((q.latitude_deg - 3.184_217_841_336).abs() < 1e-9);
    }

    #[test]
    fn symmetric_edges_and_the_sun() {
        let d = zodiacal_rate(Band::J129);
        // only |β| and |λ_rel| matter
        for (lat, lon) in [(-30.0, 90.0), (30.0, -90.0), (30.0, 270.0)] {
            let p = EclipticPosition {
                latitude_deg: lat,
                longitude_deg: lon,
            };
            assert!((zodiacal_rate_at(Band::J129, p).unwrap() - d).abs() < 1e-12);
        }
        // the ecliptic pole and the anti-Sun direction stay inside the table
        for (lat, lon) in [(90.0, 90.0), (10.0, 180.0), (90.0, 180.0)] {
            let p = EclipticPosition {
                latitude_deg: lat,
                longitude_deg: lon,
            };
            let v = zodiacal_rate_at(Band::H158, p).unwrap();
            assert!(v.is_finite() && v > 0.0, "({lat}, {lon}): {v}");
        }
        // next to the Sun: an error, not a number
        let sun = EclipticPosition {
            latitude_deg: 0.0,
            longitude_deg: 2.0,
        };
        assert!(zodiacal_rate_at(Band::H158, sun).is_err());
        let nan = EclipticPosition {
            latitude_deg: f64::NAN,
            longitude_deg: 0.0,
        };
        assert!(zodiacal_rate_at(Band::H158, nan).is_err());
        assert_eq!(thermal_rate(Band::F184), 0.17);
    }
}
