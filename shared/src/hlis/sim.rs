//! Rendering one object of a realistic HLIS region: every exposure that sees it, in every band,
//! with that exposure's rotated, distorted WCS, its Roman PSF and the detector chain.
//!
//! # How an object is rendered
//! 1. The region's galaxies ([`super::population`]) and, per band, its visits
//!    ([`super::exposure::region_visits`]) are drawn once per process and region (cached).
//!    Object `i` of a job is galaxy `i` of the region (with ring twins, galaxy `i / 2`, the
//!    odd member rotated by 90°). A job draws exactly `n_objects` galaxies, so the count per
//!    region is the campaign's `objects_per_region` (the paper's regions hold about 1,900)
//!    rather than a Poisson number: the farm's row accounting stays per job and fixed.
//! 2. The lensing shear of the realisation is applied to the galaxy of each band (its flux
//!    from its magnitude in that band and the exposure time).
//! 3. The stamp side comes from [`super::population::stamp_size`], measured on the rendered
//!    galaxy (bulge, disk and knots as drawn) sheared by the realisation's |g| along each axis,
//!    convolved with the core of the band's PSF (the Gaussian of its adaptive second moments)
//!    and the pixel: the largest over bands and both shears, so one side for all bands and
//!    epochs (the MEDS box), the same in the four realisations (the paired realisations see
//!    the same pixels' noise). The PSF's diffraction wings are not part of the rule: the
//!    Roman PSF holds only 97.9 % of its flux within 65 pixels and 99.9 % only beyond the
//!    256-pixel limit, so a rule on galaxy ⊗ full PSF would drop every object; the wings
//!    beyond the stamp are lost as in any stamp simulation (roman_imsim's stamps are
//!    2^(⌈log₂(20 hlr/0.11″)⌉+1) pixels from the hlr alone). Objects above `stamp_max` (256,
//!    roman_imsim's limit) are not measured (flag `BAD_INPUT`).
//! 4. In each epoch ([`super::exposure::object_epochs`]) the galaxy is drawn by FFT with the
//!    epoch's PSF ([`super::exposure::epoch_psf`]: band, SCA, position, turned with the
//!    exposure) and pixel through the epoch's local Jacobian, the object at the stamp centre
//!    plus its sub-pixel offset; the detector chain ([`super::detector::expose`]) turns the
//!    expected electrons into a background-subtracted image, a weight map, a bit mask and a
//!    noise image. The PSF image is drawn with the pixel through the same Jacobian on a
//!    `psf_stamp`-pixel stamp centred on its centre pixel (`psf_oversample` times finer), with
//!    the detector's IPC kernel when IPC is on (`psf_includes_ipc`).
//! 5. An object off every SCA in every band is not measured (flag `NO_EPOCH_CUTOUTS`); a band
//!    with no epoch is left out of the object's observation list.
//!
//! Random streams: the noise of (region, object, band, visit) is keyed without the
//! realisation, so the four shear realisations of an object share their noise (the paired
//! estimator of the paper's Sec. 2.3).

use super::detector::{self, DetectorSpec};
use super::exposure::{self, Epoch, ExposureSpec, Visit};
use super::population::{self, GalaxyTruth, HLIS_BANDS, PopulationSpec};
use crate::error::{Error, Result};
use crate::observation::{MultiBandObsList, Observation, PsfObs};
use crate::profile::KValue;
use crate::render::{Band, draw_fft, draw_fft_with};
use crate::rng::{Purpose, SfRng};
use crate::row::Truth;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// The realistic HLIS simulation of a variant (`[variants.sim.hlis]` in a campaign file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HlisSpec {
    /// Bands simulated and measured together (a subset of J129, H158, F184, in that order).
    pub bands: Vec<Band>,
    /// The galaxy population.
    pub population: PopulationSpec,
    /// Visits, dithers and WCS.
    pub exposures: ExposureSpec,
    /// Detector effects (all switched off when `sim.noise = false`).
    pub detector: DetectorSpec,
    /// Fraction of the flux of the sheared galaxy ⊗ PSF core ⊗ pixel a stamp must hold
    /// (0.995, the paper's rule; module docs, step 3). Against 99.9 % it moves m by < 2e-6
    /// (paired, noiseless H158 ring pairs:
    /// `tests::paired_effects_of_the_detector_chain_and_the_defaults`).
    pub stamp_flux_fraction: f64,
    /// Smallest stamp side, pixels (32).
    pub stamp_min: usize,
    /// Largest stamp side in pixels; larger objects are dropped (roman_imsim: 256).
    pub stamp_max: usize,
    /// Side of each epoch's PSF stamp in native pixels (odd: the PSF centre on a pixel
    /// centre; 65).
    pub psf_stamp: usize,
    /// Draw each epoch's PSF image this many times finer than its pixels (1..=4): the PSF ⊗
    /// the epoch's native pixel (its footprint through the epoch's Jacobian) sampled at the
    /// centres of sub-pixels, with that finer Jacobian, on `psf_stamp × k` (made odd) pixels —
    /// the issue-14 remedy for undersampled PSFs. With 1 (native) metacal's `gauss` target
    /// cannot be derived for some J129 epochs (the aliased k-image of the undersampled PSF
    /// never falls below 1e-2 of its flux), which flags the object `METACAL_FAILURE`.
    pub psf_oversample: usize,
    /// Include the detector's inter-pixel capacitance in the epochs' PSF images (when IPC is
    /// on): the PSF ⊗ pixel ⊗ the IPC kernel, as a PSF estimated from the survey's own stars
    /// would be (default true). roman_imsim's PSF stamps left it out; measured on noiseless
    /// ring pairs (`tests::paired_effects_of_the_detector_chain_and_the_defaults`), IPC that the
    /// PSF model lacks moves m by about −2.8 % in H158 (the kernel adds Σ w d² ≈ 0.07 pixel²
    /// to the PSF's T, against galaxies of T ≈ 0.1 arcsec²); with it, by (1 ± 1)e-4.
    pub psf_includes_ipc: bool,
    /// Read the galaxies from this truth catalog (FITS table, see
    /// [`super::population::read_truth_catalog`]) instead of drawing them from the model.
    pub truth_catalog: Option<PathBuf>,
}

impl Default for HlisSpec {
    fn default() -> Self {
        Self {
            bands: HLIS_BANDS.to_vec(),
            population: PopulationSpec::default(),
            exposures: ExposureSpec::default(),
            detector: DetectorSpec::default(),
            stamp_flux_fraction: 0.995,
            stamp_min: 32,
            stamp_max: 256,
            psf_stamp: 65,
            psf_oversample: 2,
            psf_includes_ipc: true,
            truth_catalog: None,
        }
    }
}

fn cfg(field: &str, message: impl Into<String>) -> Error {
    Error::Config {
        field: format!("sim.hlis.{field}"),
        message: message.into(),
    }
}

impl HlisSpec {
    /// Checks every field; errors name the field as `sim.hlis.<path>`.
    ///
    /// # Errors
    /// [`Error::Config`] for the first invalid field.
    pub fn validate(&self) -> Result<()> {
        if self.bands.is_empty() {
            return Err(cfg("bands", "give at least one of J129, H158, F184"));
        }
        for (i, b) in self.bands.iter().enumerate() {
            if band_index(*b).is_none() {
                return Err(cfg(
                    "bands",
                    format!("{b:?} is not an HLIS weak-lensing band (J129, H158, F184)"),
                ));
            }
            if self.bands[..i].contains(b) {
                return Err(cfg("bands", format!("{b:?} is listed twice")));
            }
        }
        if !(self.stamp_flux_fraction > 0.5 && self.stamp_flux_fraction < 1.0) {
            return Err(cfg(
                "stamp_flux_fraction",
                format!("must be in (0.5, 1), got {}", self.stamp_flux_fraction),
            ));
        }
        if !(8..=self.stamp_max).contains(&self.stamp_min) {
            return Err(cfg(
                "stamp_min",
                format!("must be in 8..=stamp_max, got {}", self.stamp_min),
            ));
        }
        if !(16..=1024).contains(&self.stamp_max) {
            return Err(cfg(
                "stamp_max",
                format!("must be in 16..=1024, got {}", self.stamp_max),
            ));
        }
        if self.psf_stamp.is_multiple_of(2) || !(17..=257).contains(&self.psf_stamp) {
            return Err(cfg(
                "psf_stamp",
                format!("must be odd and in 17..=257, got {}", self.psf_stamp),
            ));
        }
        if !(1..=4).contains(&self.psf_oversample) {
            return Err(cfg(
                "psf_oversample",
                format!("must be in 1..=4, got {}", self.psf_oversample),
            ));
        }
        self.population
            .validate()
            .map_err(|e| prefix(e, "population"))?;
        self.exposures
            .validate()
            .map_err(|e| prefix(e, "exposures"))?;
        self.detector
            .validate()
            .map_err(|e| prefix(e, "detector"))?;
        if self.exposures.exptime != self.detector.exptime {
            return Err(cfg(
                "exposures.exptime",
                format!(
                    "{} s differs from sim.hlis.detector.exptime = {} s; give both the same",
                    self.exposures.exptime, self.detector.exptime
                ),
            ));
        }
        Ok(())
    }
}

/// Names a sub-spec's field as `sim.hlis.<part>.<field>` (the sub-specs name their fields
/// `exposure.visits`, `detector.exptime`, `hlis.population.snr_min`).
fn prefix(e: Error, part: &str) -> Error {
    match e {
        Error::Config { field, message } => {
            let bare = field
                .strip_prefix("hlis.")
                .unwrap_or(&field)
                .split_once('.')
                .map_or(field.as_str(), |(_, rest)| rest)
                .to_string();
            Error::Config {
                field: format!("sim.hlis.{part}.{bare}"),
                message,
            }
        }
        other => other,
    }
}

/// Electrons from an object of AB magnitude `mag` in `band` over the detector's exposure time.
fn electrons(h: &HlisSpec, mag: f64, band: Band) -> f64 {
    crate::render::mag_to_electrons(mag, band) * h.detector.exptime / ROMAN_EXPTIME
}

/// The exposure time [`crate::render::mag_to_electrons`] assumes (galsim.roman's 139.8 s).
const ROMAN_EXPTIME: f64 = 139.8;

/// Index of `b` in [`HLIS_BANDS`].
pub fn band_index(b: Band) -> Option<usize> {
    HLIS_BANDS.iter().position(|&x| x == b)
}

/// What a region needs for every object: its galaxies and each band's visits.
#[derive(Debug)]
pub struct RegionData {
    /// The galaxies (object `i` is galaxy `i`, or `i / 2` with ring twins).
    pub galaxies: Vec<GalaxyTruth>,
    /// Visits of each band of the spec, in `HlisSpec::bands` order.
    pub visits: Vec<Vec<Visit>>,
}

type RegionKey = (u64, u64, u32, String);

/// The region's galaxies and visits, drawn once per process (a small cache of the last
/// regions, since a worker measures a region's objects together).
///
/// # Errors
/// A truth catalog that cannot be read (the error names the file), or fewer galaxies in it
/// than the job asks for.
pub fn region_data(
    h: &HlisSpec,
    seed: u64,
    region: u64,
    n_galaxies: u32,
) -> Result<Arc<RegionData>> {
    static CACHE: Mutex<Vec<(RegionKey, Arc<RegionData>)>> = Mutex::new(Vec::new());
    let key: RegionKey = (
        seed,
        region,
        n_galaxies,
        serde_json::to_string(h).unwrap_or_default(),
    );
    if let Some(d) = CACHE
        .lock()
        .ok()
        .and_then(|c| c.iter().find(|(k, _)| *k == key).map(|(_, d)| d.clone()))
    {
        return Ok(d);
    }
    let galaxies = match &h.truth_catalog {
        Some(path) => {
            let all = population::read_truth_catalog(path)?;
            if all.len() < n_galaxies as usize {
                return Err(Error::InvalidInput(format!(
                    "{}: the truth catalog has {} galaxies, the job needs {n_galaxies} \
                     (lower objects_per_region)",
                    path.display(),
                    all.len()
                )));
            }
            all
        }
        None => draw_galaxies(&h.population, seed, region, n_galaxies as usize)?,
    };
    let visits = h
        .bands
        .iter()
        .map(|&b| exposure::region_visits(&h.exposures, b, seed, region))
        .collect::<Result<Vec<_>>>()?;
    let d = Arc::new(RegionData { galaxies, visits });
    if let Ok(mut c) = CACHE.lock() {
        if c.len() >= 4 {
            c.remove(0);
        }
        c.push((key, d.clone()));
    }
    Ok(d)
}

/// The first `n` galaxies of `region` that pass the pre-selection: candidates are drawn in
/// index order from their own streams ([`population::draw_candidate`]), so the list for `n` is
/// a prefix of the list for any larger `n`, and a galaxy's id is its candidate index.
///
/// # Errors
/// An invalid spec or region, or a selection so strict that 200 × `n` candidates do not
/// give `n` galaxies (the error says how many passed).
pub fn draw_galaxies(
    spec: &PopulationSpec,
    seed: u64,
    region: u64,
    n: usize,
) -> Result<Vec<GalaxyTruth>> {
    spec.validate()?;
    crate::sim::regions::check_region(region)?;
    let mut out = Vec::with_capacity(n);
    let limit = 200 * n as u64 + 1000;
    let mut i = 0u64;
    while out.len() < n {
        if i >= limit {
            return Err(Error::InvalidInput(format!(
                "region {region}: only {} of {limit} candidates pass the S/N > {} pre-selection; \
                 the job needs {n} (loosen sim.hlis.population or lower objects_per_region)",
                out.len(),
                spec.snr_min
            )));
        }
        let g = population::draw_candidate(spec, seed, region, i);
        if spec.selected(&g) {
            out.push(g);
        }
        i += 1;
    }
    Ok(out)
}

/// One rendered object: its observations (bands × epochs) and truth.
#[derive(Clone, Debug)]
pub struct HlisObject {
    /// One list of epochs per band that sees the object (bands without an epoch left out).
    pub obs: MultiBandObsList,
    /// Which band each entry of `obs.bands` is.
    pub bands: Vec<Band>,
    /// The epochs of each entry of `obs.bands` (SCA, position, WCS).
    pub epochs: Vec<Vec<Epoch>>,
    /// Truth values (magnitude, hlr and flux in H158 when simulated, else the first band).
    pub truth: Truth,
    /// Stamp side in pixels.
    pub stamp: usize,
    /// Whether the object is the 90°-rotated ring twin of `object − 1`.
    pub ring_twin: bool,
}

/// Why an object has no measurement (becomes the row's flag).
#[derive(Clone, Debug, PartialEq)]
pub enum Skip {
    /// Larger than `stamp_max`.
    TooLarge(usize),
    /// Off every SCA in every band.
    NoEpochs,
}

/// The galaxy of object `index` and whether it is a ring twin.
fn galaxy_of<'a>(
    sim: &crate::sim::SimSpec,
    d: &'a RegionData,
    index: u32,
) -> Result<(&'a GalaxyTruth, bool)> {
    let (gi, twin) = if sim.ring {
        ((index / 2) as usize, index % 2 == 1)
    } else {
        (index as usize, false)
    };
    d.galaxies.get(gi).map(|g| (g, twin)).ok_or_else(|| {
        Error::InvalidInput(format!(
            "object {index}: the region has {} galaxies",
            d.galaxies.len()
        ))
    })
}

/// Galaxies a job of `n_objects` objects needs.
pub fn galaxies_needed(sim: &crate::sim::SimSpec, n_objects: u32) -> u32 {
    if sim.ring {
        n_objects.div_ceil(2)
    } else {
        n_objects
    }
}

/// Renders object `index` of `region` in `realisation` (see the module docs).
///
/// `Ok(Err(skip))` when the object is not measurable (too large, off every SCA).
///
/// # Errors
/// An invalid spec or a rendering failure.
pub fn render_hlis_object(
    sim: &crate::sim::SimSpec,
    h: &HlisSpec,
    seed: u64,
    region: u64,
    realisation: u8,
    index: u32,
    n_objects: u32,
) -> Result<std::result::Result<HlisObject, Skip>> {
    let d = region_data(h, seed, region, galaxies_needed(sim, n_objects))?;
    let (gal, twin) = galaxy_of(sim, &d, index)?;
    let rotation = if twin {
        std::f64::consts::FRAC_PI_2
    } else {
        0.0
    };
    let gamma = crate::job::realisation_shear(realisation, sim.shear);
    let det = if sim.noise {
        h.detector.clone()
    } else {
        DetectorSpec::all_off()
    };
    // Each band's galaxy (unsheared) and its epochs.
    let mut bands = Vec::new();
    for (k, &band) in h.bands.iter().enumerate() {
        let ib = band_index(band).expect("validated");
        let flux = electrons(h, gal.mag[ib], band);
        let profile = gal.profile(ib, flux).rotate(rotation);
        let epochs = exposure::object_epochs(&h.exposures, &d.visits[k], gal.ra, gal.dec)?;
        if !epochs.is_empty() {
            let psfs = epochs
                .iter()
                .map(exposure::epoch_psf)
                .collect::<Result<Vec<_>>>()?;
            bands.push((band, profile, epochs, psfs));
        }
    }
    if bands.is_empty() {
        return Ok(Err(Skip::NoEpochs));
    }
    // One stamp for every band and epoch, the same in every realisation.
    let mut n = h.stamp_min;
    for (_, profile, _, psfs) in &bands {
        for s in [(sim.shear, 0.0), (0.0, sim.shear)] {
            let p = profile.clone().shear(s.0, s.1);
            let core = crate::profile::Profile::gaussian_sigma(psfs[0].sigma2().sqrt(), 1.0);
            match population::stamp_size(
                &p,
                &core,
                sim.pixel_scale,
                h.stamp_flux_fraction,
                h.stamp_max,
            ) {
                Some(m) => n = n.max(m),
                None => return Ok(Err(Skip::TooLarge(h.stamp_max))),
            }
        }
    }
    let c = (n as f64 - 1.0) / 2.0;
    let np = psf_stamp_side(h);
    let object_key = index as u64;
    let mut obs = MultiBandObsList::default();
    let mut out_bands = Vec::new();
    let mut out_epochs = Vec::new();
    for (band, profile, epochs, psfs) in bands {
        let gal_img = profile.shear(gamma.0, gamma.1);
        let mut list = Vec::with_capacity(epochs.len());
        for (e, psf) in epochs.iter().zip(&psfs) {
            let jac = e.jacobian.with_center(c + e.offset[0], c + e.offset[1]);
            // The knots' phases from separable tables (draw_fft's image to rounding).
            let signal = draw_fft_with(&[&gal_img], &[psf as &dyn KValue], n, n, &jac, true)?;
            let key = [region, object_key, band as u64, e.visit as u64];
            let mut rng = SfRng::for_key(seed, Purpose::PixelNoise, &key);
            let mut nrng = SfRng::for_key(seed, Purpose::MetacalNoise, &key);
            let x = detector::expose(&det, band, &signal, jac.area(), &mut rng, &mut nrng)?;
            let ipc = (h.psf_includes_ipc && det.ipc).then_some(&det.ipc_kernel);
            let (psf_img, pjac) =
                epoch_psf_image_with(psf, &e.jacobian, np, h.psf_oversample, ipc)?;
            let weight = usable_weight(x.weight, &det, band, jac.area());
            list.push(Observation::try_new(
                x.image,
                weight,
                Some(x.noise),
                Some(x.bmask),
                jac,
                PsfObs::new(psf_img, 1.0, pjac),
            )?);
        }
        obs.bands.push(list);
        out_bands.push(band);
        out_epochs.push(epochs);
    }
    let ib = out_bands.iter().position(|&b| b == Band::H158).unwrap_or(0);
    let tb = out_bands[ib];
    let flux = electrons(h, gal.mag[band_index(tb).expect("hlis band")], tb);
    let (s, co) = (2.0 * rotation).sin_cos();
    let truth = Truth {
        mag: gal.mag[band_index(tb).expect("hlis band")],
        hlr: gal.size_hlr(),
        g: [gal.g[0] * co - gal.g[1] * s, gal.g[0] * s + gal.g[1] * co],
        offset: out_epochs[ib][0].offset,
        flux,
    };
    Ok(Ok(HlisObject {
        obs,
        bands: out_bands,
        epochs: out_epochs,
        truth,
        stamp: n,
        ring_twin: twin,
    }))
}

/// Side of the epochs' PSF images in PSF-image pixels: `psf_stamp` native pixels, times
/// `psf_oversample`, made odd.
pub fn psf_stamp_side(h: &HlisSpec) -> usize {
    match h.psf_oversample.max(1) {
        1 => h.psf_stamp,
        k => (h.psf_stamp * k) | 1,
    }
}

/// An epoch's PSF image on an `n × n` stamp centred on its centre pixel, with its Jacobian:
/// `psf` ⊗ pixel through `jac` (k = 1), or `psf` ⊗ the native pixel's footprint (the unit box
/// mapped by `jac`) sampled `k` times finer, with `jac`'s derivatives divided by `k`.
///
/// # Errors
/// As [`draw_fft`].
pub fn epoch_psf_image(
    psf: &crate::roman::RomanPsf,
    jac: &crate::jacobian::Jacobian,
    n: usize,
    k: usize,
) -> Result<(crate::Image, crate::jacobian::Jacobian)> {
    epoch_psf_image_with(psf, jac, n, k, None)
}

/// [`epoch_psf_image`] convolved with the detector's IPC `kernel` on the epoch's native pixel
/// grid (rows y−1..y+1, columns x−1..x+1, as [`detector::ipc`] applies it; normalised
/// to unit sum) when given.
///
/// # Errors
/// As [`draw_fft`], and a kernel with a negative or non-finite entry.
pub fn epoch_psf_image_with(
    psf: &crate::roman::RomanPsf,
    jac: &crate::jacobian::Jacobian,
    n: usize,
    k: usize,
    ipc: Option<&[[f64; 3]; 3]>,
) -> Result<(crate::Image, crate::jacobian::Jacobian)> {
    let c = (n as f64 - 1.0) / 2.0;
    let ipc = ipc.map(|kern| IpcKernel::new(kern, jac)).transpose()?;
    let mut comps: Vec<&dyn KValue> = vec![psf];
    if let Some(i) = &ipc {
        comps.push(i);
    }
    if k <= 1 {
        let pjac = jac.with_center(c, c);
        return Ok((draw_fft(&comps, n, n, &pjac, true)?, pjac));
    }
    let kf = k as f64;
    let pjac = crate::jacobian::Jacobian::new(
        c,
        c,
        jac.dvdrow / kf,
        jac.dvdcol / kf,
        jac.dudrow / kf,
        jac.dudcol / kf,
    );
    let pixel = crate::profile::Profile::pixel(1.0).transform(jac.uv_matrix());
    comps.push(&pixel);
    let image = draw_fft(&comps, n, n, &pjac, false)?;
    Ok((image, pjac))
}

/// The IPC kernel as a profile: the weights at the world offsets of the neighbouring native
/// pixels. [`detector::ipc`] computes `out(x) = Σ_d w_d in(x + d)` (d in pixels), so
/// the PSF seen after IPC is `Σ_d w_d psf(x + J d)` and its transform `Σ_d w_d e^{+i k·J d}`.
struct IpcKernel {
    taps: Vec<(f64, [f64; 2])>,
}

impl IpcKernel {
    fn new(kernel: &[[f64; 3]; 3], jac: &crate::jacobian::Jacobian) -> Result<IpcKernel> {
        let k = detector::normalized_kernel(kernel)?;
        let mut taps = Vec::with_capacity(9);
        for (dy, row) in k.iter().enumerate() {
            for (dx, &w) in row.iter().enumerate() {
                let (dr, dc) = (dy as f64 - 1.0, dx as f64 - 1.0);
                let u = jac.dudcol * dc + jac.dudrow * dr;
                let v = jac.dvdcol * dc + jac.dvdrow * dr;
                taps.push((w, [u, v]));
            }
        }
        Ok(IpcKernel { taps })
    }
}

impl KValue for IpcKernel {
    fn kvalue(&self, ku: f64, kv: f64) -> num_complex::Complex64 {
        self.taps
            .iter()
            .map(|(w, d)| num_complex::Complex64::from_polar(*w, ku * d[0] + kv * d[1]))
            .sum()
    }
    fn flux(&self) -> f64 {
        1.0
    }
    fn maxk(&self) -> f64 {
        f64::INFINITY
    }
    fn stepk(&self) -> f64 {
        f64::INFINITY
    }
}

/// The weight map for the fits: the detector's inverse sky variance, or (noiseless images,
/// all noise switched off) a nominal weight from the band's sky level so that fits and
/// moments have a finite scale.
fn usable_weight(w: crate::Image, det: &DetectorSpec, band: Band, area: f64) -> crate::Image {
    if w.data().iter().any(|x| x.is_finite() && *x > 0.0) {
        return w;
    }
    let var = detector::sky_rate(band) * area * det.exptime.max(1.0) * 1e-6;
    let (nr, nc) = w.shape();
    crate::Image::filled(nr, nc, 1.0 / var)
}

#[cfg(test)]
mod tests;
