//! Regions: HEALPix nside = 512 nested pixels (cdshealpix), as the paper's MEDS partition.
//!
//! Angles at this API are in degrees (lon = RA, lat = Dec); cdshealpix works in radians.

use crate::error::{Error, Result};
use crate::rng::SfRng;
use cdshealpix::nested;

/// HEALPix depth of a region: nside = 2^9 = 512.
pub const DEPTH: u8 = 9;
/// HEALPix nside of a region.
pub const NSIDE: u64 = 1 << DEPTH;
/// Number of regions on the sphere, 12·nside².
pub const N_PIXELS: u64 = 12 * NSIDE * NSIDE;
/// Area of one region in deg² (4π sr / N_PIXELS): about 0.0131 deg².
pub const PIXEL_AREA_DEG2: f64 = 41_252.961_249_419_27 / N_PIXELS as f64;

/// Great-circle distance in degrees between two (lon, lat) positions in degrees (haversine).
pub fn angular_distance_deg(a: (f64, f64), b: (f64, f64)) -> f64 {
    let (l1, b1) = (a.0.to_radians(), a.1.to_radians());
    let (l2, b2) = (b.0.to_radians(), b.1.to_radians());
    let s_dlat = (0.5 * (b2 - b1)).sin();
    let s_dlon = (0.5 * (l2 - l1)).sin();
    let h = s_dlat * s_dlat + b1.cos() * b2.cos() * s_dlon * s_dlon;
    (2.0 * h.sqrt().min(1.0).asin()).to_degrees()
}

/// The region containing (lon, lat) in degrees.
pub fn pixel_of(lon_deg: f64, lat_deg: f64) -> u64 {
    nested::hash(
        DEPTH,
        lon_deg.to_radians().rem_euclid(std::f64::consts::TAU),
        lat_deg.to_radians(),
    )
}

/// Checks that `region` is an nside-512 nested pixel index (`< N_PIXELS`); a worker should call
/// this on a job's region before simulating it.
///
/// # Errors
/// [`Error::InvalidInput`] naming the region.
pub fn check_region(region: u64) -> Result<()> {
    if region < N_PIXELS {
        Ok(())
    } else {
        Err(Error::InvalidInput(format!(
            "region {region} is not an nside-512 HEALPix pixel (< {N_PIXELS})"
        )))
    }
}

/// The centre (lon, lat) of a region in degrees; (NaN, NaN) when `pixel ≥ N_PIXELS`.
pub fn pixel_center(pixel: u64) -> (f64, f64) {
    if pixel >= N_PIXELS {
        return (f64::NAN, f64::NAN);
    }
    let (l, b) = nested::center(DEPTH, pixel);
    (l.to_degrees(), b.to_degrees())
}

/// The `count` regions whose centres are nearest to the field centre (lon, lat) in degrees,
/// nearest first (ties broken by pixel index): a deterministic, roughly round patch.
///
/// Candidates are the pixels whose centres fall in a cone grown until it holds at least
/// `2·count + 16` of them, so the nearest `count` are certainly inside.
pub fn regions_near(lon_deg: f64, lat_deg: f64, count: usize) -> Vec<u64> {
    if count == 0 {
        return Vec::new();
    }
    let count = count.min(N_PIXELS as usize);
    let (lon, lat) = (
        lon_deg.to_radians().rem_euclid(std::f64::consts::TAU),
        lat_deg
            .to_radians()
            .clamp(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2),
    );
    let want = (2 * count + 16).min(N_PIXELS as usize);
    // Radius of a cap holding `want` pixels: area = 2π(1 − cos r) = want·Ω_pix.
    let omega = 4.0 * std::f64::consts::PI / N_PIXELS as f64;
    let mut r = (1.0 - want as f64 * omega / (2.0 * std::f64::consts::PI))
        .clamp(-1.0, 1.0)
        .acos()
        * 1.2;
    let cands: Vec<u64> = loop {
        let c: Vec<u64> = if r >= std::f64::consts::PI {
            (0..N_PIXELS).collect()
        } else {
            nested::cone_coverage_centers(DEPTH, lon, lat, r)
                .flat_iter()
                .collect()
        };
        if c.len() >= want || r >= std::f64::consts::PI {
            break c;
        }
        r = (r * 1.5).min(std::f64::consts::PI);
    };
    let mut with_d: Vec<(f64, u64)> = cands
        .into_iter()
        .map(|h| (angular_distance_deg((lon_deg, lat_deg), pixel_center(h)), h))
        .collect();
    with_d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    with_d.dedup_by_key(|x| x.1);
    with_d.into_iter().take(count).map(|(_, h)| h).collect()
}

/// A position (lon, lat in degrees) uniformly distributed over the area of `pixel`.
///
/// The HEALPix projection is equal-area and a pixel is a square in the projection plane, which
/// cdshealpix's `sph_coo(hash, dx, dy)` maps affinely from (dx, dy) ∈ [0, 1)²; so a uniform
/// (dx, dy) is uniform on the sphere inside the pixel, exactly, with no rejection loop (two
/// uniforms from `rng`, drawn in any case). (NaN, NaN) when `pixel ≥ N_PIXELS`, see
/// [`check_region`].
pub fn position_in_pixel(rng: &mut SfRng, pixel: u64) -> (f64, f64) {
    let dx = rng.uniform();
    let dy = rng.uniform();
    if pixel >= N_PIXELS {
        return (f64::NAN, f64::NAN);
    }
    let (l, b) = nested::sph_coo(DEPTH, pixel, dx, dy);
    (l.to_degrees(), b.to_degrees())
}

/// The (up to 8) neighbours of a pixel (test hook).
#[cfg(test)]
pub(crate) fn tests_neighbours(pixel: u64) -> Vec<u64> {
    nested::neighbours(DEPTH, pixel, false).values_vec()
}
