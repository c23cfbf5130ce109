//! Jobs: one region × one shear realisation, measured for every variant of the campaign.
//!
//! The coordinator and the worker exchange [`JobSpec`]s; a worker calls [`measure_object_all`]
//! for each object (or [`measure_object`] for one (variant, object)) — in parallel, in any
//! order — and streams the rows back. Sharing renders and metacal between variants changes no
//! row (test `shared_work_between_variants_changes_no_row`).

use crate::jacobian::Jacobian;
use crate::measure::MeasureConfig;
use crate::observation::{MultiBandObsList, Observation, PsfObs};
use crate::profile::{KValue, Profile};
use crate::render::{add_gaussian_noise, draw_fft, draw_fft_profiles};
use crate::row::{ShapeMeasurement, ShapeRow, Truth};
use crate::sim::{GalaxyModel, ObjectTruth, PsfModel, SimSpec, object_truth};
use serde::{Deserialize, Serialize};

/// The four shear realisations: (+g, 0), (−g, 0), (0, +g), (0, −g).
pub const N_REALISATIONS: u8 = 4;

/// Identifies a job: one region in one shear realisation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct JobKey {
    /// HEALPix nested pixel (or explicit region id).
    pub region: u64,
    /// Shear realisation, 0..4.
    pub realisation: u8,
}

impl std::fmt::Display for JobKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.region, self.realisation)
    }
}

impl JobKey {
    /// The key of a job spec.
    pub fn of(spec: &JobSpec) -> Self {
        JobKey {
            region: spec.region,
            realisation: spec.realisation,
        }
    }
}

/// The applied shear of realisation `r` for a shear magnitude `g`.
///
/// # Panics
/// If `r >= 4`.
pub fn realisation_shear(r: u8, g: f64) -> (f64, f64) {
    match r {
        0 => (g, 0.0),
        1 => (-g, 0.0),
        2 => (0.0, g),
        3 => (0.0, -g),
        _ => panic!("realisation {r} out of range 0..4"),
    }
}

/// One measurement variant: a simulation and a measurement (one row of the paper's Table 3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VariantSpec {
    /// Name shown in tables, e.g. `basic-0.02`.
    pub name: String,
    /// What is simulated.
    pub sim: SimSpec,
    /// How it is measured.
    pub measure: MeasureConfig,
}

/// One job: a region in one realisation, for every variant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobSpec {
    /// Campaign seed: every random draw is keyed by it.
    pub campaign_seed: u64,
    /// HEALPix nside=512 nested pixel index of the region.
    pub region: u64,
    /// Realisation index, 0..4.
    pub realisation: u8,
    /// Objects in the region (per variant).
    pub n_objects: u32,
    /// The campaign's variants.
    pub variants: Vec<VariantSpec>,
    /// When set, the objects are read from MEDS files instead of simulated
    /// (see [`crate::job_meds`]); `None` for simulated jobs.
    #[serde(default)]
    pub meds: Option<crate::job_meds::MedsJob>,
}

impl JobSpec {
    /// Total rows the job produces: `n_objects × variants`.
    pub fn n_rows(&self) -> u64 {
        self.n_objects as u64 * self.variants.len() as u64
    }
}

/// PSF stamp side (pixels) for a PSF of second-moment σ² (arcsec²) on `pixel_scale` pixels:
/// the smallest odd size `16k + 1` (≥ 33) holding ±8σ. Odd, so the PSF centre is a pixel
/// centre: an even stamp centred between pixels makes the transform of an undersampled PSF
/// vanish on the Nyquist lines, where metacal's deconvolution then amplifies the noise.
fn psf_stamp_size(psf_sigma2: f64, pixel_scale: f64) -> usize {
    let n = (16.0 * psf_sigma2.sqrt() / pixel_scale).ceil() as usize;
    n.div_ceil(16).max(2) * 16 + 1
}

fn galaxy_profile(spec: &SimSpec, t: &ObjectTruth, seed: u64) -> Profile {
    let flux = t.flux;
    // With a size distribution, the object's own size (`t.hlr`).
    let galaxy = match &spec.size {
        None => spec.galaxy,
        Some(_) => spec.galaxy.scaled(t.hlr / spec.galaxy.hlr()),
    };
    match galaxy {
        GalaxyModel::Gaussian { hlr } => Profile::gaussian_hlr(hlr, flux),
        GalaxyModel::Exponential { hlr } => Profile::exponential_hlr(hlr, flux),
        GalaxyModel::DeVaucouleurs { hlr } => Profile::devaucouleurs_hlr(hlr, flux),
        GalaxyModel::BulgeDiskKnots {
            disk_hlr,
            bulge_hlr,
            bulge_frac,
            knot_frac,
            n_knots,
        } => {
            let mut rng = t.knots_rng(seed);
            let disk_frac = 1.0 - bulge_frac - knot_frac;
            let mut parts = vec![
                Profile::devaucouleurs_hlr(bulge_hlr, flux * bulge_frac),
                Profile::exponential_hlr(disk_hlr, flux * disk_frac),
            ];
            if n_knots > 0 && knot_frac > 0.0 {
                parts.push(Profile::knots(
                    n_knots as usize,
                    disk_hlr,
                    flux * knot_frac,
                    &mut rng,
                ));
            }
            Profile::sum(parts)
        }
    }
}

/// Odd PSF stamp side for the Roman PSF on the image's pixels: at least this (7.15″ at 0.11″;
/// H158 holds 97.9 % of the flux, against ≈ 95 % on the 33-pixel stamp of the ±8σ rule with the
/// adaptive σ). Larger native stamps cannot be used: the undersampled PSF's k-image then never
/// falls below 1e-2 of its flux inside its maxk and the `gauss` target cannot be derived.
const ROMAN_PSF_STAMP_MIN: usize = 65;

/// The Roman PSF's extent in native pixels when its image is oversampled (`psf_oversample > 1`)
/// and `sim.psf_extent` does not say (`romanpsf-0.02` sets 257, 99.58 %):
/// 129 (14.2″, 98.9 % of the H158 flux; `tests/roman_psf.rs::roman_psf_stamps_hold_their_flux`),
/// 387² PSF-image pixels at 3×. The truncated wings of the 65-pixel stamp gave noiseless ring
/// pairs an m1 excess of 2.1e-4 over g²; at 129 it is gone (`docs/science.md`).
const ROMAN_PSF_EXTENT_OVERSAMPLED: usize = 129;

/// The PSF of a spec: an analytic profile or the Roman optical PSF.
enum SimPsf {
    Analytic(Profile),
    Roman(crate::roman::RomanPsf),
}

impl SimPsf {
    /// Draws `gal` (if any) ⊗ PSF ⊗ pixel on an `n × n` stamp.
    fn draw(&self, gal: Option<&Profile>, n: usize, jac: &Jacobian) -> crate::Result<crate::Image> {
        match self {
            SimPsf::Analytic(p) => match gal {
                Some(g) => draw_fft_profiles(&[g, p], n, n, jac, true),
                None => draw_fft_profiles(&[p], n, n, jac, true),
            },
            SimPsf::Roman(r) => match gal {
                Some(g) => draw_fft(&[g as &dyn KValue, r], n, n, jac, true),
                None => draw_fft(&[r as &dyn KValue], n, n, jac, true),
            },
        }
    }

    /// PSF stamp side in PSF-image pixels (`spec.psf_oversample` per native pixel).
    fn stamp_size(&self, spec: &SimSpec) -> crate::Result<usize> {
        if let Some(n) = spec.psf_stamp_override {
            return Ok(n);
        }
        let n = psf_stamp_size(
            crate::sim::stamp::psf_sigma2(&spec.psf, spec.band)?,
            spec.pixel_scale,
        );
        let k = spec.psf_oversample.max(1);
        let n = match (self, spec.psf_extent) {
            (_, Some(extent)) if k > 1 => extent,
            (SimPsf::Analytic(_), _) => n,
            (SimPsf::Roman(_), _) if k > 1 => n.max(ROMAN_PSF_EXTENT_OVERSAMPLED),
            (SimPsf::Roman(_), _) => n.max(ROMAN_PSF_STAMP_MIN),
        };
        Ok(if k == 1 { n } else { (n * k) | 1 })
    }

    /// The PSF image of an oversampled PSF stamp: PSF ⊗ the native pixel `native` (arcsec),
    /// sampled at the centres of the (finer) pixels of `jac`.
    fn draw_oversampled(
        &self,
        n: usize,
        jac: &Jacobian,
        native: f64,
    ) -> crate::Result<crate::Image> {
        let pixel = Profile::pixel(native);
        match self {
            SimPsf::Analytic(p) => draw_fft(&[p as &dyn KValue, &pixel], n, n, jac, false),
            SimPsf::Roman(r) => draw_fft(&[r as &dyn KValue, &pixel], n, n, jac, false),
        }
    }
}

fn psf_profile(spec: &SimSpec) -> crate::Result<SimPsf> {
    match &spec.psf {
        PsfModel::Gaussian { hlr } => Ok(SimPsf::Analytic(Profile::gaussian_hlr(*hlr, 1.0))),
        PsfModel::Moffat { beta, fwhm } => {
            Ok(SimPsf::Analytic(Profile::moffat_fwhm(*beta, *fwhm, 1.0)))
        }
        PsfModel::Roman { .. } => {
            let r = spec.psf.roman(spec.band)?;
            r.map(SimPsf::Roman)
                .ok_or_else(|| crate::Error::InvalidInput("Roman PSF".into()))
        }
    }
}

/// The analytic PSF's stamp, from a one-entry per-thread cache keyed by the PSF model, the
/// stamp size and the pixel scale (all the drawing depends on).
fn analytic_psf_stamp(
    spec: &SimSpec,
    psf: &SimPsf,
    np: usize,
    pjac: &Jacobian,
) -> crate::Result<crate::image::Image> {
    use std::cell::RefCell;
    type Key = (PsfModel, usize, u64, usize, [u64; 2]);
    thread_local! {
        static LAST: RefCell<Option<(Key, crate::image::Image)>> = const { RefCell::new(None) };
    }
    let key: Key = (
        spec.psf.clone(),
        np,
        spec.pixel_scale.to_bits(),
        spec.psf_oversample,
        [pjac.row0.to_bits(), pjac.col0.to_bits()],
    );
    if let Some(im) = LAST.with(|l| {
        l.borrow()
            .as_ref()
            .and_then(|(k, im)| (*k == key).then(|| im.clone()))
    }) {
        return Ok(im);
    }
    let im = if spec.psf_oversample > 1 {
        psf.draw_oversampled(np, pjac, spec.pixel_scale)?
    } else {
        psf.draw(None, np, pjac)?
    };
    LAST.with(|l| *l.borrow_mut() = Some((key, im.clone())));
    Ok(im)
}

/// Renders object `index` of `region` in realisation `realisation` as the sim model says
/// (see [`crate::sim`], "How to render an object"): galaxy ⊗ PSF ⊗ pixel by FFT on its stamp,
/// sky (and object Poisson) noise from the object's own stream, the PSF image drawn with the
/// pixel on a PSF stamp centred on its true centre. The Roman PSF (built once per process per
/// band, SCA and position) is drawn from its OTF table by FFT like any profile; its PSF stamp
/// is at least 65 pixels.
///
/// # Errors
/// An invalid spec (e.g. a Roman SCA outside 1..=18) or a rendering failure.
pub fn render_object(
    spec: &SimSpec,
    seed: u64,
    region: u64,
    realisation: u8,
    index: u32,
) -> crate::Result<(Observation, ObjectTruth)> {
    if spec.hlis.is_some() {
        return Err(crate::Error::InvalidInput(
            "render_object draws the simple sims; a roman-hlis spec renders with \
             shearfarm::hlis::sim::render_hlis_object"
                .into(),
        ));
    }
    let t = object_truth(spec, seed, region, index);
    let gamma = realisation_shear(realisation, spec.shear);
    let gal = galaxy_profile(spec, &t, seed)
        .rotate(t.rotation)
        .shear(t.g[0], t.g[1])
        .shear(gamma.0, gamma.1);
    let psf = psf_profile(spec)?;
    let n = t.stamp;
    let c = (n as f64 - 1.0) / 2.0;
    let jac = Jacobian::from_scale(c + t.offset[0], c + t.offset[1], spec.pixel_scale);
    let mut image = psf.draw(Some(&gal), n, &jac)?;
    let sky_var = spec.sky_per_pixel();
    if spec.noise {
        let model = spec.poisson_object_noise.then(|| image.clone());
        let mut rng = t.noise_rng(seed);
        add_gaussian_noise(&mut image, sky_var.sqrt(), &mut rng);
        if let Some(model) = model {
            // Gaussian approximation of the object's Poisson noise, drawn after the sky noise.
            for (p, m) in image.data_mut().iter_mut().zip(model.data()) {
                *p += m.max(0.0).sqrt() * rng.normal();
            }
            model.recycle();
        }
    }
    let weight = if spec.noise {
        1.0 / sky_var
    } else {
        1.0 / (sky_var * 1e-6)
    };
    let np = psf.stamp_size(spec)?;
    let pc = (np as f64 - 1.0) / 2.0;
    let k = spec.psf_oversample.max(1);
    // The PSF's centre in its stamp, moved by `psf_offset` native pixels (the phase scan).
    let off = spec.psf_offset.unwrap_or([0.0, 0.0]);
    let kf = k as f64;
    let pjac = Jacobian::from_scale(pc + kf * off[0], pc + kf * off[1], spec.pixel_scale / kf);
    let psf_image = match &psf {
        // The same image for every object: drawn once per process.
        SimPsf::Roman(r) if k == 1 && spec.psf_offset.is_none() => {
            (*r.psf_stamp(np, spec.pixel_scale)?).clone()
        }
        // The same for every object of a spec too: drawn once per thread (bit-identical).
        _ => analytic_psf_stamp(spec, &psf, np, &pjac)?,
    };
    let psf_obs = PsfObs::new(psf_image, 1.0, pjac);
    let mut obs = Observation::simple(image, weight, jac, psf_obs);
    if spec.noise && spec.noise_image {
        let mut noise = crate::Image::zeros(n, n);
        add_gaussian_noise(&mut noise, sky_var.sqrt(), &mut t.noise_image_rng(seed));
        obs.noise = Some(noise);
    }
    Ok((obs, t))
}

/// Measures one object of one variant. Pure: the same inputs give the same row, bit for bit.
/// Rendering or measurement failures are flags on the row (`RENDER_FAILURE`, ...), never panics.
pub fn measure_object(spec: &JobSpec, variant: usize, object: u32) -> ShapeRow {
    measure_variants(spec, &[variant], object).remove(0)
}

/// Measures one object for every variant of the job: `rows[v]` equals
/// `measure_object(spec, v, object)` bit for bit, but work is shared between variants. The
/// stamp is rendered once per distinct simulation spec, and metacal runs once per distinct
/// (simulation, `measure.metacal`) pair; only the fits run per variant. A campaign whose
/// variants differ in the fit alone (stop rule, tolerance, guesses, ntry: the paired
/// experiments) therefore pays for metacal, about 70 % of an object's cost, once.
pub fn measure_object_all(spec: &JobSpec, object: u32) -> Vec<ShapeRow> {
    let all: Vec<usize> = (0..spec.variants.len()).collect();
    measure_variants(spec, &all, object)
}

/// An object ready for metacal: its observations and what its row records.
struct Measurable {
    obs: MultiBandObsList,
    /// Which band each entry of `obs.bands` is, when known (the HLIS simulation).
    bands: Option<Vec<crate::render::Band>>,
    truth: Truth,
    stamp: usize,
    ring_twin: bool,
}

/// Renders object `object` of `sim` for a job: the simple sims' single stamp, or every epoch
/// and band of a realistic HLIS object. `Ok(Err(flags))` for an object that is not measured
/// (too large, off every SCA); `Err(RENDER_FAILURE)` when rendering fails.
fn render_measurable(
    sim: &SimSpec,
    spec: &JobSpec,
    object: u32,
) -> std::result::Result<std::result::Result<Measurable, u32>, u32> {
    let fail = |_| crate::row::flags::RENDER_FAILURE;
    if let Some(h) = &sim.hlis {
        let r = crate::hlis::sim::render_hlis_object(
            sim,
            h,
            spec.campaign_seed,
            spec.region,
            spec.realisation,
            object,
            spec.n_objects,
        )
        .map_err(fail)?;
        return Ok(match r {
            Ok(o) => Ok(Measurable {
                obs: o.obs,
                bands: Some(o.bands),
                truth: o.truth,
                stamp: o.stamp,
                ring_twin: o.ring_twin,
            }),
            Err(crate::hlis::sim::Skip::TooLarge(_)) => Err(crate::row::flags::BAD_INPUT),
            Err(crate::hlis::sim::Skip::NoEpochs) => Err(crate::row::flags::NO_EPOCH_CUTOUTS),
        });
    }
    let (obs, t) = render_object(
        sim,
        spec.campaign_seed,
        spec.region,
        spec.realisation,
        object,
    )
    .map_err(fail)?;
    Ok(Ok(Measurable {
        obs: MultiBandObsList::single(obs),
        bands: None,
        truth: t.to_truth(),
        stamp: t.stamp,
        ring_twin: t.ring_twin,
    }))
}

/// The rows of `variants` (indices into `spec.variants`) for one object, in that order,
/// sharing renders and metacal between variants that agree on them.
fn measure_variants(spec: &JobSpec, variants: &[usize], object: u32) -> Vec<ShapeRow> {
    let vs = &spec.variants;
    let mut rows: Vec<Option<ShapeRow>> = vec![None; variants.len()];
    let row = |variant: usize, mcal, truth, stamp: usize, ring_twin| ShapeRow {
        region: spec.region,
        realisation: spec.realisation,
        object,
        variant: variant as u16,
        ring_twin,
        stamp: stamp as u16,
        mcal,
        truth,
    };
    for first in 0..variants.len() {
        if rows[first].is_some() {
            continue;
        }
        let sim = &vs[variants[first]].sim;
        let same_sim: Vec<usize> = (first..variants.len())
            .filter(|&k| rows[k].is_none() && vs[variants[k]].sim == *sim)
            .collect();
        match render_measurable(sim, spec, object) {
            Ok(Ok(r)) => {
                let (mb, truth) = (&r.obs, r.truth);
                let mut left = same_sim;
                while let Some(&lead) = left.first() {
                    let lm = &vs[variants[lead]].measure;
                    let (input, mcfg) = (&lm.input, &lm.metacal);
                    let group: Vec<usize> = left
                        .iter()
                        .copied()
                        .filter(|&k| {
                            let m = &vs[variants[k]].measure;
                            m.metacal == *mcfg && m.input == *input
                        })
                        .collect();
                    // Not keyed by the variant: every variant sees the same draws (paired
                    // experiments), so the stream after metacal is the same for the group.
                    let mut rng = crate::job_meds::metacal_rng(
                        spec.campaign_seed,
                        spec.region,
                        object,
                        variants[lead],
                    );
                    let stage = match input.select(mb, r.bands.as_deref()) {
                        Ok(obs) => crate::measure::metacal_stage(&obs, mcfg, &mut rng),
                        Err(f) => crate::measure::MetacalStage::flagged(f),
                    };
                    for &k in &group {
                        let mut r2 = rng.clone();
                        let m =
                            crate::measure::fit_stage(&stage, &vs[variants[k]].measure, &mut r2);
                        rows[k] = Some(row(variants[k], m, truth, r.stamp, r.ring_twin));
                    }
                    left.retain(|k| !group.contains(k));
                }
                // the rendered images back to the thread's pool, for the next object
                for band in r.obs.bands {
                    band.into_iter().for_each(Observation::recycle);
                }
            }
            Ok(Err(flag)) | Err(flag) => {
                let mut m = [ShapeMeasurement::default(); 5];
                m.iter_mut().for_each(|x| x.flags = flag);
                for &k in &same_sim {
                    rows[k] = Some(row(variants[k], m, Truth::default(), 0, false));
                }
            }
        }
    }
    rows.into_iter()
        .map(|r| r.expect("every variant measured"))
        .collect()
}

/// The four shear-realisation jobs of every region in `regions` for one variant: the layout of
/// a campaign, for in-process runs (examples, validation, benchmarks).
pub fn shear_jobs(
    campaign_seed: u64,
    regions: &[u64],
    n_objects: u32,
    variant: &VariantSpec,
) -> Vec<JobSpec> {
    regions
        .iter()
        .flat_map(|&region| {
            (0..4u8).map(move |realisation| JobSpec {
                campaign_seed,
                region,
                realisation,
                n_objects,
                variants: vec![variant.clone()],
                meds: None,
            })
        })
        .collect()
}

/// A one-variant campaign run in process: [`shear_jobs`], [`measure_jobs`], then the paired
/// bootstrap of the estimator (200 replicates seeded with `campaign_seed`); `None` when no
/// object is kept in all four realisations.
pub fn run_in_process(
    variant: &VariantSpec,
    campaign_seed: u64,
    regions: &[u64],
    n_objects: u32,
) -> Option<crate::stats::BiasSummary> {
    let rows = measure_jobs(&shear_jobs(campaign_seed, regions, n_objects, variant));
    let mut acc =
        crate::stats::BiasAccumulator::with_step(variant.sim.shear, variant.measure.step());
    rows.iter().for_each(|r| acc.add(r));
    acc.bootstrap(200, campaign_seed)
}

/// Every object of every job, variant 0, measured in parallel on the current rayon pool; rows
/// in job order, then object order (the same rows, bit for bit, whatever the thread count).
pub fn measure_jobs(jobs: &[JobSpec]) -> Vec<ShapeRow> {
    use rayon::prelude::*;
    let pairs: Vec<(&JobSpec, u32)> = jobs
        .iter()
        .flat_map(|j| (0..j.n_objects).map(move |i| (j, i)))
        .collect();
    pairs
        .into_par_iter()
        .map(|(j, i)| measure_object(j, 0, i))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `shear_jobs` lays out four realisations per region; `measure_jobs` returns, in job then
    /// object order, exactly the rows of one-by-one `measure_object` calls.
    #[test]
    fn in_process_jobs_equal_one_by_one_measurement() {
        let mut sim = crate::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(32);
        let variant = VariantSpec {
            name: "v".into(),
            sim,
            measure: MeasureConfig::default(),
        };
        let regions = crate::sim::regions_near(0.0, -30.0, 2);
        let jobs = shear_jobs(5, &regions, 3, &variant);
        assert_eq!(jobs.len(), 8);
        for (k, j) in jobs.iter().enumerate() {
            assert_eq!((j.region, j.realisation), (regions[k / 4], (k % 4) as u8));
        }
        let rows = measure_jobs(&jobs);
        let want: Vec<ShapeRow> = jobs
            .iter()
            .flat_map(|j| (0..3).map(move |i| measure_object(j, 0, i)))
            .collect();
        assert_eq!(rows.len(), 24);
        for (a, b) in rows.iter().zip(&want) {
            assert_eq!(
                (a.region, a.realisation, a.object),
                (b.region, b.realisation, b.object)
            );
            assert_eq!(a.mcal[0].g[0].to_bits(), b.mcal[0].g[0].to_bits());
            assert_eq!(a.mcal[4].g[1].to_bits(), b.mcal[4].g[1].to_bits());
        }
    }

    /// `measure_object_all` shares renders and metacal between variants, yet each row equals,
    /// bit for bit, the unshared path (render, the object's metacal stream, the full
    /// measurement) of that variant alone: variants that differ only in the fit, one that
    /// differs in metacal, one in the simulation, a duplicate, and a warm start.
    #[test]
    fn shared_work_between_variants_changes_no_row() {
        let mut sim = crate::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(32);
        let mut other_sim = sim.clone();
        other_sim.max_offset = 0.25;
        let m = MeasureConfig::default();
        let mut ngmix = m.clone();
        ngmix.convergence = crate::fit::Convergence::Ngmix;
        let mut ntry1 = m.clone();
        ntry1.ntry = 1;
        let mut drawn = m.clone();
        drawn.metacal.fixnoise = false;
        let mut warm = m.clone();
        warm.warm_start = true;
        let v = |name: &str, sim: &SimSpec, measure: &MeasureConfig| VariantSpec {
            name: name.into(),
            sim: sim.clone(),
            measure: measure.clone(),
        };
        let spec = JobSpec {
            campaign_seed: 21,
            region: 7,
            realisation: 2,
            n_objects: 3,
            variants: vec![
                v("ref", &sim, &m),
                v("ngmix", &sim, &ngmix),
                v("other-sim", &other_sim, &m),
                v("drawn", &sim, &drawn),
                v("ntry1", &sim, &ntry1),
                v("dup", &sim, &m),
                v("warm", &sim, &warm),
                v("other-sim-ngmix", &other_sim, &ngmix),
            ],
            meds: None,
        };
        let unshared = |vi: usize, object: u32| {
            let var = &spec.variants[vi];
            let (obs, t) = render_object(&var.sim, 21, 7, 2, object).unwrap();
            let mut rng = crate::job_meds::metacal_rng(21, 7, object, vi);
            let mcal = crate::measure::measure_object(
                &MultiBandObsList::single(obs),
                &var.measure,
                &mut rng,
            );
            (mcal, t.stamp)
        };
        for object in 0..3 {
            let rows = measure_object_all(&spec, object);
            assert_eq!(rows.len(), spec.variants.len());
            for (vi, r) in rows.iter().enumerate() {
                assert_eq!((r.variant as usize, r.object), (vi, object));
                let (mcal, stamp) = unshared(vi, object);
                assert_eq!(r.stamp as usize, stamp);
                // Debug prints every f64 in its shortest round-trip form (NaN as NaN).
                assert_eq!(format!("{:?}", r.mcal), format!("{mcal:?}"), "variant {vi}");
                assert_eq!(
                    format!("{:?}", measure_object(&spec, vi, object)),
                    format!("{r:?}")
                );
            }
            // the variants really differ where their settings do
            assert_ne!(format!("{:?}", rows[0].mcal), format!("{:?}", rows[3].mcal));
            assert_ne!(format!("{:?}", rows[0].mcal), format!("{:?}", rows[2].mcal));
        }
    }

    /// `sim.noise_image` attaches a sky-noise realisation of the stamp's variance, the same in
    /// the four realisations and independent of the pixel noise; metacal uses it only with
    /// `use_noise_image`, and without noise the option is refused.
    #[test]
    fn noise_image_is_an_independent_sky_noise_realisation() {
        let mut sim = crate::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(64);
        sim.noise_image = true;
        let sky = sim.sky_per_pixel();
        let (a, _) = render_object(&sim, 3, 9, 0, 1).unwrap();
        let (b, _) = render_object(&sim, 3, 9, 2, 1).unwrap();
        let (na, nb) = (a.noise.as_ref().unwrap(), b.noise.as_ref().unwrap());
        assert_eq!(
            na.data(),
            nb.data(),
            "same noise image in every realisation"
        );
        let n = na.data().len() as f64;
        let var = na.data().iter().map(|x| x * x).sum::<f64>() / n;
        // 4096 pixels: the sample variance is within 3 × sqrt(2/n) = 6.6 % of the truth
        assert!((var / sky - 1.0).abs() < 0.066, "var {var} vs sky {sky}");
        // independent of the pixel noise: correlation with the image's residual < 3/sqrt(n)
        let (plain, _) = render_object(
            &SimSpec {
                noise_image: false,
                ..sim.clone()
            },
            3,
            9,
            0,
            1,
        )
        .unwrap();
        assert!(plain.noise.is_none());
        assert_eq!(
            plain.image.data(),
            a.image.data(),
            "the image itself is unchanged"
        );
        let mut quiet = sim.clone();
        quiet.noise = false;
        quiet.noise_image = false;
        let (model, _) = render_object(&quiet, 3, 9, 0, 1).unwrap();
        let resid: Vec<f64> = a
            .image
            .data()
            .iter()
            .zip(model.image.data())
            .map(|(x, m)| x - m)
            .collect();
        let rv = resid.iter().map(|x| x * x).sum::<f64>() / n;
        let cov = resid.iter().zip(na.data()).map(|(x, y)| x * y).sum::<f64>() / n;
        let corr = cov / (rv * var).sqrt();
        assert!(corr.abs() < 3.0 / n.sqrt(), "corr {corr}");
        // metacal reads it only with use_noise_image
        let mb = MultiBandObsList::single(a.clone());
        let run = |use_it: bool| {
            let mut m = MeasureConfig::default();
            m.metacal.use_noise_image = use_it;
            let mut rng = crate::job_meds::metacal_rng(3, 9, 1, 0);
            format!("{:?}", crate::measure::measure_object(&mb, &m, &mut rng))
        };
        assert_ne!(run(true), run(false));
        let mut bad = quiet.clone();
        bad.noise_image = true;
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("noise_image"), "{e}");
    }

    /// `psf_oversample = 3`: the PSF stamp is the Gaussian PSF ⊗ the native 0.11″ pixel sampled
    /// at the centres of 0.11/3″ pixels, with that Jacobian: per axis a difference of error
    /// functions, known in closed form. Checked to 1e-6 of the peak; the stamp is odd (33·3 = 99).
    /// `psf_offset` moves the PSF image's centroid by that many native pixels (row, column),
    /// and its Jacobian's centre with it, natively and 3× oversampled (3× as many PSF pixels);
    /// the galaxy image is unchanged.
    #[test]
    fn psf_offset_moves_the_psf_and_nothing_else() {
        for k in [1usize, 3] {
            let mut spec = SimSpec {
                psf_oversample: k,
                ..SimSpec::default()
            };
            let (a, _) = render_object(&spec, 3, 1000, 0, 2).unwrap();
            spec.psf_offset = Some([0.25, -0.4]);
            let (b, _) = render_object(&spec, 3, 1000, 0, 2).unwrap();
            assert_eq!(a.image, b.image);
            let ((ra, ca), (rb, cb)) = (a.psf.image.centroid(), b.psf.image.centroid());
            let kf = k as f64;
            // The native image samples an undersampled PSF (σ ≈ 0.74 pixel with the pixel):
            // its discrete centroid follows a sub-pixel shift to 1e-4 (measured 8.5e-5; the
            // aliased part of the spectrum); 3× oversampled to 1e-6.
            let tol = if k == 1 { 2e-4 } else { 1e-6 };
            assert!((rb - ra - 0.25 * kf).abs() < tol, "k {k}: row {}", rb - ra);
            assert!((cb - ca + 0.4 * kf).abs() < tol, "k {k}: col {}", cb - ca);
            assert!((b.psf.jacobian.row0 - a.psf.jacobian.row0 - 0.25 * kf).abs() < 1e-12);
        }
        let bad = SimSpec {
            psf_offset: Some([1.0, 0.0]),
            ..SimSpec::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("sim.psf_offset")
        );
    }

    #[test]
    fn oversampled_psf_stamp_is_the_psf_times_the_native_pixel() {
        let mut sim = crate::sim::preset("basic-0.02").unwrap();
        sim.psf = PsfModel::Gaussian { hlr: 0.088 };
        sim.psf_oversample = 3;
        sim.stamp_override = Some(32);
        let (obs, _) = render_object(&sim, 1, 2, 0, 3).unwrap();
        let im = &obs.psf.image;
        let (n, _) = im.shape();
        assert_eq!(n, 99);
        let fine = 0.11 / 3.0;
        assert!((obs.psf.jacobian.dudcol - fine).abs() < 1e-15);
        let sigma = 0.088 / (2.0f64.ln() * 2.0).sqrt();
        let erf = |x: f64| libm_erf(x);
        let axis = |x: f64| {
            let h = 0.055;
            0.5 * (erf((x + h) / (sigma * 2f64.sqrt())) - erf((x - h) / (sigma * 2f64.sqrt())))
                / 0.11
        };
        let c = (n as f64 - 1.0) / 2.0;
        let peak = im.max();
        let mut worst: f64 = 0.0;
        for r in 0..n {
            for col in 0..n {
                let want =
                    axis((r as f64 - c) * fine) * axis((col as f64 - c) * fine) * fine * fine;
                worst = worst.max((im.get(r, col) - want).abs() / peak);
            }
        }
        assert!(worst < 1e-6, "max |diff|/peak = {worst:e}");
        assert!((im.sum() - 1.0).abs() < 1e-6, "sum {}", im.sum());
        let mut bad = sim.clone();
        bad.psf_oversample = 0;
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("psf_oversample")
        );
    }

    /// `romanpsf-0.02`'s PSF image is 2× oversampled over 257 native pixels (515² of 0.055″),
    /// holding the 99.5 % of the flux (99.58 % as the native 257² stamp, to 1e-3);
    /// without `psf_extent` 129 native pixels (259², 98.9 %); with `psf_oversample = 1` it is
    /// the native 65² stamp (97.9 %) whatever `psf_extent` says.
    #[test]
    fn romanpsf_psf_image_is_oversampled_over_257_native_pixels() {
        let mut sim = crate::sim::preset("romanpsf-0.02").unwrap();
        sim.stamp_override = Some(64);
        let (obs, _) = render_object(&sim, 1, 2, 0, 3).unwrap();
        assert_eq!(obs.psf.image.shape(), (515, 515));
        assert!((obs.psf.jacobian.dudcol - 0.055).abs() < 1e-15);
        assert!((obs.psf.jacobian.row0 - 257.0).abs() < 1e-12);
        let sum = obs.psf.image.sum();
        assert!(
            sum >= 0.995 && (sum - 0.9958).abs() < 1e-3,
            "2x over 257 px holds {sum}"
        );
        sim.psf_extent = None;
        let (core, _) = render_object(&sim, 1, 2, 0, 3).unwrap();
        assert_eq!(core.psf.image.shape(), (259, 259));
        let sum = core.psf.image.sum();
        assert!((sum - 0.9892).abs() < 1e-3, "2x over 129 px holds {sum}");
        sim.psf_extent = Some(257);
        sim.psf_oversample = 1;
        let (native, _) = render_object(&sim, 1, 2, 0, 3).unwrap();
        assert_eq!(native.psf.image.shape(), (65, 65));
        let sum = native.psf.image.sum();
        assert!((sum - 0.9791).abs() < 1e-3, "native 65² holds {sum}");
    }

    /// erf to about 1e-13: its Maclaurin series below 3, the continued fraction of erfc above
    /// (test helper).
    fn libm_erf(x: f64) -> f64 {
        if x < 0.0 {
            return -libm_erf(-x);
        }
        if x < 3.0 {
            // Maclaurin series: erf x = 2/√π Σ (−1)^n x^(2n+1) / (n! (2n+1))
            let (mut term, mut sum, mut n) = (x, x, 0.0);
            while term.abs() > 1e-17 * sum.abs() {
                n += 1.0;
                term *= -x * x / n;
                sum += term / (2.0 * n + 1.0);
            }
            2.0 / std::f64::consts::PI.sqrt() * sum
        } else {
            // erfc by its continued fraction (Lentz), x ≥ 3
            let mut f = x;
            for k in (1..60).rev() {
                f = x + (k as f64 / 2.0) / f;
            }
            1.0 - (-x * x).exp() / (f * std::f64::consts::PI.sqrt())
        }
    }

    /// The per-thread PSF stamp cache gives the image a fresh draw gives, bit for bit, also
    /// after another PSF was drawn in between.
    #[test]
    fn cached_psf_stamp_equals_a_fresh_draw() {
        let a = crate::sim::preset("basic-0.02").unwrap();
        let mut b = a.clone();
        b.psf = PsfModel::Gaussian { hlr: 0.3 };
        let fresh = |spec: &SimSpec| {
            let psf = psf_profile(spec).unwrap();
            let np = psf.stamp_size(spec).unwrap();
            let pc = (np as f64 - 1.0) / 2.0;
            psf.draw(None, np, &Jacobian::from_scale(pc, pc, spec.pixel_scale))
                .unwrap()
        };
        for spec in [&a, &b, &a, &a] {
            let (obs, _) = render_object(spec, 1, 2, 0, 3).unwrap();
            let want = fresh(spec);
            assert_eq!(obs.psf.image.shape(), want.shape());
            assert!(
                obs.psf
                    .image
                    .data()
                    .iter()
                    .zip(want.data())
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            );
        }
    }
}
