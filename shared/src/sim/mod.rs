//! The simple-simulation model: regions, deterministic objects, presets of the paper's Table 3.
//!
//! * [`SimSpec`]: plain data (serde); every field has a default (that of `basic-0.02`), so a
//!   campaign file can give any subset, and [`SimSpec::with_overrides`] applies a TOML table on
//!   top of a named preset.
//! * [`regions`]: a region is a HEALPix nside = 512 nested pixel.
//! * [`object_truth`]: object `index` of `region`, deterministic in (campaign seed, region,
//!   index), the same in the four shear realisations.
//! * [`stamp`]: the stamp rule (a multiple of 32 holding 99.5 % of the sheared object's flux).
//!
//! # How to render an object (for the render module / worker)
//! For realisation `r` with applied shear `γ = job::realisation_shear(r, spec.shear)` and
//! `t = object_truth(spec, seed, region, index)`:
//! 1. build the round galaxy profile of `spec.galaxy` with flux `t.flux` (electrons) and its
//!    half-light radius (for `BulgeDiskKnots`, the knots come from `t.knots_rng(seed)`);
//! 2. rotate it by `t.rotation` (π/2 for a ring twin: for a round base profile this is a no-op,
//!    for knots it turns their positions by 90°);
//! 3. shear it by the intrinsic `t.g`, THEN by the applied `γ` (two successive reduced-shear
//!    matrices on positions, `S(γ)·S(g)`, GalSim's `gal.shear(g).shear(γ)`; the ellipticity of
//!    the result is `shape::shear_compose(g, γ)`);
//! 4. convolve with the PSF of `spec.psf` and the square pixel of side `spec.pixel_scale`, and
//!    draw on a `t.stamp × t.stamp` stamp with the simple Jacobian (`dudcol = dvdrow =
//!    pixel_scale`, cross terms 0) with the object centre at the true centre
//!    `((n−1)/2, (n−1)/2) + t.offset` (row, col);
//! 5. noise, if `spec.noise`: from `t.noise_rng(seed)` (`Purpose::PixelNoise` keyed by
//!    (region, index), so all four realisations get the same pixel noise): Gaussian sky noise
//!    of variance `spec.sky_per_pixel()` e⁻ per pixel (the sky itself is subtracted), plus, if
//!    `spec.poisson_object_noise`, the object's Poisson noise (variance = its expected counts
//!    per pixel, Gaussian approximation, drawn from the same stream after the sky noise);
//!    the weight map is `1/sky_per_pixel` (the object's variance is not in the weight, as in
//!    the paper's simple sims). The metacal noise field (and the fit guesses) use
//!    `Purpose::MetacalNoise` with the same key — not the variant, so that a campaign's
//!    variants are paired in every draw.
//!
//! Ring twins: with `spec.ring`, object 2k+1 is object 2k rotated by 90° on the sky (g → −g),
//! same flux, offset and position, own pixel noise. A 180° rotation would cancel nothing
//! (spin 2).

pub mod object;
pub mod photometry;
pub mod regions;
pub mod stamp;
#[cfg(test)]
mod tests;

pub use object::{ObjectTruth, object_truth};
pub use photometry::{Band, mag_to_electrons};
pub use regions::{check_region, regions_near};

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// The galaxy light profile (round; sheared by the intrinsic and applied shears).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum GalaxyModel {
    /// Gaussian of half-light radius `hlr` (arcsec).
    Gaussian {
        /// Half-light radius, arcsec.
        hlr: f64,
    },
    /// Exponential disk (Sersic n = 1) of half-light radius `hlr` (arcsec).
    Exponential {
        /// Half-light radius, arcsec.
        hlr: f64,
    },
    /// de Vaucouleurs (Sersic n = 4) of half-light radius `hlr` (arcsec).
    DeVaucouleurs {
        /// Half-light radius, arcsec.
        hlr: f64,
    },
    /// de Vaucouleurs bulge + exponential disk + random knots (GalSim `RandomKnots`-like,
    /// spread like the disk), fractions of the total flux.
    BulgeDiskKnots {
        /// Disk half-light radius, arcsec.
        disk_hlr: f64,
        /// Bulge half-light radius, arcsec.
        bulge_hlr: f64,
        /// Bulge flux fraction.
        bulge_frac: f64,
        /// Knots flux fraction (the disk gets `1 − bulge_frac − knot_frac`).
        knot_frac: f64,
        /// Number of knots.
        n_knots: u32,
    },
}

impl GalaxyModel {
    /// The half-light radius reported in the truth (the disk's for bulge + disk + knots).
    pub fn hlr(&self) -> f64 {
        match *self {
            GalaxyModel::Gaussian { hlr }
            | GalaxyModel::Exponential { hlr }
            | GalaxyModel::DeVaucouleurs { hlr } => hlr,
            GalaxyModel::BulgeDiskKnots { disk_hlr, .. } => disk_hlr,
        }
    }

    /// The same model with every radius scaled by `f`.
    pub fn scaled(&self, f: f64) -> GalaxyModel {
        let mut g = *self;
        match &mut g {
            GalaxyModel::Gaussian { hlr }
            | GalaxyModel::Exponential { hlr }
            | GalaxyModel::DeVaucouleurs { hlr } => *hlr *= f,
            GalaxyModel::BulgeDiskKnots {
                disk_hlr,
                bulge_hlr,
                ..
            } => {
                *disk_hlr *= f;
                *bulge_hlr *= f;
            }
        }
        g
    }
}

/// The PSF model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum PsfModel {
    /// Gaussian of half-light radius `hlr` (arcsec); the paper's 0.089″ (FWHM 0.178″).
    Gaussian {
        /// Half-light radius, arcsec.
        hlr: f64,
    },
    /// Moffat `(1 + (r/r_d)²)^(−β)` of full width at half maximum `fwhm` (arcsec).
    Moffat {
        /// Slope β (> 1 for a finite flux).
        beta: f64,
        /// FWHM, arcsec.
        fwhm: f64,
    },
    /// The Roman optical PSF ([`crate::roman::RomanPsf`]): achromatic at the band's effective
    /// wavelength, the SCA's pupil mask and Cycle-9 Z4–Z22 at the field position, turned by
    /// `rotation_deg` on the sky (0: aligned with the pixel axes, the paper's non-rotated PSF).
    Roman {
        /// Band (defaults to the spec's).
        #[serde(default)]
        band: Option<Band>,
        /// Sensor chip assembly, 1..=18.
        sca: u8,
        /// Field position on the SCA, GalSim pixels (x, y), 1-based (default: the centre,
        /// (2044, 2044)).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        sca_pos: Option<[f64; 2]>,
        /// Position angle of the PSF on the sky, degrees counter-clockwise (default 0).
        #[serde(default)]
        rotation_deg: f64,
    },
}

impl PsfModel {
    /// The Roman PSF of this model (`None` for an analytic PSF), `spec_band` filling in a
    /// missing band; built once per process ([`crate::roman::optics_cached`]).
    ///
    /// # Errors
    /// [`Error::Config`] for an SCA outside 1..=18 or a bad position.
    pub fn roman(&self, spec_band: Band) -> Result<Option<crate::roman::RomanPsf>> {
        let PsfModel::Roman {
            band,
            sca,
            sca_pos,
            rotation_deg,
        } = self
        else {
            return Ok(None);
        };
        let pos = sca_pos.unwrap_or([crate::roman::SCA_CENTER, crate::roman::SCA_CENTER]);
        let key = crate::roman::OpticsKey {
            band: band.unwrap_or(spec_band),
            sca: *sca,
            sca_pos: pos,
        };
        let psf = crate::roman::RomanPsf::new(key)?;
        Ok(Some(if *rotation_deg != 0.0 {
            psf.rotated(rotation_deg.to_radians())
        } else {
            psf
        }))
    }
}

/// The magnitude distribution (AB, in the spec's band).
///
/// STAND-IN: the paper draws magnitudes from a CANDELS-based catalogue we do not have. The
/// presets use number counts `dN/dm ∝ 10^{0.3 m}` between 20 and 23.5 (mean ≈ 22.4): the slope
/// is typical of near-IR counts at these depths; the faint limit keeps the optimal S/N of the
/// presets' large galaxies (hlr 1″, basic sky) above ≈ 10 (the paper's catalogue was selected at
/// S/N > 18 but had much smaller galaxies).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum MagnitudeDist {
    /// Every object has the same magnitude.
    Fixed {
        /// AB magnitude.
        mag: f64,
    },
    /// `dN/dm ∝ 10^{slope·m}` on [min, max).
    PowerLaw {
        /// Brightest magnitude.
        min: f64,
        /// Faintest magnitude.
        max: f64,
        /// Slope of log10 counts per magnitude (0 = uniform in m).
        slope: f64,
    },
}

/// Intrinsic ellipticity: each of g1, g2 Normal(0, sigma), redrawn while |g| ≥ max_g.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EllipticityDist {
    /// Per-component σ before truncation (0.27 in the presets).
    pub sigma: f64,
    /// Truncation: |g| < max_g (0.9 in the presets).
    pub max_g: f64,
}

impl Default for EllipticityDist {
    fn default() -> Self {
        Self {
            sigma: 0.27,
            max_g: 0.9,
        }
    }
}

impl EllipticityDist {
    /// Per-component σ after truncation at |g| < max_g:
    /// `σ_t² = σ² (1 − x e^{−x}/(1 − e^{−x}))` with `x = max_g²/(2σ²)` (0.2671 for 0.27, 0.9).
    pub fn truncated_sigma(&self) -> f64 {
        if self.sigma == 0.0 {
            return 0.0;
        }
        let x = self.max_g * self.max_g / (2.0 * self.sigma * self.sigma);
        let ex = (-x).exp();
        self.sigma * (1.0 - x * ex / (1.0 - ex)).sqrt()
    }
}

/// A simulation specification (plain data; a campaign file can override any field).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSpec {
    /// Magnitude of the applied shear in each realisation.
    pub shear: f64,
    /// Galaxy profile.
    pub galaxy: GalaxyModel,
    /// PSF profile.
    pub psf: PsfModel,
    /// Pixel scale, arcsec per pixel (Roman: 0.11).
    pub pixel_scale: f64,
    /// Band (H158).
    pub band: Band,
    /// Exposure time, seconds (Roman: 139.8).
    pub exptime: f64,
    /// Sky level over the exposure, e⁻ per arcsec² (basic 5714.36; doublesky 11428.72).
    pub sky_level: f64,
    /// Add pixel noise at all (off: noiseless images).
    pub noise: bool,
    /// Add the object's own Poisson noise (when `noise`).
    pub poisson_object_noise: bool,
    /// Attach a noise image to every stamp, as MEDS `noise_cutouts` do: an independent
    /// realisation of the sky noise (variance `sky_per_pixel`) from the object's own stream
    /// (`ObjectTruth::noise_image_rng`, the same in the four realisations). Metacal uses it for
    /// noise symmetrisation when `measure.metacal.use_noise_image` (the default); without it
    /// metacal draws that noise from the weight map. Needs `noise`. Default false.
    pub noise_image: bool,
    /// Magnitude distribution.
    pub magnitudes: MagnitudeDist,
    /// Intrinsic ellipticity distribution.
    pub ellipticity: EllipticityDist,
    /// Sub-pixel offsets are uniform in ±max_offset pixels in row and col (0.5).
    pub max_offset: f64,
    /// Ring twins: object 2k+1 is object 2k rotated by 90°.
    pub ring: bool,
    /// Stamps are multiples of this many pixels (32).
    pub stamp_multiple: usize,
    /// Fraction of the sheared object's flux a stamp must hold. Default 0.9999, stricter than
    /// the paper's 99.5 %: with 99.5 % the truncated wings still bias m at the 5e-4 level
    /// (noiseless ring test, 400 objects at g = 0.02: m1 = −0.011 %, m2 = 0.063 % against
    /// 0.0385 %, 0.0435 % on 128×128 stamps; 99.99 % gives 0.036 %, 0.047 %), which exceeds
    /// the Roman requirement. Set 0.995 to reproduce the paper's rule.
    pub stamp_flux_fraction: f64,
    /// Largest stamp side, pixels (a multiple of `stamp_multiple`; 512).
    pub stamp_max: usize,
    /// Force one stamp side for every object (timing comparisons, truncation tests).
    pub stamp_override: Option<usize>,
    /// Draw the PSF image this many times finer than the pixels (1: on the image's pixels, the
    /// default). With k > 1 the PSF stamp is the PSF convolved with the native pixel, sampled at
    /// the centres of pixels of `pixel_scale / k`, with that Jacobian (as an oversampled PSF
    /// model or a coadd PSF is given): metacal's interpolant of an undersampled PSF then no
    /// longer depends on where the pixel grid falls (issue 14; `docs/science.md`).
    pub psf_oversample: usize,
    /// Force the PSF stamp side, in PSF-image pixels (default: the smallest odd `16k + 1 ≥ 33`
    /// native pixels holding ±8σ, times `psf_oversample`, made odd). An even side puts the PSF
    /// centre between pixels.
    pub psf_stamp_override: Option<usize>,
    /// The native pixels an oversampled PSF image covers (`psf_oversample = k > 1`: its side is
    /// `(psf_extent · k) | 1` PSF-image pixels). Default: the ±8σ rule above, and at least 129
    /// for the Roman PSF (98.9 % of the H158 flux); `romanpsf-0.02` sets 257 (99.58 %, 515² at
    /// k = 2). Unused on the image's pixels (k = 1: the Roman PSF's native stamp stays 65², the
    /// largest from which the `gauss` target can be derived). Not written when unset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub psf_extent: Option<usize>,
    /// Move the PSF's centre in its stamp by this many native pixels (row, column; each in
    /// (−1, 1)), for the sub-pixel-phase scan of issue 14: the PSF image is drawn about
    /// the stamp's true centre plus this offset, and its Jacobian's centre says so. The images
    /// are unchanged. Not written when unset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub psf_offset: Option<[f64; 2]>,
    /// The realistic Roman HLIS simulation (issue 15; preset `roman-hlis`): when set, objects
    /// come from [`crate::hlis`] — a galaxy population seen in dithered, rotated multi-band
    /// exposures with detector effects — and `galaxy`, `psf`, `band`, `sky_level`,
    /// `poisson_object_noise`, `noise_image`, `magnitudes`, `ellipticity`, `max_offset` and
    /// the stamp fields above are not used (the HLIS spec has its own). `noise = false` switches
    /// every detector effect off (noiseless tests). Not written when unset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hlis: Option<crate::hlis::sim::HlisSpec>,
    /// A galaxy size per object (log-normal half-light radius) instead of `galaxy`'s one size:
    /// every radius of `galaxy` is scaled by the object's hlr over `galaxy`'s
    /// ([`GalaxyModel::hlr`]), and the stamp rule follows the object's size. Preset
    /// `realsize-0.02` (Roman's weak-lensing sample: mean T ≈ 0.15 arcsec²). Not written when
    /// unset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub size: Option<SizeDist>,
}

/// Log-normal half-light radii: `ln hlr ~ N(ln median_hlr, sigma_ln²)`, clamped to
/// `[min_hlr, max_hlr]` (arcsec), drawn from each object's own stream (shared by ring twins and
/// the four realisations).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SizeDist {
    /// Median half-light radius, arcsec.
    pub median_hlr: f64,
    /// Standard deviation of ln hlr.
    pub sigma_ln: f64,
    /// Smallest half-light radius, arcsec.
    pub min_hlr: f64,
    /// Largest half-light radius, arcsec.
    pub max_hlr: f64,
}

impl SizeDist {
    /// Roman's weak-lensing sample as the issue gives it (mean T ≈ 0.15 arcsec², hlr ≈ 0.3″)
    /// for Gaussian galaxies: median 0.28″, σ_ln 0.35 (mean T = 2 E[hlr²]/(2 ln 2) = 0.145
    /// arcsec² before the clamp), clamped to [0.1″, 1.0″].
    pub fn roman_wl() -> SizeDist {
        SizeDist {
            median_hlr: 0.28,
            sigma_ln: 0.35,
            min_hlr: 0.1,
            max_hlr: 1.0,
        }
    }
}

impl Default for SimSpec {
    /// The `basic-0.02` preset.
    fn default() -> Self {
        Self {
            shear: 0.02,
            galaxy: GalaxyModel::Gaussian { hlr: 1.0 },
            psf: PsfModel::Gaussian { hlr: 0.089 },
            pixel_scale: 0.11,
            band: Band::H158,
            exptime: 139.8,
            sky_level: 5714.36,
            noise: true,
            poisson_object_noise: true,
            noise_image: false,
            magnitudes: MagnitudeDist::PowerLaw {
                min: 20.0,
                max: 23.5,
                slope: 0.3,
            },
            ellipticity: EllipticityDist::default(),
            max_offset: 0.5,
            ring: false,
            stamp_multiple: 32,
            stamp_flux_fraction: 0.9999,
            stamp_max: 512,
            stamp_override: None,
            psf_oversample: 1,
            psf_stamp_override: None,
            psf_extent: None,
            psf_offset: None,
            hlis: None,
            size: None,
        }
    }
}

/// The named presets of the paper's Table 3.
pub const PRESETS: &[&str] = &[
    "basic-0.02",
    "basic-0.05",
    "basic-0.1",
    "doublesky-0.02",
    "romanpsf-0.02",
    "realsize-0.02",
    "roman-hlis",
];

/// A preset by name (`None` if unknown). `roman-hlis` is the realistic simulation
/// ([`crate::hlis`]); all others: Gaussian galaxy hlr 1.0″, 0.11″ pixels, H158, 139.8 s. The `basic`/`doublesky` ones have the Gaussian PSF of hlr 0.089″ and differ in shear
/// and sky level; `romanpsf-0.02` is `basic-0.02` with the Roman H158 optical PSF of SCA 1 at
/// the SCA centre, not rotated (paper Table 3, last row), whose PSF image is 2× oversampled over
/// 257 native pixels (the paper's was on the image's pixels, 65²: `psf_oversample = 1`, which
/// leaves noiseless ring pairs a 2.1e-4 m1 excess; `docs/science.md`).
pub fn preset(name: &str) -> Option<SimSpec> {
    if name == "roman-hlis" {
        // The realistic simulation (paper Sec. 3) at the paper's shear of 0.02.
        return Some(SimSpec {
            hlis: Some(crate::hlis::sim::HlisSpec::default()),
            ..SimSpec::default()
        });
    }
    if name == "realsize-0.02" {
        // basic-0.02 with Roman's weak-lensing sizes (issue 14): Gaussian galaxies of
        // log-normal hlr, about the PSF's size at the small end. The PSF image is 3×
        // oversampled: on the image's own pixels, noiseless ring pairs of these sizes give
        // m1 − g² = −1.0e-3 (−6e-5 oversampled), and the paired noisy experiment
        // (`campaigns/exp-psf-oversample-realsize.toml`, 1e5 objects) measures Δm1 =
        // (+9.48 ± 0.08)e-4, Δm2 = (+3.11 ± 0.04)e-4 with σ(m) unchanged.
        return Some(SimSpec {
            galaxy: GalaxyModel::Gaussian {
                hlr: SizeDist::roman_wl().median_hlr,
            },
            size: Some(SizeDist::roman_wl()),
            psf_oversample: 3,
            ..SimSpec::default()
        });
    }
    if name == "romanpsf-0.02" {
        return Some(SimSpec {
            psf: PsfModel::Roman {
                band: None,
                sca: 1,
                sca_pos: None,
                rotation_deg: 0.0,
            },
            // The PSF image 2× oversampled over 257 native pixels (515², 99.58 % of the flux):
            // on the native 65² stamp its truncated wings gave m1 an excess of 2.1e-4 over g²
            // (issue 14); over 129 pixels (98.9 %) the noiseless ring m is the same within
            // 1e-5, and on noisy objects σ(m) is that of the native image
            // (`campaigns/exp-psf-oversample-romanpsf.toml`).
            psf_oversample: 2,
            psf_extent: Some(257),
            ..SimSpec::default()
        });
    }
    let (shear, sky_level) = match name {
        "basic-0.02" => (0.02, 5714.36),
        "basic-0.05" => (0.05, 5714.36),
        "basic-0.1" => (0.1, 5714.36),
        "doublesky-0.02" => (0.02, 11428.72),
        _ => return None,
    };
    Some(SimSpec {
        shear,
        sky_level,
        ..SimSpec::default()
    })
}

fn cfg(field: &str, message: impl Into<String>) -> Error {
    let field = if field.is_empty() {
        "sim".to_string()
    } else {
        format!("sim.{field}")
    };
    Error::Config {
        field,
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

impl SimSpec {
    /// Electrons of an object of AB magnitude `mag` in this spec's band and exposure.
    pub fn flux_of(&self, mag: f64) -> f64 {
        mag_to_electrons(mag, self.band, self.exptime)
    }

    /// Sky electrons per pixel over the exposure, `sky_level · pixel_scale²` (the variance of
    /// the sky noise); 69.14 e⁻ for the basic presets.
    pub fn sky_per_pixel(&self) -> f64 {
        self.sky_level * self.pixel_scale * self.pixel_scale
    }

    /// Optimal (matched-filter) S/N of a round object of `flux` electrons in sky noise only,
    /// treating the PSF-convolved object as the Gaussian of the stamp rule:
    /// `S/N = F / sqrt(4π σ² · sky_per_pixel / pixel_scale²)` (σ² per axis in arcsec²).
    /// About 9.8 at the presets' faint limit (mag 23.5). For the Roman PSF σ² is that of its
    /// adaptive second moments (the PSF is built, once per process); `None` if it cannot be.
    pub fn optimal_snr(&self, flux: f64) -> Option<f64> {
        let s2 = stamp::galaxy_sigma2(&self.galaxy)
            + stamp::psf_sigma2(&self.psf, self.band).ok()?
            + self.pixel_scale * self.pixel_scale / 12.0;
        let area_pix = 4.0 * std::f64::consts::PI * s2 / (self.pixel_scale * self.pixel_scale);
        Some(flux / (area_pix * self.sky_per_pixel()).sqrt())
    }

    /// Checks every field; errors name the field as `sim.<path>`.
    ///
    /// # Errors
    /// [`Error::Config`] for the first invalid field.
    pub fn validate(&self) -> Result<()> {
        if let Some(h) = &self.hlis {
            if !(self.shear.is_finite() && self.shear > 0.0 && self.shear < 0.5) {
                return Err(cfg(
                    "shear",
                    format!("must be in (0, 0.5), got {}", self.shear),
                ));
            }
            positive("exptime", self.exptime)?;
            positive("pixel_scale", self.pixel_scale)?;
            return h.validate();
        }
        if self.noise_image && !self.noise {
            return Err(cfg(
                "noise_image",
                "a noise image needs noisy images (sim.noise = true)",
            ));
        }
        if !(self.shear.is_finite() && self.shear > 0.0 && self.shear < 0.5) {
            return Err(cfg(
                "shear",
                format!("must be in (0, 0.5), got {}", self.shear),
            ));
        }
        match self.galaxy {
            GalaxyModel::Gaussian { hlr }
            | GalaxyModel::Exponential { hlr }
            | GalaxyModel::DeVaucouleurs { hlr } => positive("galaxy.hlr", hlr)?,
            GalaxyModel::BulgeDiskKnots {
                disk_hlr,
                bulge_hlr,
                bulge_frac,
                knot_frac,
                n_knots,
            } => {
                positive("galaxy.disk_hlr", disk_hlr)?;
                positive("galaxy.bulge_hlr", bulge_hlr)?;
                for (f, v) in [
                    ("galaxy.bulge_frac", bulge_frac),
                    ("galaxy.knot_frac", knot_frac),
                ] {
                    if !(0.0..=1.0).contains(&v) {
                        return Err(cfg(f, format!("must be in [0, 1], got {v}")));
                    }
                }
                if bulge_frac + knot_frac > 1.0 {
                    return Err(cfg(
                        "galaxy.knot_frac",
                        "bulge_frac + knot_frac must be ≤ 1",
                    ));
                }
                if knot_frac > 0.0 && n_knots == 0 {
                    return Err(cfg("galaxy.n_knots", "must be > 0 when knot_frac > 0"));
                }
            }
        }
        match self.psf {
            PsfModel::Gaussian { hlr } => positive("psf.hlr", hlr)?,
            PsfModel::Moffat { beta, fwhm } => {
                if !(beta.is_finite() && beta > 1.0) {
                    return Err(cfg("psf.beta", format!("must be > 1, got {beta}")));
                }
                positive("psf.fwhm", fwhm)?
            }
            PsfModel::Roman {
                sca,
                sca_pos,
                rotation_deg,
                ..
            } => {
                if !(1..=crate::roman::N_SCA).contains(&sca) {
                    return Err(cfg("psf.sca", format!("must be in 1..=18, got {sca}")));
                }
                if let Some(p) = sca_pos
                    && !p.iter().all(|x| x.is_finite() && (-1e4..=1e4).contains(x))
                {
                    return Err(cfg(
                        "psf.sca_pos",
                        format!("must be finite pixels within ±1e4, got {p:?}"),
                    ));
                }
                if !rotation_deg.is_finite() {
                    return Err(cfg("psf.rotation_deg", "must be finite"));
                }
            }
        }
        positive("pixel_scale", self.pixel_scale)?;
        positive("exptime", self.exptime)?;
        if !(self.sky_level.is_finite() && self.sky_level >= 0.0) {
            return Err(cfg(
                "sky_level",
                format!("must be finite and ≥ 0, got {}", self.sky_level),
            ));
        }
        if self.noise && self.sky_level == 0.0 {
            return Err(cfg(
                "sky_level",
                "must be > 0 when noise is on (the weight is 1/sky)",
            ));
        }
        match self.magnitudes {
            MagnitudeDist::Fixed { mag } if !mag.is_finite() => {
                return Err(cfg("magnitudes.mag", "must be finite"));
            }
            MagnitudeDist::PowerLaw { min, max, slope } => {
                if !(min.is_finite() && max.is_finite() && min < max) {
                    return Err(cfg(
                        "magnitudes.max",
                        format!("need finite min < max, got {min}, {max}"),
                    ));
                }
                if !slope.is_finite() || slope.abs() > 2.0 {
                    return Err(cfg(
                        "magnitudes.slope",
                        format!("must be in [−2, 2], got {slope}"),
                    ));
                }
            }
            _ => {}
        }
        let e = &self.ellipticity;
        if !(e.sigma.is_finite() && e.sigma >= 0.0 && e.sigma <= 1.0) {
            return Err(cfg(
                "ellipticity.sigma",
                format!("must be in [0, 1], got {}", e.sigma),
            ));
        }
        // |g| < 1 composed with a shear |s| < 1 stays below 1, so max_g < 1 is enough.
        if !(e.max_g > 0.0 && e.max_g < 1.0) {
            return Err(cfg(
                "ellipticity.max_g",
                format!("must be in (0, 1), got {}", e.max_g),
            ));
        }
        if !(self.max_offset.is_finite() && (0.0..=0.5).contains(&self.max_offset)) {
            return Err(cfg(
                "max_offset",
                format!("must be in [0, 0.5] pixels, got {}", self.max_offset),
            ));
        }
        if self.stamp_multiple == 0 || self.stamp_multiple > 4096 {
            return Err(cfg("stamp_multiple", "must be in 1..=4096"));
        }
        if !(self.stamp_flux_fraction > 0.0 && self.stamp_flux_fraction < 1.0) {
            return Err(cfg("stamp_flux_fraction", "must be in (0, 1)"));
        }
        if self.stamp_max < self.stamp_multiple
            || !self.stamp_max.is_multiple_of(self.stamp_multiple)
            || self.stamp_max > 8192
        {
            return Err(cfg(
                "stamp_max",
                "must be a multiple of stamp_multiple, at most 8192",
            ));
        }
        if let Some(n) = self.stamp_override
            && !(4..=8192).contains(&n)
        {
            return Err(cfg(
                "stamp_override",
                format!("must be in 4..=8192, got {n}"),
            ));
        }
        if let Some(d) = &self.size {
            for (f, v) in [
                ("size.median_hlr", d.median_hlr),
                ("size.min_hlr", d.min_hlr),
                ("size.max_hlr", d.max_hlr),
            ] {
                positive(f, v)?;
            }
            if !(d.sigma_ln.is_finite() && d.sigma_ln >= 0.0) {
                return Err(cfg(
                    "size.sigma_ln",
                    format!("must be finite and >= 0, got {}", d.sigma_ln),
                ));
            }
            if !(d.min_hlr <= d.median_hlr && d.median_hlr <= d.max_hlr) {
                return Err(cfg(
                    "size",
                    format!(
                        "needs min_hlr <= median_hlr <= max_hlr, got {} / {} / {}",
                        d.min_hlr, d.median_hlr, d.max_hlr
                    ),
                ));
            }
        }
        if !(1..=8).contains(&self.psf_oversample) {
            return Err(cfg(
                "psf_oversample",
                format!("must be in 1..=8, got {}", self.psf_oversample),
            ));
        }
        if let Some(n) = self.psf_stamp_override
            && !(8..=2048).contains(&n)
        {
            return Err(cfg(
                "psf_stamp_override",
                format!("must be in 8..=2048, got {n}"),
            ));
        }
        if let Some(n) = self.psf_extent
            && !(3..=1025).contains(&n)
        {
            return Err(cfg(
                "psf_extent",
                format!("must be in 3..=1025 native pixels, got {n}"),
            ));
        }
        if let Some(o) = self.psf_offset
            && !o.iter().all(|x| x.is_finite() && x.abs() < 1.0)
        {
            return Err(cfg(
                "psf_offset",
                format!("each offset must be in (-1, 1) pixels, got {o:?}"),
            ));
        }
        Ok(())
    }

    /// Parses a full spec from TOML text (missing fields take `basic-0.02`'s values) and
    /// validates it.
    ///
    /// # Errors
    /// [`Error::Config`]: a parse error (unknown field, wrong type) or an invalid value.
    pub fn from_toml(text: &str) -> Result<SimSpec> {
        let spec: SimSpec = toml::from_str(text).map_err(|e| cfg("", e.message().to_string()))?;
        spec.validate()?;
        Ok(spec)
    }

    /// This spec with the fields of a TOML table laid over it (nested tables merge field by
    /// field, except that a table whose `kind` changes replaces the old one), validated.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field for an unknown field, a wrong type or a bad value.
    pub fn with_overrides(&self, overrides: &toml::Table) -> Result<SimSpec> {
        let spec = self.overlaid(overrides)?;
        spec.validate()?;
        Ok(spec)
    }

    /// [`with_overrides`](Self::with_overrides) without validating the result (for describing
    /// a campaign this build cannot run).
    ///
    /// # Errors
    /// [`Error::Config`] naming the field for an unknown field or a wrong type.
    pub fn overlaid(&self, overrides: &toml::Table) -> Result<SimSpec> {
        let mut base = toml::Table::try_from(self).map_err(|e| cfg("", e.to_string()))?;
        merge_tables(&mut base, overrides);
        let spec: SimSpec = toml::Value::Table(base)
            .try_into()
            .map_err(|e: toml::de::Error| {
                let message = e.message().to_string();
                cfg(&override_field(overrides, &message), message)
            })?;
        Ok(spec)
    }
}

/// The field a failed override names: the unknown field of "unknown field `x`", else the one
/// key given, else every key given (comma-separated).
fn override_field(overrides: &toml::Table, message: &str) -> String {
    if let Some(rest) = message.strip_prefix("unknown field `")
        && let Some(end) = rest.find('`')
    {
        return rest[..end].to_string();
    }
    overrides.keys().cloned().collect::<Vec<_>>().join(",")
}

fn merge_tables(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o))
                if b.get("kind") == o.get("kind") || o.get("kind").is_none() =>
            {
                merge_tables(b, o)
            }
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}
