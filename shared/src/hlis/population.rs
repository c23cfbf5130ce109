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
//!    the Sérsic profiles at 10 hlr; the farm's Sérsic is untruncated (3.9 % of a de
//!    Vaucouleurs profile's flux lies beyond 10 hlr, which matters mostly for the stamp size).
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
//!    selection estimate, never used for rendering or stamps).
//!
//!    `snr_efficiency` (tuned: J129 0.475, H158 0.56, F184 0.54) and `snr_multi_efficiency`
//!    (tuned: 0.9) put the estimate on the scale of the paper's *measured* S/N (ngmix fits on
//!    psc coadds), the only S/N the paper quotes, and the S/N > 18 cut is applied on that
//!    scale. With every efficiency 1 (the ideal matched filter) and the cut at 18, the sample
//!    reaches H158 ≈ 25.5 and its mean magnitudes are 1.1 mag fainter than the paper's; the
//!    paper's mean magnitudes *and* its median S/N are only reproduced together if its
//!    measured S/N is about half of the ideal coadd S/N of these noise assumptions. We do not
//!    know why (a Gaussian fit to cuspy profiles, psc's interpolated, correlated coadd noise
//!    and weights, undersampling — J129, the most undersampled band, needs the lowest factor —
//!    or simply different noise in the paper's runs); the factors are fitted numbers, not a
//!    model of that loss. The multi-band factor reflects that the paper's median multi-band
//!    S/N (50) is below the quadrature sum of its single-band medians (55.6).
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
//! [`population_stats`] computes the numbers; [`PopulationStats::comparison_table`] sets them
//! beside the paper's (Sec. 5.1 and its Fig. 6: mean magnitudes, median coadd S/N, mean input
//! T; 907,170 galaxies over 480 regions = 1890 per region). Over 20 regions (seed 314, regions
//! 2285117–2285136; the ignored test `report_numbers`):
//!
//! | quantity | model | paper |
//! |---|---|---|
//! | galaxies per region | 1919 | 1890 |
//! | mean mag J129 / H158 / F184 | 23.32 / 23.12 / 23.02 | 23.3 / 23.1 / 23.0 |
//! | median S/N J129 / H158 / F184 | 28.6 / 39.0 / 26.9 | 29 / 39 / 27 |
//! | median S/N multi-band | 50.5 | 50 |
//! | mean input T (Gaussian of the hlr) | 0.150 arcsec² | 0.15 arcsec² |
//! | mean composite `<x²+y²>` (`t_input`) | 1.35 arcsec² | — |
//! | median hlr | 0.20″ | — |
//!
//! The test `default_model_matches_paper` checks them on three seeded regions: count within
//! 10 %, mean magnitudes within 0.1 mag, median S/N within 8 %, mean T within 10 %.
//!
//! # Stamps
//! [`stamp_size`] measures the flux held by a stamp on the rendered profile (PSF and pixel
//! included), so heavy-tailed bulges get the stamps they need; roman_imsim dropped objects
//! needing more than 256 pixels (about 5 % of the paper's sample). Because no stamp holds
//! 99.5 % of the Roman PSF's own light (its diffraction wings), the default rule holds the
//! galaxy relative to a point source's share of the same box (see [`StampRule`]). Measured with
//! the H158 Roman PSF (SCA 1 centre), 99.5 %, on 300 galaxies of the default model sheared by
//! 0.02 (the ignored test `report_numbers` with `HLIS_STAMPS=300`): 3.7 % need more than 256
//! pixels, 10 % fit in 32; about 67 ms per galaxy with one [`StampSizer`] (dev profile, one
//! core).
//!
//! # Truth catalogs
//! [`write_truth_catalog`] / [`read_truth_catalog`]: a FITS binary table (layout in the
//! [`catalog`] module docs) that can replace the model; an example (the first 100 galaxies of
//! region 2285117, seed 314) is committed as `shared/data/hlis/example_truth.fits`, written by
//! the ignored test `write_example_catalog` and checked against the model by
//! `example_catalog_is_the_model`. A catalog made elsewhere may leave out the S/N columns;
//! [`PopulationSpec::estimate_snr`] fills them in.
//!
//! [`PIXEL_AREA_DEG2`]: crate::sim::regions::PIXEL_AREA_DEG2
//! [`position_in_pixel`]: crate::sim::regions::position_in_pixel
//! [`e_to_g`]: crate::shape::e_to_g

pub mod catalog;
mod spec;
mod stamp;
mod stats;
#[cfg(test)]
mod tests;

pub use catalog::{TRUTH_EXTNAME, read_truth_catalog, write_truth_catalog};
pub use spec::{PopulationSpec, SnrSelect};
pub use stamp::{StampRule, StampSizer, stamp_size, try_stamp_size};
pub use stats::{Histogram, PAPER, PaperNumbers, PopulationStats, population_stats};

use crate::error::{Error, Result};
use crate::profile::Profile;
use crate::render::Band;
use crate::rng::{Purpose, SfRng};
use crate::shape::{e_to_g, shear_matrix};
use crate::sim::regions::{check_region, position_in_pixel};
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
