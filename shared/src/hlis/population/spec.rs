//! [`PopulationSpec`]: every parameter of the population model, its defaults, its checks and
//! the S/N estimate of the pre-selection (model and sources in the parent module's docs).

use super::{GalaxyTruth, HLIS_BANDS, IH158};
use crate::error::{Error, Result};
use crate::sim::regions::PIXEL_AREA_DEG2;
use serde::{Deserialize, Serialize};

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
    /// Flux fraction a stamp should hold (for callers of [`stamp_size`](super::stamp_size); the farm's simple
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
        if !(self.e_clip.is_finite()
            && self.e_clip >= 0.0
            && self.e_clip < std::f64::consts::FRAC_1_SQRT_2)
        {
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
