//! The dithered, rotated Roman exposures that see each object of a region (issue 15,
//! deliverable 2; paper Sec. 3 and Fig. 2).
//!
//! # Model
//! Per region (HEALPix nside-512 pixel) and band, [`region_visits`] draws `visits` survey
//! visits, each a pointing of the focal-plane-array (FPA) centre and an FPA position angle,
//! from the stream `SfRng::for_key(seed, Purpose::Exposure, &[region, band])` — deterministic
//! in (seed, region, band), independent of the object streams. Two layouts:
//!
//! * [`Layout::Centred`] (default): each visit puts the region centre at a uniformly random
//!   point of the FPA's active area (so every visit covers most of the region, as the survey's
//!   tiling passes do): pointings are drawn uniformly in a 0.6° disk around the region centre
//!   until the centre lands on an SCA. An object away from the region centre can fall into a
//!   chip gap or off the FPA, so the mean number of epochs per object is below `visits` (each
//!   visit covers ~3/4 of the region): 5.9 for the default 8 visits (measured:
//!   `tests::centred_layout_mean_epochs`), GalSim's "6 on average" for the reference survey.
//! * [`Layout::Random`]: pointings uniform in a disk of `pointing_radius_deg` around the region
//!   centre. When the disk is wider than the FPA plus the region (≥ 0.6°) every object's epoch
//!   count is Binomial(visits, p) with `p = active area / (π R²)` exactly (tangent-plane
//!   approximation), [`ExposureSpec::expected_mean_epochs`]; regions differ more (a region
//!   smaller than an SCA is covered by a visit nearly all or not at all).
//!
//! The position angle is uniform in [0°, 360°) per visit, or fixed (`pa_deg`). Sun-angle
//! constraints on the pointing (GalSim's `allowedPos`) are not applied.
//!
//! For an object, [`object_epochs`] finds, per visit, the SCA whose active area (GalSim pixel
//! centres 1..=4088, `findSCA` bounds) holds it, through each SCA's TAN-SIP WCS at that visit
//! ([`wcs`]; `galsim.roman.getWCS(PA_is_FPA=True)` reimplemented and checked against it): its
//! pixel position, sub-pixel offset and local WCS Jacobian. An object in a chip gap or off the
//! FPA in every visit has zero epochs (an empty list, not an error).
//!
//! # Jacobian
//! With `distortion = true` (default) the Jacobian is GalSim's `wcs.local(image_pos)` at the
//! object (det = local pixel area including the distortion; the SCA-to-SCA differences of the
//! linear terms dominate, see [`wcs`]). With `distortion = false` it is the nominal 0.11″ pixel
//! times the rotation (with the WCS's parity) nearest to it ([`wcs::nominal`]); positions still
//! come from the full WCS, so the same object lands on the same pixels in both modes. Note the
//! sign: the Roman WCS maps pixels to (u West, v North) with det < 0 (the sky is seen mirrored
//! relative to the SCA axes), as GalSim's.
//!
//! # PSF and its quantisation
//! [`epoch_psf`] is the Roman PSF (band, SCA, field position) rotated into the sky through the
//! epoch's Jacobian ([`RomanPsf::with_wcs`], GalSim `getPSF(wcs=...)`): the spider pattern turns
//! with the position angle (Fig. 2). An optics build costs 0.15–0.3 s, so the optics are cached
//! per key ([`EPOCH_PSF_CACHE`]) and the field position of the PSF is quantised: `psf_grid = n`
//! splits each SCA into n×n cells and uses the PSF of the cell centre; `n = 1` (default) is the
//! SCA centre (2044, 2044), as `roman::meds_model` does, i.e. at most 18 builds per band. The
//! error this makes is the PSF's change across an SCA: between the centre and the cell centres of a 2×2 grid (about
//! 1000 pixels off-centre on each axis) the optical adaptive-moment size T changes by ≤ 0.7 %
//! and each ellipticity component by ≤ 0.008 (worst: SCA 9 in H158), against PSF ellipticities
//! of 0.04–0.07 (H158 and F184, SCAs 1, 9 and 18: `tests::psf_field_variation`, `#[ignore]`d).
//! The PSF an epoch is rendered with and the one metacal is given are the same key, so this is a
//! loss of realism (within-SCA PSF variation), not a mismatch between simulation and model.

pub mod wcs;

use crate::error::{Error, Result};
use crate::jacobian::Jacobian;
use crate::render::Band;
use crate::rng::{Purpose, SfRng};
use crate::roman::{N_PIX, N_SCA, OpticsKey, PIXEL_SCALE, RomanOptics, RomanPsf, SCA_CENTER};
use crate::sim::regions::{check_region, pixel_center};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::f64::consts::TAU;
use std::sync::{Arc, Mutex, OnceLock};
use wcs::{ScaWcs, deproject, on_active_area, project, sca_offset_deg, tables};

/// Default exposure time, s (galsim.roman.exptime).
pub const EXPTIME: f64 = 139.8;

/// How a region's visits are placed (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// The region centre on a random pixel of a random SCA in each visit.
    Centred,
    /// Pointings uniform in a disk of `pointing_radius_deg` around the region centre.
    Random,
}

/// The survey visits of a region: how many, where they point, how they are rotated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExposureSpec {
    /// Visits per band per region (1..=1000). Default 8: about 6 epochs per object on average
    /// with the centred layout.
    pub visits: u32,
    /// Placement of the pointings. Default `centred`.
    pub layout: Layout,
    /// Radius (degrees) of the disk the pointings are drawn in, `random` layout only, in
    /// (0, 5]. Default 0.6 (wider than the FPA plus a region, so the coverage is uniform).
    pub pointing_radius_deg: f64,
    /// Fixed FPA position angle in degrees east of north for every visit; absent: uniform in
    /// [0, 360) per visit (default).
    pub pa_deg: Option<f64>,
    /// Exposure time per visit, seconds (default 139.8, galsim.roman.exptime).
    pub exptime: f64,
    /// Local Jacobian from the full TAN-SIP WCS (true, default) or the nominal 0.11″ pixel
    /// rotated as the WCS (false).
    pub distortion: bool,
    /// PSF field-position grid per SCA side (1..=16): the PSF of the nearest cell centre; 1 =
    /// the SCA centre (default).
    pub psf_grid: u32,
}

impl Default for ExposureSpec {
    fn default() -> Self {
        Self {
            visits: 8,
            layout: Layout::Centred,
            pointing_radius_deg: 0.6,
            pa_deg: None,
            exptime: EXPTIME,
            distortion: true,
            psf_grid: 1,
        }
    }
}

fn cfg(field: &str, message: impl Into<String>) -> Error {
    Error::Config {
        field: format!("exposure.{field}"),
        message: message.into(),
    }
}

impl ExposureSpec {
    /// Checks every field; errors name it as `exposure.<field>`.
    ///
    /// # Errors
    /// [`Error::Config`] for the first invalid field.
    pub fn validate(&self) -> Result<()> {
        if !(1..=1000).contains(&self.visits) {
            return Err(cfg(
                "visits",
                format!("must be in 1..=1000, got {}", self.visits),
            ));
        }
        let r = self.pointing_radius_deg;
        if !(r.is_finite() && r > 0.0 && r <= 5.0) {
            return Err(cfg(
                "pointing_radius_deg",
                format!("must be in (0, 5] degrees, got {r}"),
            ));
        }
        if let Some(pa) = self.pa_deg
            && !pa.is_finite()
        {
            return Err(cfg("pa_deg", format!("must be finite, got {pa}")));
        }
        if !(self.exptime.is_finite() && self.exptime > 0.0) {
            return Err(cfg(
                "exptime",
                format!("must be a positive number of seconds, got {}", self.exptime),
            ));
        }
        if !(1..=16).contains(&self.psf_grid) {
            return Err(cfg(
                "psf_grid",
                format!("must be in 1..=16, got {}", self.psf_grid),
            ));
        }
        Ok(())
    }

    /// The expected mean number of epochs per object of the `random` layout,
    /// `visits · active area / (π R²)` (exact when R ≥ 0.6°, tangent-plane approximation);
    /// `None` for the centred layout (measured instead, see the module docs).
    ///
    /// # Errors
    /// As [`wcs::tables`].
    pub fn expected_mean_epochs(&self) -> Result<Option<f64>> {
        Ok(match self.layout {
            Layout::Centred => None,
            Layout::Random => {
                // pointings are uniform in the gnomonic plane: the flat disk's area
                let disk = std::f64::consts::PI * self.pointing_radius_deg.powi(2);
                Some(self.visits as f64 * wcs::active_area_deg2()? / disk)
            }
        })
    }
}

/// One survey visit: the FPA centre's pointing and the FPA position angle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Visit {
    /// Visit number within (region, band), 0-based (identify a visit by (band, id)).
    pub id: u32,
    /// Band.
    pub band: Band,
    /// Right ascension of the FPA centre, degrees.
    pub ra: f64,
    /// Declination of the FPA centre, degrees.
    pub dec: f64,
    /// FPA position angle, radians east of north (GalSim `PA_is_FPA=True`).
    pub pa: f64,
}

impl Visit {
    /// The TAN-SIP WCS of `sca` in this visit.
    ///
    /// # Errors
    /// As [`ScaWcs::new`]; [`Error::InvalidInput`] for a non-finite or out-of-range visit.
    pub fn sca_wcs(&self, sca: u8) -> Result<ScaWcs> {
        self.check()?;
        ScaWcs::new(sca, (self.ra.to_radians(), self.dec.to_radians()), self.pa)
    }

    fn check(&self) -> Result<()> {
        if !(self.ra.is_finite()
            && self.dec.is_finite()
            && self.dec.abs() <= 90.0
            && self.pa.is_finite())
        {
            return Err(Error::InvalidInput(format!(
                "visit {} ({:?}): pointing ({}, {}) deg, pa {} rad must be finite with |dec| ≤ 90",
                self.id, self.band, self.ra, self.dec, self.pa
            )));
        }
        Ok(())
    }
}

/// One exposure of one object.
#[derive(Clone, Debug, PartialEq)]
pub struct Epoch {
    /// The visit's id.
    pub visit: u32,
    /// Band.
    pub band: Band,
    /// SCA, 1..=18.
    pub sca: u8,
    /// GalSim pixel coordinates on the SCA (x = column, y = row, 1-based), as OpticsKey uses.
    pub sca_pos: [f64; 2],
    /// Sub-pixel offset of the object from the nearest pixel centre, (row, col), in
    /// [-0.5, 0.5).
    pub offset: [f64; 2],
    /// Local pixel → (v, u) arcsec at the object, reference pixel (0, 0): the caller re-centres
    /// it with `with_center`.
    pub jacobian: Jacobian,
    /// FPA position angle of the visit, radians.
    pub pa: f64,
    /// The PSF's key: band, SCA and the quantised field position (`ExposureSpec::psf_grid`).
    pub psf_key: OpticsKey,
}

/// Attempts at drawing a pointing that puts the region centre on an SCA, per centred visit
/// (each succeeds with probability ≈ 0.24, so 64 all fail with probability 3e-8).
const CENTRED_TRIES: usize = 64;

/// Radius (degrees) of the disk the centred layout draws candidate pointings in: the FPA's
/// active area lies within 0.52° of its centre.
const CENTRED_RADIUS_DEG: f64 = 0.6;

/// The SCA and GalSim pixel position of sky position (ra, dec) radians in a visit pointing at
/// `pointing` (radians) with FPA position angle `pa`, if it is on an SCA's active area.
fn locate(pointing: (f64, f64), pa: f64, ra: f64, dec: f64) -> Result<Option<(ScaWcs, f64, f64)>> {
    let t = tables()?;
    let Some((u, v)) = project(pointing, ra, dec) else {
        return Ok(None);
    };
    let (u, v) = (u.to_degrees(), v.to_degrees());
    for sca in 1..=N_SCA {
        let (su, sv) = sca_offset_deg(t, sca as usize, pa);
        if (u - su).abs() > SCA_WINDOW_DEG || (v - sv).abs() > SCA_WINDOW_DEG {
            continue;
        }
        let w = ScaWcs::new(sca, pointing, pa)?;
        if let Some((x, y)) = w.to_image(ra, dec)
            && on_active_area(x, y)
        {
            return Ok(Some((w, x, y))); // SCAs do not overlap
        }
    }
    Ok(None)
}

/// The visits of `region` in `band` (see the module docs), deterministic in
/// (spec, band, seed, region).
///
/// # Errors
/// [`Error::Config`] for an invalid spec, [`Error::InvalidInput`] for a region that is not an
/// nside-512 pixel.
pub fn region_visits(
    spec: &ExposureSpec,
    band: Band,
    seed: u64,
    region: u64,
) -> Result<Vec<Visit>> {
    spec.validate()?;
    check_region(region)?;
    let (lon, lat) = pixel_center(region);
    let centre = (lon.to_radians(), lat.to_radians());
    let mut rng = SfRng::for_key(seed, Purpose::Exposure, &[region, band as u64]);
    let mut out = Vec::with_capacity(spec.visits as usize);
    for id in 0..spec.visits {
        let pa_of = |u: f64| spec.pa_deg.map_or(u * TAU, f64::to_radians);
        let mut pa = pa_of(rng.uniform());
        let (ra, dec) = match spec.layout {
            Layout::Random => {
                let (d1, d2) = (rng.uniform(), rng.uniform());
                let r = spec.pointing_radius_deg.to_radians() * d1.sqrt();
                let phi = TAU * d2;
                deproject(centre, r * phi.cos(), r * phi.sin())
            }
            Layout::Centred => {
                // Pointings uniform in a 0.6° disk, kept when the region centre lands on an
                // SCA: the landing point is then uniform over the active area. With a random
                // PA each attempt redraws it too (near a pole the FPA turns with the pointing).
                let mut found = None;
                for attempt in 0..CENTRED_TRIES {
                    if attempt > 0 {
                        pa = pa_of(rng.uniform());
                    }
                    let (d1, d2) = (rng.uniform(), rng.uniform());
                    let r = CENTRED_RADIUS_DEG.to_radians() * d1.sqrt();
                    let phi = TAU * d2;
                    let p = deproject(centre, r * phi.cos(), r * phi.sin());
                    if locate(p, pa, centre.0, centre.1)?.is_some() {
                        found = Some(p);
                        break;
                    }
                }
                // fall back to the FPA centre on the region: the region is then partly seen
                found.unwrap_or(centre)
            }
        };
        out.push(Visit {
            id,
            band,
            // in [0, 360): rem_euclid of a tiny negative angle rounds to 360
            ra: Some(ra.to_degrees().rem_euclid(360.0))
                .filter(|r| *r < 360.0)
                .unwrap_or(0.0),
            dec: dec.to_degrees(),
            pa,
        });
    }
    Ok(out)
}

/// The field position of the PSF for an object at GalSim pixel `(x, y)`: the centre of its cell
/// of an `n × n` grid over the SCA, or the SCA centre when `n = 1`.
pub fn quantised_psf_pos(x: f64, y: f64, n: u32) -> [f64; 2] {
    if n <= 1 {
        return [SCA_CENTER, SCA_CENTER];
    }
    let cell = N_PIX as f64 / n as f64;
    let q = |p: f64| {
        let i = ((p - 0.5) / cell).floor().clamp(0.0, (n - 1) as f64);
        0.5 + (i + 0.5) * cell
    };
    [q(x), q(y)]
}

/// Sub-pixel offset of `p` from its nearest pixel centre (integers in GalSim's convention),
/// in [-0.5, 0.5).
#[inline]
fn subpixel(p: f64) -> f64 {
    p - (p + 0.5).floor()
}

/// Half-width (degrees) of the window around an SCA centre in which the full WCS is evaluated:
/// an SCA is 0.1249° across, and its centre's offset is known to within the field distortion.
const SCA_WINDOW_DEG: f64 = 0.1;

/// The epochs in which an object at (ra, dec) degrees is seen (empty if it falls off every
/// SCA), in the order of `visits`.
///
/// # Errors
/// [`Error::Config`] for an invalid spec, [`Error::InvalidInput`] for a non-finite position or
/// |dec| > 90, or an invalid visit.
pub fn object_epochs(
    spec: &ExposureSpec,
    visits: &[Visit],
    ra: f64,
    dec: f64,
) -> Result<Vec<Epoch>> {
    spec.validate()?;
    if !(ra.is_finite() && dec.is_finite() && dec.abs() <= 90.0) {
        return Err(Error::InvalidInput(format!(
            "object position ({ra}, {dec}) deg must be finite with |dec| ≤ 90"
        )));
    }
    let (ra_r, dec_r) = (ra.to_radians(), dec.to_radians());
    let mut out = Vec::new();
    for visit in visits {
        visit.check()?;
        let pointing = (visit.ra.to_radians(), visit.dec.to_radians());
        let Some((w, x, y)) = locate(pointing, visit.pa, ra_r, dec_r)? else {
            continue;
        };
        let local = w.local(x, y);
        let jacobian = if spec.distortion {
            local
        } else {
            wcs::nominal(&local, PIXEL_SCALE)
        };
        out.push(Epoch {
            visit: visit.id,
            band: visit.band,
            sca: w.sca,
            sca_pos: [x, y],
            offset: [subpixel(y), subpixel(x)],
            jacobian,
            pa: visit.pa,
            psf_key: OpticsKey {
                band: visit.band,
                sca: w.sca,
                sca_pos: quantised_psf_pos(x, y, spec.psf_grid),
            },
        });
    }
    Ok(out)
}

/// Optics tables kept by [`epoch_psf`] (8.4 MB each): 4 bands × 18 SCAs at `psf_grid = 1` plus
/// margin. A region needs 30–45 (band, SCA) keys over three bands (measured,
/// `tests::a_region_needs_a_bounded_number_of_psf_builds`), more than `roman::optics_cached`
/// keeps (24): a worker rendering object by object across bands would rebuild optics
/// (0.15–0.3 s each) for most epochs there. With `psf_grid = n > 1` a region needs up to n²
/// times more keys.
pub const EPOCH_PSF_CACHE: usize = 80;

type OpticsSlot = Arc<OnceLock<std::result::Result<Arc<RomanOptics>, Error>>>;

/// The optics of `key`, built at most once while among the [`EPOCH_PSF_CACHE`] most recently
/// used (thread-safe; concurrent callers of one key wait for the single build).
fn epoch_optics(key: &OpticsKey) -> Result<Arc<RomanOptics>> {
    type Cache = (HashMap<(u8, u8, u64, u64), (OpticsSlot, u64)>, u64);
    static CACHE: OnceLock<Mutex<Cache>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new((HashMap::new(), 0)));
    let k = (
        key.band as u8,
        key.sca,
        key.sca_pos[0].to_bits(),
        key.sca_pos[1].to_bits(),
    );
    let slot: OpticsSlot = {
        let mut c = cache.lock().unwrap_or_else(|p| p.into_inner());
        c.1 += 1;
        let now = c.1;
        if let Some((slot, t)) = c.0.get_mut(&k) {
            *t = now;
            slot.clone()
        } else {
            if c.0.len() >= EPOCH_PSF_CACHE
                && let Some(old) = c.0.iter().min_by_key(|(_, (_, t))| *t).map(|(k, _)| *k)
            {
                c.0.remove(&old);
            }
            let slot: OpticsSlot = Arc::new(OnceLock::new());
            c.0.insert(k, (slot.clone(), now));
            slot
        }
    };
    slot.get_or_init(|| RomanOptics::build(key).map(Arc::new))
        .clone()
}

/// The Roman PSF of an epoch: band, SCA and (quantised) position, rotated with the exposure
/// through its Jacobian. The optics come from this module's cache ([`EPOCH_PSF_CACHE`]).
///
/// # Errors
/// As [`RomanOptics::build`] and [`RomanPsf::with_wcs`].
pub fn epoch_psf(epoch: &Epoch) -> Result<RomanPsf> {
    let optics = epoch_optics(&epoch.psf_key)?;
    RomanPsf::from_optics(optics, epoch.psf_key).with_wcs(&epoch.jacobian)
}

#[cfg(test)]
mod tests;
