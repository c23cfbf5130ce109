//! The galaxy population of one region of the realistic Roman HLIS simulation (paper Sec. 3,
//! "Simulated Weak Lensing Sample"), built without the CANDELS-based catalog the paper drew from.
//!
//! # The model
//! Every number below is a field of [`PopulationSpec`]; its [`Default`] is the paper-like model.
//! "roman_imsim" means the paper-era pipeline as summarised in `docs/meds-psc-roman-imsim.md`
//! (C.4) and `docs/roman-galsim.md` (sections 1, 3, 8); "tuned" means chosen here so that the
//! sample statistics land on the paper's numbers (table below).
//!
//! 1. **Number and positions.** A Poisson number of candidates with mean
//!    `density_per_arcmin2 × region area` (area: [`PIXEL_AREA_DEG2`], 47.2 arcmin²), each at a
//!    position uniform over the region's HEALPix pixel ([`position_in_pixel`]; roman_imsim drew
//!    positions from Buzzard, i.e. with clustering, which isolated stamps do not see). Density:
//!    tuned.
//! 2. **H158 magnitude** from the number-count law `dN/dm ∝ 10^{count_slope · m}` on
//!    `[mag_bright, mag_faint)` (inverse CDF). Slope and limits: tuned (the slope is in the
//!    range of near-infrared counts at H ≈ 23–25, 0.2–0.3 dex per magnitude).
//! 3. **Colours**: `J129 − H158 ~ N(color_jh_mean, color_jh_sigma)`, `H158 − F184 ~
//!    N(color_hf_mean, color_hf_sigma)` with correlation `color_corr`. Tuned to the paper's
//!    mean magnitudes 23.3 / 23.1 / 23.0.
//! 4. **Size** (the catalog half-light radius, roman_imsim's `size`, shared by every component
//!    there): `log10 hlr ~ N(log10 hlr_ref + size_mag_slope·(H − size_mag_ref),
//!    size_log10_sigma)`, clipped to `[hlr_min, hlr_max]`. Tuned to the paper's mean input
//!    `T = 0.15 arcsec²`, which the paper defines as the T of the Gaussian with the catalog
//!    half-light radius in H158, `T = 2σ² = hlr²/ln 2` ([`GalaxyTruth::t_hlr`]). The disk and the
//!    knots have `hlr`; the bulge has `bulge_size_ratio · hlr` (1 in roman_imsim).
//! 5. **Components** (roman_imsim `gal_model = composite`): bulge fraction `b ~ U(0, 1)`, disk
//!    share of the rest `d ~ U(disk_share_min = 0.75, 1)`, so the disk (exponential) carries
//!    `(1 − b) d`, the star-forming knots `(1 − b)(1 − d)` (0–25 % of the non-bulge light), the
//!    bulge (de Vaucouleurs) `b`. Knots: `n_knots = 25` point sources drawn from a Gaussian of the
//!    disk's hlr (GalSim `RandomKnots`), from the galaxy's own `knot_seed`. roman_imsim truncated
//!    the Sérsic profiles at 10 hlr; the farm's Sérsic is untruncated (the de Vaucouleurs wings
//!    then hold 2–3 % of the flux beyond 10 hlr, which matters for the stamp size only).
//!    roman_imsim gave each component its own SED (E bulge, Scd disk, Im knots); here the
//!    component fractions are the same in every band (colours only through the total flux).
//! 6. **Intrinsic shape** (roman_imsim): distortion `e1, e2 ~ N(0, e_sigma = 0.27)` each,
//!    clipped to `±e_clip = 0.7`, converted to the reduced shear `g` ([`e_to_g`]), applied to the
//!    whole composite. The lensing shear is applied later, by the caller.
//! 7. **S/N estimate and pre-selection.** The paper's input catalog was pre-selected to
//!    S/N > 18 (and a size cut) for the Roman weak-lensing sample; we estimate, per band, the
//!    matched-filter S/N of the coadd of `n_exposures` exposures, treating the PSF-convolved
//!    galaxy as the elliptical Gaussian with the catalog hlr and intrinsic shape convolved with
//!    the Gaussian of the PSF's adaptive moments (`psf_t`) and the pixel (`p²/12`):
//!    `S/N₁ = F / sqrt(4π sqrt(det C) / p² · v)` per exposure, `v = sky + dark·exptime +
//!    read_noise²` e⁻ per pixel, `S/N = snr_efficiency · S/N₁ · sqrt(n_exposures)`; the
//!    multi-band S/N is the quadrature sum of the three. Objects with S/N (of `select_on`) below
//!    `snr_min` or with H158 resolution `R = T/(T + T_psf)` below `resolution_min` are dropped.
//!    APPROXIMATION: a Gaussian stand-in (the real profiles are cuspier; this is only the
//!    selection estimate, never used for rendering or stamps). `snr_efficiency` (tuned) is the
//!    ratio of the paper's *measured* S/N (ngmix Gaussian fits on psc coadds) to this ideal
//!    estimate: the paper quotes only measured medians, and nothing in this model computes
//!    the measurement's losses.
//!
//! Noise constants (from `docs/roman-galsim.md`, current GalSim): exposure 139.8 s, read noise
//! 8.5 e⁻, dark 0.015 e⁻/pix/s, 0.11″ pixels; sky per pixel and exposure = the default-position
//! zodiacal sky (J129 83.8, H158 82.3, F184 46.8 e⁻) × 1.1 (stray light) + thermal × 139.8 s
//! (0, 5.6, 23.8 e⁻). Exposures per band: the reference survey's "about six" per point, split
//! in the ratio of the paper's pointings per band (238 J129, 227 H158, 198 F184): 6.46, 6.16,
//! 5.38. PSF T: the adaptive-moment T of the farm's Roman PSF ([`crate::roman::RomanPsf`]) at
//! the centre of SCA 1 in each band (checked by a test).
//!
//! # Measured against the paper
//! [`population_stats`] computes the numbers; `PopulationStats::comparison_table` sets them
//! beside the paper's (Sec. 5.1, Fig. 6: mean magnitudes, median coadd S/N, mean input T;
//! 907,170 galaxies over 480 regions = 1890 per region). The test `default_model_matches_paper`
//! checks them within stated tolerances on seeded regions.
//!
//! # Stamps
//! [`stamp_size`] measures the flux held by a stamp on the rendered profile (PSF and pixel
//! included), so heavy-tailed bulges get the stamps they need; roman_imsim dropped objects
//! needing more than 256 pixels (about 5 % of the paper's sample).
//!
//! # Truth catalogs
//! [`write_truth_catalog`] / [`read_truth_catalog`]: a FITS binary table (layout in
//! [`catalog`](self::catalog) docs) that can replace the model; an example is committed under
//! `shared/data/hlis/`.
//!
//! [`PIXEL_AREA_DEG2`]: crate::sim::regions::PIXEL_AREA_DEG2
//! [`position_in_pixel`]: crate::sim::regions::position_in_pixel
//! [`e_to_g`]: crate::shape::e_to_g

mod catalog;
mod stamp;
mod stats;
#[cfg(test)]
mod tests;

pub use catalog::{TRUTH_EXTNAME, read_truth_catalog, write_truth_catalog};
pub use stamp::{stamp_size, try_stamp_size};
pub use stats::{Histogram, PAPER, PaperNumbers, PopulationStats, population_stats};

use crate::error::{Error, Result};
use crate::profile::Profile;
use crate::render::Band;
use crate::rng::{Purpose, SfRng};
use crate::shape::{e_to_g, shear_matrix};
use crate::sim::regions::{PIXEL_AREA_DEG2, check_region, position_in_pixel};
use serde::{Deserialize, Serialize};

/// The bands of the HLIS weak-lensing measurement, in the order of every per-band array here.
pub const HLIS_BANDS: [Band; 3] = [Band::J129, Band::H158, Band::F184];

/// Index of H158 in [`HLIS_BANDS`] (the band of the size and resolution definitions).
pub const IH158: usize = 1;

/// `<r²>/hlr²` of an exponential: `6 r0²` with `hlr = 1.678347 r0`.
const EXP_R2_PER_HLR2: f64 =
    6.0 / (crate::profile::EXP_HLR_PER_R0 * crate::profile::EXP_HLR_PER_R0);
/// Sérsic b₄ (GalSim; `profile::sersic` tests pin it).
const B4: f64 = 7.669_249_443_8;

/// `<r²>/hlr²` of an untruncated de Vaucouleurs profile: `Γ(16) / (Γ(8) b₄⁸)` ≈ 21.68.
fn dev_r2_per_hlr2() -> f64 {
    1_307_674_368_000.0 / 5040.0 / B4.powi(8)
}

/// Which S/N the pre-selection cuts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SnrSelect {
    /// The multi-band S/N (quadrature sum of the three bands).
    Multi,
    /// J129 alone.
    J129,
    /// H158 alone.
    H158,
    /// F184 alone.
    F184,
}

/// Every parameter of the population model; see the module docs for the model and the origin
/// of each default. Serialised (TOML/JSON) with unknown fields rejected and missing fields
/// defaulted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PopulationSpec {
    /// Candidates per arcmin² before the pre-selection (H158 in `[mag_bright, mag_faint)`).
    /// Tuned to ~1890 selected galaxies per region.
    pub density_per_arcmin2: f64,
    /// Bright limit of the H158 magnitude law (AB). Tuned.
    pub mag_bright: f64,
    /// Faint limit of the H158 magnitude law (AB); fainter than the S/N cut reaches. Tuned.
    pub mag_faint: f64,
    /// Slope `d log10 N / dm` of the H158 counts. Tuned.
    pub count_slope: f64,
    /// Mean J129 − H158 colour (AB). Tuned to the paper's mean magnitudes.
    pub color_jh_mean: f64,
    /// Scatter of J129 − H158. Tuned (plausible).
    pub color_jh_sigma: f64,
    /// Mean H158 − F184 colour (AB). Tuned to the paper's mean magnitudes.
    pub color_hf_mean: f64,
    /// Scatter of H158 − F184. Tuned (plausible).
    pub color_hf_sigma: f64,
    /// Correlation of the two colours. Assumed.
    pub color_corr: f64,
    /// Median catalog half-light radius (arcsec) at `size_mag_ref`. Tuned to mean T.
    pub hlr_ref: f64,
    /// H158 magnitude at which the median size is `hlr_ref`.
    pub size_mag_ref: f64,
    /// `d log10 hlr / d H158` (negative: fainter is smaller). Assumed.
    pub size_mag_slope: f64,
    /// Log-normal scatter of the size in dex. Assumed.
    pub size_log10_sigma: f64,
    /// Smallest half-light radius (arcsec); sizes are clipped to it.
    pub hlr_min: f64,
    /// Largest half-light radius (arcsec); sizes are clipped to it.
    pub hlr_max: f64,
    /// Bulge hlr over disk hlr (roman_imsim: 1, every component has the catalog size).
    pub bulge_size_ratio: f64,
    /// Lower end of the disk share of the non-bulge light, `d ~ U(disk_share_min, 1)`
    /// (roman_imsim: 0.75).
    pub disk_share_min: f64,
    /// Knots per galaxy (roman_imsim `knots: 25`).
    pub n_knots: u32,
    /// σ of each intrinsic distortion component (roman_imsim: 0.27).
    pub e_sigma: f64,
    /// Each distortion component is clipped to ±this (roman_imsim: 0.7).
    pub e_clip: f64,
    /// Exposure time in s (galsim.roman.exptime, current GalSim).
    pub exptime: f64,
    /// Pixel scale in arcsec (galsim.roman.pixel_scale).
    pub pixel_scale: f64,
    /// Sky background per pixel and exposure, e⁻, per band (zodiacal × 1.1 + thermal).
    pub sky_per_pixel: [f64; 3],
    /// Dark current, e⁻/pixel/s (galsim.roman.dark_current).
    pub dark_current: f64,
    /// Read noise, e⁻ per pixel and exposure (galsim.roman.read_noise).
    pub read_noise: f64,
    /// Mean number of exposures per band (reference survey ~6, split by the paper's pointings).
    pub n_exposures: [f64; 3],
    /// PSF size T = 2σ² (arcsec², adaptive moments, no pixel) per band: the Roman PSF at the
    /// centre of SCA 1.
    pub psf_t: [f64; 3],
    /// Measured-over-ideal S/N per band (tuned; see the module docs).
    pub snr_efficiency: [f64; 3],
    /// Multi-band S/N over the quadrature sum of the bands' (tuned: the paper's median
    /// multi-band S/N, 50, is below the quadrature sum of its single-band medians, 55.6).
    pub snr_multi_efficiency: f64,
    /// Pre-selection threshold: keep S/N ≥ this (the paper: S/N > 18).
    pub snr_min: f64,
    /// Which S/N the threshold applies to.
    pub select_on: SnrSelect,
    /// Pre-selection on the H158 resolution `R = T/(T + T_psf)` (Gaussian T of the catalog
    /// hlr); 0 disables it. The paper mentions a size cut without its value; 0.4 is the WFIRST
    /// exposure-time calculator's weak-lensing criterion as we recall it (not verified here).
    pub resolution_min: f64,
    /// Flux fraction a stamp should hold (for callers of [`stamp_size`]; the farm's simple
    /// sims use 99.5 %).
    pub stamp_flux_fraction: f64,
    /// Largest stamp side in pixels; objects needing more are dropped (roman_imsim: 256).
    pub stamp_max: usize,
}

impl Default for PopulationSpec {
    fn default() -> Self {
        Self {
            density_per_arcmin2: 91.0,
            mag_bright: 18.0,
            mag_faint: 26.5,
            count_slope: 0.21,
            color_jh_mean: 0.2,
            color_jh_sigma: 0.25,
            color_hf_mean: 0.1,
            color_hf_sigma: 0.2,
            color_corr: 0.5,
            hlr_ref: 0.235,
            size_mag_ref: 23.0,
            size_mag_slope: -0.1,
            size_log10_sigma: 0.2,
            hlr_min: 0.05,
            hlr_max: 3.0,
            bulge_size_ratio: 1.0,
            disk_share_min: 0.75,
            n_knots: 25,
            e_sigma: 0.27,
            e_clip: 0.7,
            exptime: 139.8,
            pixel_scale: 0.11,
            sky_per_pixel: [92.18, 96.12, 75.25],
            dark_current: 0.015,
            read_noise: 8.5,
            n_exposures: [6.46, 6.16, 5.38],
            psf_t: [0.003673, 0.005464, 0.006796],
            snr_efficiency: [0.475, 0.56, 0.54],
            snr_multi_efficiency: 0.9,
            snr_min: 18.0,
            select_on: SnrSelect::Multi,
            resolution_min: 0.4,
            stamp_flux_fraction: 0.995,
            stamp_max: 256,
        }
    }
}

fn cfg(field: &str, message: impl Into<String>) -> Error {
    Error::Config {
        field: format!("hlis.population.{field}"),
        message: message.into(),
    }
}

fn positive(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(cfg(field, format!("must be finite and > 0, got {v}")))
    }
}

fn non_negative(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(cfg(field, format!("must be finite and >= 0, got {v}")))
    }
}

fn finite(field: &str, v: f64) -> Result<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(cfg(field, format!("must be finite, got {v}")))
    }
}

impl PopulationSpec {
    /// Checks every field; errors name it as `hlis.population.<field>`.
    ///
    /// # Errors
    /// [`Error::Config`] for the first invalid field.
    pub fn validate(&self) -> Result<()> {
        positive("density_per_arcmin2", self.density_per_arcmin2)?;
        finite("mag_bright", self.mag_bright)?;
        finite("mag_faint", self.mag_faint)?;
        if self.mag_faint <= self.mag_bright {
            return Err(cfg("mag_faint", "must be fainter (larger) than mag_bright"));
        }
        if !(self.count_slope.is_finite() && self.count_slope.abs() <= 2.0) {
            return Err(cfg("count_slope", "must be finite with |slope| <= 2"));
        }
        // The expected count must stay sane (a huge density would make a huge region).
        let n = self.expected_candidates();
        if n > 1e7 {
            return Err(cfg(
                "density_per_arcmin2",
                format!("gives {n:.3e} candidates per region (limit 1e7)"),
            ));
        }
        finite("color_jh_mean", self.color_jh_mean)?;
        non_negative("color_jh_sigma", self.color_jh_sigma)?;
        finite("color_hf_mean", self.color_hf_mean)?;
        non_negative("color_hf_sigma", self.color_hf_sigma)?;
        if !(self.color_corr.is_finite() && self.color_corr.abs() <= 1.0) {
            return Err(cfg("color_corr", "must be in [-1, 1]"));
        }
        positive("hlr_ref", self.hlr_ref)?;
        finite("size_mag_ref", self.size_mag_ref)?;
        finite("size_mag_slope", self.size_mag_slope)?;
        non_negative("size_log10_sigma", self.size_log10_sigma)?;
        positive("hlr_min", self.hlr_min)?;
        positive("hlr_max", self.hlr_max)?;
        if self.hlr_max < self.hlr_min {
            return Err(cfg("hlr_max", "must be >= hlr_min"));
        }
        positive("bulge_size_ratio", self.bulge_size_ratio)?;
        if !(self.disk_share_min.is_finite() && (0.0..=1.0).contains(&self.disk_share_min)) {
            return Err(cfg("disk_share_min", "must be in [0, 1]"));
        }
        if self.n_knots > 10_000 {
            return Err(cfg("n_knots", "must be <= 10000"));
        }
        if self.n_knots == 0 && self.disk_share_min < 1.0 {
            return Err(cfg(
                "n_knots",
                "is 0 but disk_share_min < 1 gives the knots flux",
            ));
        }
        non_negative("e_sigma", self.e_sigma)?;
        if !(self.e_clip.is_finite() && self.e_clip >= 0.0 && self.e_clip < 0.7072) {
            return Err(cfg(
                "e_clip",
                "must be in [0, 0.707) so that |e| = sqrt(e1² + e2²) < 1",
            ));
        }
        positive("exptime", self.exptime)?;
        positive("pixel_scale", self.pixel_scale)?;
        for (i, b) in HLIS_BANDS.iter().enumerate() {
            non_negative(
                &format!("sky_per_pixel[{i}] ({b:?})"),
                self.sky_per_pixel[i],
            )?;
            positive(&format!("n_exposures[{i}] ({b:?})"), self.n_exposures[i])?;
            non_negative(&format!("psf_t[{i}] ({b:?})"), self.psf_t[i])?;
            positive(
                &format!("snr_efficiency[{i}] ({b:?})"),
                self.snr_efficiency[i],
            )?;
        }
        positive("snr_multi_efficiency", self.snr_multi_efficiency)?;
        non_negative("dark_current", self.dark_current)?;
        non_negative("read_noise", self.read_noise)?;
        if self.variance_per_pixel().iter().any(|&v| v <= 0.0) {
            return Err(cfg(
                "sky_per_pixel",
                "sky + dark + read noise must give a positive variance in every band",
            ));
        }
        non_negative("snr_min", self.snr_min)?;
        if !(self.resolution_min.is_finite() && (0.0..1.0).contains(&self.resolution_min)) {
            return Err(cfg("resolution_min", "must be in [0, 1)"));
        }
        if !(self.stamp_flux_fraction > 0.0 && self.stamp_flux_fraction < 1.0) {
            return Err(cfg("stamp_flux_fraction", "must be in (0, 1)"));
        }
        if !(8..=4096).contains(&self.stamp_max) {
            return Err(cfg("stamp_max", "must be in [8, 4096]"));
        }
        Ok(())
    }

    /// Expected number of candidates (before the pre-selection) per region.
    pub fn expected_candidates(&self) -> f64 {
        self.density_per_arcmin2 * PIXEL_AREA_DEG2 * 3600.0
    }

    /// Noise variance per pixel and exposure (e⁻²) per band: sky + dark + read noise².
    pub fn variance_per_pixel(&self) -> [f64; 3] {
        let extra = self.dark_current * self.exptime + self.read_noise * self.read_noise;
        [
            self.sky_per_pixel[0] + extra,
            self.sky_per_pixel[1] + extra,
            self.sky_per_pixel[2] + extra,
        ]
    }

    /// Electrons per exposure of a source of AB magnitude `mag` in band `iband` (index into
    /// [`HLIS_BANDS`]): `exptime · 10^{−0.4 (mag − zp_1e/s)}`.
    pub fn electrons(&self, mag: f64, iband: usize) -> f64 {
        self.exptime * 10f64.powf(-0.4 * (mag - HLIS_BANDS[iband].zero_point_1e_per_s()))
    }

    /// The S/N estimate of the module docs (step 7) in band `iband` for an object of
    /// magnitude `mag`, catalog half-light radius `hlr` and intrinsic shape `g`.
    pub fn snr_estimate(&self, iband: usize, mag: f64, hlr: f64, g: [f64; 2]) -> f64 {
        let flux = self.electrons(mag, iband);
        let s2g = hlr * hlr / (2.0 * std::f64::consts::LN_2);
        let gsq = g[0] * g[0] + g[1] * g[1];
        if gsq.is_nan() || gsq >= 1.0 {
            return f64::NAN;
        }
        // Covariance of the sheared Gaussian: σ² S Sᵀ = σ² S² (S symmetric, det 1).
        let f2 = 1.0 / (1.0 - gsq);
        let a = s2g * f2 * ((1.0 + g[0]).powi(2) + g[1] * g[1]);
        let c = s2g * f2 * ((1.0 - g[0]).powi(2) + g[1] * g[1]);
        let b = s2g * f2 * 2.0 * g[1];
        let p = self.pixel_scale;
        let extra = 0.5 * self.psf_t[iband] + p * p / 12.0;
        let det = (a + extra) * (c + extra) - b * b;
        let area_pix = 4.0 * std::f64::consts::PI * det.sqrt() / (p * p);
        let var = self.variance_per_pixel()[iband];
        self.snr_efficiency[iband] * flux / (area_pix * var).sqrt() * self.n_exposures[iband].sqrt()
    }

    /// Fills `snr` and `snr_multi` of `gal` with this spec's estimate (for a truth catalog made
    /// elsewhere).
    pub fn estimate_snr(&self, gal: &mut GalaxyTruth) {
        let hlr = gal.size_hlr();
        for i in 0..3 {
            gal.snr[i] = self.snr_estimate(i, gal.mag[i], hlr, gal.g);
        }
        gal.snr_multi =
            self.snr_multi_efficiency * gal.snr.iter().map(|s| s * s).sum::<f64>().sqrt();
    }

    /// H158 resolution `T/(T + T_psf)` of a galaxy with catalog half-light radius `hlr`
    /// (Gaussian T of the hlr; T_psf includes the pixel).
    pub fn resolution(&self, hlr: f64) -> f64 {
        let t = hlr * hlr / std::f64::consts::LN_2;
        let p = self.pixel_scale;
        let tp = self.psf_t[IH158] + p * p / 6.0;
        t / (t + tp)
    }

    /// Whether `gal` passes the pre-selection (S/N and resolution).
    pub fn selected(&self, gal: &GalaxyTruth) -> bool {
        let snr = match self.select_on {
            SnrSelect::Multi => gal.snr_multi,
            SnrSelect::J129 => gal.snr[0],
            SnrSelect::H158 => gal.snr[1],
            SnrSelect::F184 => gal.snr[2],
        };
        snr >= self.snr_min && self.resolution(gal.size_hlr()) >= self.resolution_min
    }
}

/// One galaxy of the truth catalog.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GalaxyTruth {
    /// Unique within the region: the candidate's index before the pre-selection.
    pub id: i64,
    /// Right ascension in degrees, inside the region's HEALPix pixel.
    pub ra: f64,
    /// Declination in degrees.
    pub dec: f64,
    /// AB magnitudes in [`HLIS_BANDS`] order.
    pub mag: [f64; 3],
    /// Half-light radius of the exponential disk (and of the knots' distribution), arcsec.
    pub disk_hlr: f64,
    /// Half-light radius of the de Vaucouleurs bulge, arcsec.
    pub bulge_hlr: f64,
    /// Fraction of the total flux in the bulge.
    pub bulge_frac: f64,
    /// Fraction of the total flux in the knots (the disk has `1 − bulge_frac − knot_frac`).
    pub knot_frac: f64,
    /// Number of knots.
    pub n_knots: u32,
    /// Seed of the knot positions: `SfRng::for_key(knot_seed, Purpose::Knots, &[])`.
    pub knot_seed: u64,
    /// Intrinsic ellipticity as a reduced shear (before the lensing shear).
    pub g: [f64; 2],
    /// Input (pre-PSF) `T = <x² + y²>` in arcsec² of the composite with its intrinsic shape,
    /// about its centroid (the untruncated de Vaucouleurs bulge has `<r²>` = 21.7 hlr², so this
    /// is far above the paper's "input T", which is [`GalaxyTruth::t_hlr`]).
    pub t_input: f64,
    /// S/N estimate per band ([`PopulationSpec::snr_estimate`]); NaN when not estimated.
    pub snr: [f64; 3],
    /// Multi-band S/N estimate (quadrature sum of `snr` × `snr_multi_efficiency`).
    pub snr_multi: f64,
}

impl GalaxyTruth {
    /// The catalog half-light radius: the flux-weighted mean of the disk and bulge hlr (equal
    /// to both when `bulge_size_ratio = 1`, as in roman_imsim).
    pub fn size_hlr(&self) -> f64 {
        (1.0 - self.bulge_frac) * self.disk_hlr + self.bulge_frac * self.bulge_hlr
    }

    /// The paper's "input T" (its Fig. 6): the T of a round Gaussian with the catalog
    /// half-light radius, `2σ² = hlr² / ln 2`, arcsec².
    pub fn t_hlr(&self) -> f64 {
        let h = self.size_hlr();
        h * h / std::f64::consts::LN_2
    }

    /// Disk flux fraction, `1 − bulge_frac − knot_frac`.
    pub fn disk_frac(&self) -> f64 {
        1.0 - self.bulge_frac - self.knot_frac
    }

    /// Checks every field (finite, in range); the message names the first bad field.
    ///
    /// # Errors
    /// [`Error::InvalidInput`].
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::InvalidInput(format!("galaxy {}: {what}", self.id)));
        if !self.ra.is_finite() {
            return bad("`ra` must be finite");
        }
        if !(self.dec.is_finite() && self.dec.abs() <= 90.0) {
            return bad("`dec` must be finite with |dec| <= 90");
        }
        for (m, b) in self.mag.iter().zip(HLIS_BANDS) {
            if !m.is_finite() {
                return Err(Error::InvalidInput(format!(
                    "galaxy {}: `mag_{b:?}` must be finite",
                    self.id
                )));
            }
        }
        if !(self.disk_hlr.is_finite() && self.disk_hlr > 0.0) {
            return bad("`disk_hlr` must be finite and > 0");
        }
        if !(self.bulge_hlr.is_finite() && self.bulge_hlr > 0.0) {
            return bad("`bulge_hlr` must be finite and > 0");
        }
        if !(0.0..=1.0).contains(&self.bulge_frac) {
            return bad("`bulge_frac` must be in [0, 1]");
        }
        if !(self.knot_frac >= 0.0 && self.knot_frac <= 1.0 - self.bulge_frac + 1e-12) {
            return bad("`knot_frac` must be in [0, 1 − bulge_frac]");
        }
        if self.knot_frac > 0.0 && self.n_knots == 0 {
            return bad("`knot_frac` > 0 needs `n_knots` >= 1");
        }
        if self.n_knots > 10_000 {
            return bad("`n_knots` must be <= 10000");
        }
        let gsq = self.g[0] * self.g[0] + self.g[1] * self.g[1];
        if gsq.is_nan() || gsq >= 1.0 {
            return bad("`g` must be finite with |g| < 1");
        }
        if self.t_input.is_infinite() || self.t_input < 0.0 {
            return bad("`t_input` must be >= 0 (or NaN when unknown)");
        }
        Ok(())
    }

    /// The galaxy in band `iband` (index into [`HLIS_BANDS`]) with total flux `flux`, intrinsic
    /// ellipticity applied, not sheared, not convolved, centred at the origin (the knots keep
    /// their random centroid, as GalSim's `RandomKnots`). The components are the same in every
    /// band (the model has no colour gradients), so `iband` only documents the call.
    ///
    /// # Panics
    /// If `g` has |g| ≥ 1; [`GalaxyTruth::validate`] (run on every catalog this module makes
    /// or reads) rules that out. Use [`GalaxyTruth::try_profile`] for unchecked values.
    pub fn profile(&self, iband: usize, flux: f64) -> Profile {
        let _ = iband;
        self.round_profile(flux).shear(self.g[0], self.g[1])
    }

    /// [`GalaxyTruth::profile`] after [`GalaxyTruth::validate`].
    ///
    /// # Errors
    /// As [`GalaxyTruth::validate`], and for a non-finite flux.
    pub fn try_profile(&self, iband: usize, flux: f64) -> Result<Profile> {
        self.validate()?;
        if !flux.is_finite() {
            return Err(Error::InvalidInput(format!(
                "galaxy {}: flux {flux} is not finite",
                self.id
            )));
        }
        Ok(self.profile(iband, flux))
    }

    /// The knots of this galaxy (unit total flux before scaling), from `knot_seed`.
    fn knots(&self, flux: f64) -> Profile {
        let mut rng = SfRng::for_key(self.knot_seed, Purpose::Knots, &[]);
        Profile::knots(self.n_knots as usize, self.disk_hlr, flux, &mut rng)
    }

    /// Bulge + disk + knots before the intrinsic shear.
    fn round_profile(&self, flux: f64) -> Profile {
        let mut parts = Vec::with_capacity(3);
        let fd = self.disk_frac();
        if fd > 0.0 {
            parts.push(Profile::exponential_hlr(self.disk_hlr, flux * fd));
        }
        if self.bulge_frac > 0.0 {
            parts.push(Profile::devaucouleurs_hlr(
                self.bulge_hlr,
                flux * self.bulge_frac,
            ));
        }
        if self.knot_frac > 0.0 && self.n_knots > 0 {
            parts.push(self.knots(flux * self.knot_frac));
        }
        if parts.len() == 1 {
            parts.pop().unwrap_or_else(|| Profile::point_source(flux))
        } else {
            Profile::sum(parts)
        }
    }

    /// `<x² + y²>` (arcsec²) of the unit-flux composite with its intrinsic shape, about its
    /// centroid: the round components' `<r²>/2` on the diagonal, the knots' realised second
    /// moments, mapped by the shear matrix S (`M → S M Sᵀ`).
    pub fn composite_t(&self) -> f64 {
        let fd = self.disk_frac().max(0.0);
        let mut m = [[0.0f64; 2]; 2];
        let round = 0.5
            * (fd * EXP_R2_PER_HLR2 * self.disk_hlr * self.disk_hlr
                + self.bulge_frac * dev_r2_per_hlr2() * self.bulge_hlr * self.bulge_hlr);
        m[0][0] += round;
        m[1][1] += round;
        let mut centroid = [0.0f64; 2];
        if self.knot_frac > 0.0
            && self.n_knots > 0
            && let Profile::Knots { positions, .. } = self.knots(1.0)
        {
            let w = self.knot_frac / positions.len() as f64;
            for p in &positions {
                centroid[0] += w * p[0];
                centroid[1] += w * p[1];
                m[0][0] += w * p[0] * p[0];
                m[0][1] += w * p[0] * p[1];
                m[1][1] += w * p[1] * p[1];
            }
        }
        m[0][0] -= centroid[0] * centroid[0];
        m[0][1] -= centroid[0] * centroid[1];
        m[1][1] -= centroid[1] * centroid[1];
        m[1][0] = m[0][1];
        let gsq = self.g[0] * self.g[0] + self.g[1] * self.g[1];
        if gsq.is_nan() || gsq >= 1.0 {
            return f64::NAN;
        }
        let s = shear_matrix(self.g[0], self.g[1]);
        // tr(S M Sᵀ) = Σ_ij (SᵀS)_ij M_ij.
        let mut t = 0.0;
        for i in 0..2 {
            for j in 0..2 {
                let sts = s[0][i] * s[0][j] + s[1][i] * s[1][j];
                t += sts * m[i][j];
            }
        }
        t
    }
}

/// Draws the candidate `index` of `region` (before the pre-selection), with its S/N estimate.
pub fn draw_candidate(spec: &PopulationSpec, seed: u64, region: u64, index: u64) -> GalaxyTruth {
    let mut rng = SfRng::for_key(seed, Purpose::HlisPopulation, &[region, index]);
    let (ra, dec) = position_in_pixel(&mut rng, region);
    // H158 magnitude: inverse CDF of 10^{αm} on [m1, m2).
    let (m1, m2, a) = (spec.mag_bright, spec.mag_faint, spec.count_slope);
    let u = rng.uniform();
    let mag_h = if a.abs() < 1e-9 {
        m1 + u * (m2 - m1)
    } else {
        m1 + (1.0 + u * (10f64.powf(a * (m2 - m1)) - 1.0)).log10() / a
    };
    let (z1, z2) = (rng.normal(), rng.normal());
    let rho = spec.color_corr;
    let c_jh = spec.color_jh_mean + spec.color_jh_sigma * z1;
    let c_hf =
        spec.color_hf_mean + spec.color_hf_sigma * (rho * z1 + (1.0 - rho * rho).sqrt() * z2);
    let mag = [mag_h + c_jh, mag_h, mag_h - c_hf];
    let log_hlr = spec.hlr_ref.log10()
        + spec.size_mag_slope * (mag_h - spec.size_mag_ref)
        + spec.size_log10_sigma * rng.normal();
    let hlr = 10f64.powf(log_hlr).clamp(spec.hlr_min, spec.hlr_max);
    let b = rng.uniform();
    let d = rng.uniform_range(spec.disk_share_min, 1.0);
    let e1 = (spec.e_sigma * rng.normal()).clamp(-spec.e_clip, spec.e_clip);
    let e2 = (spec.e_sigma * rng.normal()).clamp(-spec.e_clip, spec.e_clip);
    // |e| ≤ √2·e_clip < 1 (validated), so the conversion exists.
    let (g1, g2) = e_to_g(e1, e2).unwrap_or((0.0, 0.0));
    let knot_seed = rng.next_u64();
    let knot_frac = (1.0 - b) * (1.0 - d);
    let mut gal = GalaxyTruth {
        id: index as i64,
        ra,
        dec,
        mag,
        disk_hlr: hlr,
        bulge_hlr: hlr * spec.bulge_size_ratio,
        bulge_frac: b,
        knot_frac,
        n_knots: if knot_frac > 0.0 { spec.n_knots } else { 0 },
        knot_seed,
        g: [g1, g2],
        t_input: 0.0,
        snr: [f64::NAN; 3],
        snr_multi: f64::NAN,
    };
    gal.t_input = gal.composite_t();
    spec.estimate_snr(&mut gal);
    gal
}

/// Number of candidates of `region` before the pre-selection (Poisson, its own stream).
pub fn candidate_count(spec: &PopulationSpec, seed: u64, region: u64) -> u64 {
    let mut rng = SfRng::for_key(seed, Purpose::HlisPopulation, &[region, u64::MAX]);
    rng.poisson(spec.expected_candidates()) as u64
}

/// The galaxies of one region after the S/N pre-selection, deterministic in (seed, region):
/// candidate `i` comes from its own stream `(seed, HlisPopulation, [region, i])`, so changing
/// the selection keeps every survivor's properties and id.
///
/// # Errors
/// [`Error::Config`] for an invalid spec; [`Error::InvalidInput`] for a region that is not an
/// nside-512 pixel.
pub fn region_galaxies(spec: &PopulationSpec, seed: u64, region: u64) -> Result<Vec<GalaxyTruth>> {
    spec.validate()?;
    check_region(region)?;
    let n = candidate_count(spec, seed, region);
    Ok((0..n)
        .map(|i| draw_candidate(spec, seed, region, i))
        .filter(|g| spec.selected(g))
        .collect())
}
