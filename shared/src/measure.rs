//! Measuring one object: metacal, then PSF and galaxy fits, for every metacal type.
//!
//! The default is the paper's measurement (Yamamoto et al., Sec. 4.2 and Table 4): ngmix-style
//! metacal with step 0.01, the round Gaussian `gauss` target, noise symmetrisation, a
//! one-Gaussian PSF model and a `gauss` galaxy model fitted by Levenberg–Marquardt with the
//! paper's priors. Adaptive moments is the fast alternative.
//!
//! ## The PSF model of the metacal images
//! For the round-Gaussian targets the metacal PSF image *is* a point-sampled Gaussian with
//! σ = `target_sigma` and flux = Σ(PSF image) (see `metacal-ngmix.md` §1.5), so a one-Gaussian
//! fit recovers it exactly. By default ([`PsfModel::Target`]) the model is taken from the
//! target directly instead of being fitted; [`PsfModel::Fit`] runs the LM fit as ngmix does.
//! The test `psf_target_equals_fit` shows the two agree to 1e-6 in the measured shapes.
//! With `metacal.psf_noise` on, the PSF images carry noise and only `Fit` is meaningful.

use crate::fit::{self, GMix, Priors};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::metacal::{self, MetacalConfig};
use crate::observation::{MultiBandObsList, Observation};
use crate::rng::SfRng;
use crate::row::{ShapeMeasurement, flags};
use serde::{Deserialize, Serialize};

/// Which shape measurement runs on each metacal image.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// One-Gaussian PSF and `gauss` galaxy LM fit with the paper's priors (default).
    #[default]
    LmGauss,
    /// Adaptive moments (faster; g from the adaptive-moment e, T post-PSF).
    Admom,
}

/// Where the PSF model of each metacal image comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PsfModel {
    /// The metacal target Gaussian itself (exact for `gauss`/`azgauss`; no fit).
    #[default]
    Target,
    /// A one-Gaussian LM fit to the metacal PSF image (ngmix's PSF runner).
    Fit,
}

/// Measurement configuration (one per campaign variant).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeasureConfig {
    /// Shape method.
    pub method: Method,
    /// Metacal settings (step, target recipe, noise symmetrisation).
    pub metacal: MetacalConfig,
    /// PSF model of the metacal images.
    pub psf_model: PsfModel,
    /// Priors of the galaxy fit (`None` in TOML is not expressible: use `use_priors = false`).
    pub priors: Priors,
    /// Whether the galaxy fit uses `priors`.
    pub use_priors: bool,
    /// Fit attempts with fresh guesses.
    pub ntry: u32,
    /// Start the galaxy fits of the four sheared types at the noshear solution (about half
    /// the LM evaluations). Default **false**. With a tolerance rule a fit that stops short
    /// stops on the side of its start: on 2000 noisy basic-0.02 objects the warm start moved
    /// m1 from (−1.25 ± 1.64) % to (2.64 ± 0.60) % under `ngmix` tolerances. With `tight` the
    /// start moves almost every fit by < 1e-6 in g (test
    /// `tight_convergence_makes_the_start_irrelevant`), but a paired run on 1e4 objects still
    /// gave Δm2 = (+7.9 ± 3.5)e-4 (docs/science.md; likely the non-smooth χ² < 25 model cut).
    pub warm_start: bool,
    /// When the galaxy fit's LM stops: `tight` (default; the Newton-decrement rule, the fit's
    /// own minimum whatever the start), `tight-secant` (the same stop, quasi-Newton steps near
    /// the minimum), `minpack` (MINPACK's `lmder`, what ngmix runs) or `ngmix` (the first
    /// wave's MINPACK-like rule). See [`fit::Convergence`].
    pub convergence: fit::Convergence,
    /// `ftol = xtol` of the `minpack` and `ngmix` rules (ngmix's default 1e-5; the paper's
    /// code used 5e-5). Ignored by `tight`.
    pub lm_tol: f64,
    /// Where each metacal type's galaxy-fit guess (T and flux) comes from: `own` (default;
    /// each type's own image, as ngmix's bootstrapper guesses each type afresh) or `noshear`
    /// (all five from the noshear image: the first wave's rule, a partial warm start).
    pub guess: GuessRule,
    /// Which bands and epochs are measured, and whether each band is coadded first
    /// (`[variants.measure.input]`; default: every band and epoch as rendered or read).
    pub input: crate::input::InputSpec,
}

/// Source of the galaxy fit's T and flux guess per metacal type ([`MeasureConfig::guess`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GuessRule {
    /// Each type from its own image (Gaussian-weighted moments and pixel sum).
    #[default]
    Own,
    /// Every type from the noshear image.
    Noshear,
}

impl Default for MeasureConfig {
    fn default() -> Self {
        Self {
            method: Method::LmGauss,
            metacal: MetacalConfig::default(),
            psf_model: PsfModel::Target,
            priors: Priors::default(),
            use_priors: true,
            ntry: 2,
            warm_start: false,
            convergence: fit::Convergence::Tight,
            lm_tol: 1e-5,
            guess: GuessRule::Own,
            input: crate::input::InputSpec::default(),
        }
    }
}

impl MeasureConfig {
    /// The metacal shear step.
    pub fn step(&self) -> f64 {
        self.metacal.step
    }

    /// Checks the configuration; errors name the field.
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |field: &str, message: &str| {
            Err(crate::Error::Config {
                field: field.into(),
                message: message.into(),
            })
        };
        if !(self.metacal.step > 0.0 && self.metacal.step < 0.2) {
            return bad(
                "measure.metacal.step",
                "must be in (0, 0.2); ngmix uses 0.01",
            );
        }
        if !(1.0..=4.0).contains(&self.metacal.target_scale) {
            return bad(
                "measure.metacal.target_scale",
                "must be in [1, 4]; 1 is ngmix's target, 1.2-1.6 the remedy for galaxies of the PSF's size",
            );
        }
        if self.ntry == 0 {
            return bad("measure.ntry", "must be at least 1");
        }
        if !(self.lm_tol > 0.0 && self.lm_tol < 1.0) {
            return bad(
                "measure.lm_tol",
                "must be in (0, 1); ngmix uses 1e-5, the paper's code 5e-5",
            );
        }
        if self.metacal.psf_noise && self.psf_model == PsfModel::Target {
            return bad(
                "measure.psf_model",
                "'target' needs metacal.psf_noise = false (noisy PSF images must be fitted)",
            );
        }
        self.input.validate()
    }
}

/// Measures all five metacal types of one object. Failures are flags on the measurements,
/// never panics: a metacal failure flags every type with `METACAL_FAILURE`.
///
/// This is [`metacal_stage`] followed by [`fit_stage`] on the same random stream; variants of a
/// campaign that differ only in the fit share the first (see `shearfarm::job::measure_object_all`).
pub fn measure_object(
    obs: &MultiBandObsList,
    cfg: &MeasureConfig,
    rng: &mut SfRng,
) -> [ShapeMeasurement; 5] {
    // Band names are unknown here (MEDS files, simple sims): `input.bands` flags BAD_INPUT.
    let stage = match cfg.input.select(obs, None) {
        Ok(obs) => metacal_stage(&obs, &cfg.metacal, rng),
        Err(f) => MetacalStage::flagged(f),
    };
    fit_stage(&stage, cfg, rng)
}

/// What metacal made of one object: the five types' observations and each epoch's target σ
/// (band × epoch), or the flags every type gets when there is nothing to fit.
#[derive(Clone, Debug)]
pub struct MetacalStage(std::result::Result<MetacalImages, u32>);

impl MetacalStage {
    /// A stage with nothing to fit: every type gets `flags`.
    pub fn flagged(flags: u32) -> Self {
        MetacalStage(Err(flags))
    }
}

thread_local! {
    /// The lists of the last stage dropped on this thread, emptied, for the next one (its
    /// images went back to the thread's pool).
    static SPARE_IMAGES: std::cell::Cell<Option<MetacalImages>> = const { std::cell::Cell::new(None) };
}

impl Drop for MetacalStage {
    /// Gives the images' buffers and the (emptied) lists back to this thread for the next
    /// object: the per-object path allocates none of them once warm.
    fn drop(&mut self) {
        if let Ok((types, sigmas)) = &mut self.0 {
            for mbl in types.iter_mut() {
                for band in &mut mbl.bands {
                    band.drain(..).for_each(Observation::recycle);
                }
            }
            sigmas.iter_mut().for_each(Vec::clear);
            SPARE_IMAGES.set(Some((std::mem::take(types), std::mem::take(sigmas))));
        }
    }
}

/// The five metacal types' observations and each epoch's target σ (band × epoch).
type MetacalImages = ([MultiBandObsList; 5], Vec<Vec<f64>>);

/// The metacal images of one object under `cfg`, drawing the noise-symmetrisation images from
/// `rng`. Empty input flags `BAD_INPUT`; a metacal error flags `METACAL_FAILURE` (and the bits
/// that name its cause).
pub fn metacal_stage(obs: &MultiBandObsList, cfg: &MetacalConfig, rng: &mut SfRng) -> MetacalStage {
    if obs.nband() == 0 || obs.iter().next().is_none() {
        return MetacalStage(Err(flags::BAD_INPUT));
    }
    MetacalStage(metacal_with_sigmas(obs, cfg, rng).map_err(|e| metacal_error_flag(&e)))
}

/// Fits the five metacal types of `stage` with the fit settings of `cfg` (its `metacal` table
/// must be the one `stage` was made with), drawing the fits' randomised guesses from `rng`.
pub fn fit_stage(
    stage: &MetacalStage,
    cfg: &MeasureConfig,
    rng: &mut SfRng,
) -> [ShapeMeasurement; 5] {
    let (types, sigmas) = match &stage.0 {
        Ok(x) => x,
        Err(f) => {
            let mut m = [ShapeMeasurement::default(); 5];
            for x in &mut m {
                x.flags = *f;
                x.g = [f64::NAN; 2];
            }
            return m;
        }
    };
    let guesses = type_guesses(types, cfg.guess);
    let mut out = [ShapeMeasurement::default(); 5];
    // With `warm_start` the sheared types start their galaxy fit at the noshear solution (see
    // `fit::fit_gauss_from`); noshear is fitted first from the randomised guesses.
    let mut start: Option<Vec<f64>> = None;
    for (t, mb) in types.iter().enumerate() {
        out[t] = match cfg.method {
            Method::LmGauss => {
                let (m, pars) = measure_lm(mb, sigmas, cfg, &guesses[t], start.as_deref(), rng);
                match pars {
                    Some(p) if t == 0 && m.flags == 0 && cfg.warm_start => start = Some(p),
                    // back to the thread's pool
                    Some(p) => crate::scratch::recycle(p),
                    None => {}
                }
                m
            }
            Method::Admom => measure_admom(mb, &guesses[t], rng),
        };
    }
    if let Some(p) = start {
        crate::scratch::recycle(p);
    }
    for g in guesses {
        crate::scratch::recycle(g.flux);
    }
    out
}

/// The galaxy-fit guess of each metacal type under `rule`.
fn type_guesses(types: &[MultiBandObsList; 5], rule: GuessRule) -> [Guess; 5] {
    match rule {
        GuessRule::Own => std::array::from_fn(|t| initial_guess(&types[t])),
        GuessRule::Noshear => {
            let g = initial_guess(&types[0]);
            std::array::from_fn(|_| g.clone())
        }
    }
}

fn metacal_error_flag(e: &crate::Error) -> u32 {
    let msg = e.to_string();
    let mut f = flags::METACAL_FAILURE;
    if msg.contains("square") {
        f |= flags::NOT_SQUARE;
    }
    if msg.contains("finite") || msg.contains("NaN") {
        f |= flags::NONFINITE_INPUT;
    }
    if msg.contains("weight") {
        f |= flags::ZERO_WEIGHT;
    }
    f
}

/// Runs metacal epoch by epoch, keeping each epoch's target σ (band × epoch).
#[allow(clippy::type_complexity)]
fn metacal_with_sigmas(
    obs: &MultiBandObsList,
    cfg: &MetacalConfig,
    rng: &mut SfRng,
) -> crate::Result<([MultiBandObsList; 5], Vec<Vec<f64>>)> {
    // the lists of the last stage dropped on this thread (empty), else new ones
    let (mut out, mut sigmas) = SPARE_IMAGES.take().unwrap_or_default();
    let nband = obs.nband();
    sigmas.truncate(nband);
    for mbl in &mut out {
        mbl.bands.truncate(nband);
    }
    for (b, band) in obs.bands.iter().enumerate() {
        if b == sigmas.len() {
            sigmas.push(Vec::with_capacity(band.len()));
        }
        for mbl in &mut out {
            if b == mbl.bands.len() {
                mbl.bands.push(Vec::with_capacity(band.len()));
            }
        }
        for o in band {
            let r = metacal::metacal(o, cfg, rng)?;
            sigmas[b].push(r.target_sigma);
            for (mbl, ob) in out.iter_mut().zip(r.obs) {
                mbl.bands[b].push(ob);
            }
        }
    }
    Ok((out, sigmas))
}

/// Starting values for the galaxy fit (see [`GuessRule`]).
#[derive(Clone, Debug, PartialEq)]
struct Guess {
    /// Pre-PSF T guess (arcsec²).
    t: f64,
    /// Flux guess per band.
    flux: Vec<f64>,
}

/// One pass of Gaussian-weighted moments, de-weighted assuming a Gaussian profile
/// (ngmix's `guess_from_moms`): `T_obs = 1/(1/T_meas − 1/T_w)`.
fn weighted_t(image: &Image, jac: &Jacobian, t_w: f64) -> Option<f64> {
    let (nr, nc) = image.shape();
    let (mut s, mut srr) = (0.0, 0.0);
    let d = image.data();
    // the fits' fast exp (relative error < 1e-8, 0 beyond e^-32): this is only a guess
    let fe = fit::fastexp::FastExp::new();
    for r in 0..nr {
        for c in 0..nc {
            let (v, u) = jac.vu(r as f64, c as f64);
            let r2 = u * u + v * v;
            let w = fe.exp_neg(r2 / t_w) * d[r * nc + c];
            s += w;
            srr += w * r2;
        }
    }
    if s <= 0.0 {
        return None;
    }
    let t_meas = srr / s;
    let inv = 1.0 / t_meas - 1.0 / t_w;
    (inv > 0.0 && t_meas.is_finite()).then(|| 1.0 / inv)
}

fn initial_guess(mb: &MultiBandObsList) -> Guess {
    let first = mb.iter().next().expect("checked non-empty");
    let psf_t = psf_t_of(first);
    let t_w = 4.0 * psf_t.max(first.jacobian.area()) + 0.5;
    let t_obs = weighted_t(&first.image, &first.jacobian, t_w).unwrap_or(2.0 * psf_t);
    let t = (t_obs - psf_t).max(0.5 * psf_t).max(1e-3);
    let flux = crate::scratch::collect(
        mb.nband(),
        mb.bands
            .iter()
            .map(|b| b.first().map(|o| o.image.sum()).unwrap_or(1.0).max(1.0)),
    );
    Guess { t, flux }
}

/// Rough T of an observation's PSF image from unweighted moments about its Jacobian centre.
fn psf_t_of(obs: &Observation) -> f64 {
    let im = &obs.psf.image;
    let (nr, nc) = im.shape();
    let (mut s, mut srr) = (0.0, 0.0);
    for r in 0..nr {
        for c in 0..nc {
            let (v, u) = obs.psf.jacobian.vu(r as f64, c as f64);
            let w = im.get(r, c);
            s += w;
            srr += w * (u * u + v * v);
        }
    }
    if s > 0.0 && srr > 0.0 {
        srr / s
    } else {
        obs.psf.jacobian.area()
    }
}

/// The LM measurement of one metacal type, and the galaxy fit's parameters when it ran.
fn measure_lm(
    mb: &MultiBandObsList,
    sigmas: &[Vec<f64>],
    cfg: &MeasureConfig,
    guess: &Guess,
    start: Option<&[f64]>,
    rng: &mut SfRng,
) -> (ShapeMeasurement, Option<Vec<f64>>) {
    let mut m = ShapeMeasurement::default();
    // PSF models, band × epoch, in the lists of the previous type's (emptied)
    let mut psfs: Vec<Vec<GMix>> = SPARE_PSFS.take();
    psfs.truncate(mb.nband());
    let (mut pg1, mut pg2, mut pt, mut npsf) = (0.0, 0.0, 0.0, 0.0);
    for (b, (band, bs)) in mb.bands.iter().zip(sigmas).enumerate() {
        if b == psfs.len() {
            psfs.push(Vec::with_capacity(band.len()));
        }
        let v = &mut psfs[b];
        for (o, &sigma) in band.iter().zip(bs) {
            let (gm, g, t) = match cfg.psf_model {
                PsfModel::Target => {
                    let t = 2.0 * sigma * sigma;
                    match GMix::gauss(0.0, 0.0, 0.0, 0.0, t, o.psf.image.sum()) {
                        Ok(gm) => (gm, [0.0, 0.0], t),
                        Err(_) => {
                            m.flags |= flags::PSF_FAILURE;
                            return (nan_measure(m.flags), None);
                        }
                    }
                }
                PsfModel::Fit => {
                    let pf = fit::fit_psf(&o.psf, rng, cfg.ntry);
                    if pf.flags != 0 {
                        return (nan_measure(pf.flags | flags::PSF_FAILURE), None);
                    }
                    (pf.gmix, pf.g, pf.t)
                }
            };
            pg1 += g[0];
            pg2 += g[1];
            pt += t;
            npsf += 1.0;
            v.push(gm);
        }
    }
    m.psf_g = [pg1 / npsf, pg2 / npsf];
    m.psf_t = pt / npsf;
    let priors = cfg.use_priors.then_some(&cfg.priors);
    let fit = fit::fit_gauss_from(
        mb,
        &psfs,
        priors,
        start,
        guess.t,
        &guess.flux,
        rng,
        cfg.ntry,
        fit::Stopping {
            convergence: cfg.convergence,
            tol: cfg.lm_tol,
        },
    );
    m.g = fit.g;
    m.g_cov = fit.g_cov;
    m.t = fit.t;
    m.t_err = fit.t_err;
    m.flux = fit.flux.iter().sum();
    m.flux_err = fit.flux_err.iter().map(|e| e * e).sum::<f64>().sqrt();
    m.s2n = fit.s2n;
    m.n_iter = fit.nfev;
    m.flags |= fit.flags;
    for v in &mut psfs {
        v.drain(..).for_each(GMix::recycle);
    }
    SPARE_PSFS.set(psfs);
    (m, Some(fit.into_pars()))
}

thread_local! {
    /// The PSF-mixture lists of the last galaxy fit on this thread, emptied, for the next.
    static SPARE_PSFS: std::cell::Cell<Vec<Vec<GMix>>> = const { std::cell::Cell::new(Vec::new()) };
}

fn nan_measure(f: u32) -> ShapeMeasurement {
    ShapeMeasurement {
        g: [f64::NAN; 2],
        flags: f,
        ..Default::default()
    }
}

fn measure_admom(mb: &MultiBandObsList, guess: &Guess, rng: &mut SfRng) -> ShapeMeasurement {
    let obs = mb.iter().next().expect("checked non-empty");
    let p = fit::admom_psf(&obs.psf, psf_t_of(obs), rng);
    let a = fit::admom(obs, guess.t + p.t.max(0.0), rng);
    ShapeMeasurement {
        g: a.g,
        g_cov: [
            a.e_err[0] * a.e_err[0] / 4.0,
            0.0,
            a.e_err[1] * a.e_err[1] / 4.0,
        ],
        t: a.t,
        t_err: a.t_err,
        flux: a.flux,
        flux_err: if a.s2n > 0.0 {
            a.flux / a.s2n
        } else {
            f64::NAN
        },
        s2n: a.s2n,
        psf_g: p.g,
        psf_t: p.t,
        n_iter: a.niter,
        flags: a.flags | if p.flags != 0 { flags::PSF_FAILURE } else { 0 },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::PsfObs;
    use crate::profile::Profile;
    use crate::render::draw_fft;
    use crate::row::MetacalType;

    /// The oracle of `metacal-ngmix.md` §7: Gaussian galaxy FWHM 0.7″ sheared by (0.02, 0),
    /// round Gaussian PSF FWHM 0.9″, 0.263″ pixels, 48×48, noiseless, no noise
    /// symmetrisation, LM `gauss` fits without priors. ngmix 2.4.2 (HEAD) + GalSim 2.8.5 gave
    /// g_noshear = (0.020003, −0.000036), R11 = 0.99958, R22 = 1.00038, g1/R11 = 0.020011.
    fn oracle_obs(shear: (f64, f64)) -> MultiBandObsList {
        let scale = 0.263;
        let n = 48;
        let c = (n as f64 - 1.0) / 2.0;
        let jac = Jacobian::from_scale(c, c, scale);
        let gal = Profile::gaussian_fwhm(0.7, 1000.0).shear(shear.0, shear.1);
        let psf = Profile::gaussian_fwhm(0.9, 1.0);
        let image = draw_fft(&[&gal, &psf], n, n, &jac, true).unwrap();
        let psf_image = draw_fft(&[&psf], n, n, &jac, true).unwrap();
        let psf_obs = PsfObs::new(psf_image, 1e12, jac);
        MultiBandObsList::single(Observation::simple(image, 1e12, jac, psf_obs))
    }

    fn oracle_config(psf_model: PsfModel) -> MeasureConfig {
        let mut cfg = MeasureConfig {
            psf_model,
            use_priors: false,
            ..MeasureConfig::default()
        };
        cfg.metacal.fixnoise = false;
        cfg
    }

    #[test]
    fn ngmix_oracle_gaussian_response() {
        let mb = oracle_obs((0.02, 0.0));
        let mut rng = SfRng::from_seed(31415);
        let m = measure_object(&mb, &oracle_config(PsfModel::Target), &mut rng);
        for x in &m {
            assert_eq!(x.flags, 0, "{}", flags::describe(x.flags));
        }
        let r11 = (m[MetacalType::P1 as usize].g[0] - m[MetacalType::M1 as usize].g[0]) / 0.02;
        let r22 = (m[MetacalType::P2 as usize].g[1] - m[MetacalType::M2 as usize].g[1]) / 0.02;
        let g = m[0].g;
        // Known answer: a Gaussian galaxy and PSF with a round Gaussian target give exactly
        // Gaussian metacal images, so each type's converged fit is the composition of the
        // applied shear with the metacal step, g ⊕ s; R and m = (g1/R11)/g − 1 follow from
        // shear_compose (m = g² = 4e-4 to first order). Measured: R11 0.9996001 against
        // 0.99960008, R22 1.000398 against 1.00039996 (pixel integration of non-Gaussian
        // pixels), g1 − 0.02 = −7e-11. Tolerances: 1e-5 in R, 2e-5 in m, 1e-7 in g1, 1e-9 in g2.
        let comp = |s: (f64, f64)| crate::shape::shear_compose((0.02, 0.0), s);
        let r11_exact = (comp((0.01, 0.0)).0 - comp((-0.01, 0.0)).0) / 0.02;
        let r22_exact = (comp((0.0, 0.01)).1 - comp((0.0, -0.01)).1) / 0.02;
        let m_exact = 1.0 / r11_exact - 1.0;
        let m1 = g[0] / r11 / 0.02 - 1.0;
        assert!((r11 - r11_exact).abs() < 1e-5, "R11 = {r11} vs {r11_exact}");
        assert!((r22 - r22_exact).abs() < 1e-5, "R22 = {r22} vs {r22_exact}");
        assert!((m1 - m_exact).abs() < 2e-5, "m1 = {m1:e} vs {m_exact:e}");
        assert!((g[0] - 0.02).abs() < 1e-7, "g1 = {}", g[0]);
        assert!(g[1].abs() < 1e-9, "g2 = {}", g[1]);
        // ngmix 2.4.2 at its default tolerances gave R11 = 0.99958, R22 = 1.00038 and
        // g2 = −3.6e-5 on this case (not converged: g2 must vanish by symmetry); agreement to
        // 5e-5 is all its stopping rule resolves
        assert!((r11 - 0.99958).abs() < 5e-5, "R11 = {r11}");
        assert!((r22 - 1.00038).abs() < 5e-5, "R22 = {r22}");
        eprintln!(
            "oracle: g = {g:?}, R11 = {r11:.6}, R22 = {r22:.6}, g1/R11 = {:.6}",
            g[0] / r11
        );
    }

    /// Seeded paired test on noisy basic-0.02 objects (the paper's noise, 48×48 stamps): with
    /// the tight LM convergence the shapes hardly depend on the start: warm-started sheared fits
    /// give the cold ones' g to 1e-6 (a 1e-4 relative bound on a response, the metacal step
    /// being 1e-2) for at least 95 % of the (object, type, component) entries and to 1 % of σ_g
    /// for all; with ngmix's tolerances the same entries move by more than 5 % of σ_g (that is
    /// the warm-start bias described at `warm_start`).
    #[test]
    fn tight_convergence_makes_the_start_irrelevant() {
        let mut spec = crate::sim::preset("basic-0.02").expect("preset");
        spec.stamp_override = Some(48);
        // (|Δg|, |Δg|/σ_g) per entry, tight and ngmix
        let (mut tight, mut ngmix) = (Vec::new(), Vec::new());
        for i in 0..12u32 {
            let (obs, _) = crate::job::render_object(&spec, 3, 1000, 0, i).unwrap();
            let mb = MultiBandObsList::single(obs);
            for (conv, out) in [
                (fit::Convergence::Tight, &mut tight),
                (fit::Convergence::Ngmix, &mut ngmix),
            ] {
                let run = |warm: bool| {
                    let cfg = MeasureConfig {
                        warm_start: warm,
                        convergence: conv,
                        ..MeasureConfig::default()
                    };
                    measure_object(&mb, &cfg, &mut SfRng::from_seed(100 + i as u64))
                };
                let (cold, warm) = (run(false), run(true));
                if cold.iter().chain(&warm).any(|m| m.flags != 0) {
                    continue;
                }
                for (c, w) in cold.iter().zip(&warm) {
                    for k in 0..2 {
                        let d = (c.g[k] - w.g[k]).abs();
                        out.push((d, d / c.g_cov[2 * k].sqrt()));
                    }
                }
            }
        }
        assert!(
            tight.len() >= 80 && ngmix.len() >= 80,
            "too few unflagged objects"
        );
        let close = tight.iter().filter(|e| e.0 < 1e-6).count();
        let worst_sig = |v: &[(f64, f64)]| v.iter().map(|e| e.1).fold(0.0, f64::max);
        eprintln!(
            "tight: {close}/{} entries within 1e-6, worst {:.2e} σ; ngmix: worst {:.2e} σ",
            tight.len(),
            worst_sig(&tight),
            worst_sig(&ngmix)
        );
        assert!(
            close * 100 >= 95 * tight.len(),
            "tight: only {close}/{}",
            tight.len()
        );
        assert!(
            worst_sig(&tight) < 0.01,
            "tight: worst {} σ",
            worst_sig(&tight)
        );
        assert!(
            worst_sig(&ngmix) > 0.05,
            "ngmix: worst {} σ",
            worst_sig(&ngmix)
        );
    }

    /// No type's fit shares a guess with another's: under the default rule each metacal
    /// type's T and flux guess is computed from that type's own image (so the five differ),
    /// and only `guess = "noshear"` reproduces the first wave's shared guess.
    #[test]
    fn each_type_guesses_from_its_own_image() {
        let mut spec = crate::sim::preset("basic-0.02").expect("preset");
        spec.stamp_override = Some(48);
        let (obs, _) = crate::job::render_object(&spec, 3, 1000, 0, 1).unwrap();
        let mb = MultiBandObsList::single(obs);
        let mut rng = SfRng::from_seed(7);
        let (types, _) = metacal_with_sigmas(&mb, &MetacalConfig::default(), &mut rng).unwrap();
        let own = type_guesses(&types, GuessRule::Own);
        for t in 0..5 {
            assert_eq!(own[t], initial_guess(&types[t]), "type {t}");
            for u in 0..t {
                assert_ne!(own[t].t, own[u].t, "types {u} and {t} share a T guess");
                assert_ne!(
                    own[t].flux, own[u].flux,
                    "types {u} and {t} share a flux guess"
                );
            }
        }
        let shared = type_guesses(&types, GuessRule::Noshear);
        assert!(shared.iter().all(|g| *g == own[0]));
        assert_eq!(MeasureConfig::default().guess, GuessRule::Own);
        assert_eq!(
            MeasureConfig::default().convergence,
            fit::Convergence::Tight
        );
    }

    #[test]
    fn psf_target_equals_fit() {
        let mb = oracle_obs((0.02, -0.01));
        let a = measure_object(
            &mb,
            &oracle_config(PsfModel::Target),
            &mut SfRng::from_seed(1),
        );
        let b = measure_object(&mb, &oracle_config(PsfModel::Fit), &mut SfRng::from_seed(1));
        for t in 0..5 {
            assert_eq!(b[t].flags, 0);
            for i in 0..2 {
                assert!(
                    (a[t].g[i] - b[t].g[i]).abs() < 1e-6,
                    "type {t} g{i}: {} vs {}",
                    a[t].g[i],
                    b[t].g[i]
                );
            }
            assert!((a[t].psf_t / b[t].psf_t - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn zero_shear_gives_zero_shape() {
        let mb = oracle_obs((0.0, 0.0));
        let m = measure_object(
            &mb,
            &oracle_config(PsfModel::Target),
            &mut SfRng::from_seed(2),
        );
        assert!(
            m[0].g[0].abs() < 1e-5 && m[0].g[1].abs() < 1e-5,
            "{:?}",
            m[0].g
        );
    }

    #[test]
    fn admom_method_measures_the_shear_sign() {
        let mb = oracle_obs((0.05, 0.0));
        let cfg = MeasureConfig {
            method: Method::Admom,
            ..oracle_config(PsfModel::Target)
        };
        let m = measure_object(&mb, &cfg, &mut SfRng::from_seed(3));
        assert_eq!(m[0].flags, 0, "{}", flags::describe(m[0].flags));
        let r11 = (m[1].g[0] - m[2].g[0]) / 0.02;
        let r22 = (m[3].g[1] - m[4].g[1]) / 0.02;
        // Known answer: every metacal image is the galaxy sheared by γ = g ⊕ s convolved with
        // the round Gaussian target (T_t = the PSF T that admom measures on the target image),
        // a Gaussian whose adaptive moments are its covariance
        // C = (T_gal/2)·A(γ)A(γ)ᵀ + (T_t/2)·I, A the reduced-shear matrix; admom's g is C's
        // ellipticity e converted by e → g. Measured: g1 to 6e-10, R11 to 5e-7, R22 to 7e-6
        // (the pixel grid breaks the 45° symmetry). Tolerances: g 1e-8, R11 2e-6, R22 2e-5
        // (the old test allowed 10 % in g1/R11).
        let t_gal = 2.0 * (0.7 / crate::shape::FWHM_PER_SIGMA).powi(2);
        let t_t = m[0].psf_t;
        let g_of = |gam: (f64, f64)| {
            let (g1, g2) = gam;
            let k = t_gal / 2.0 / (1.0 - g1 * g1 - g2 * g2);
            let c11 = k * ((1.0 + g1).powi(2) + g2 * g2) + t_t / 2.0;
            let c22 = k * ((1.0 - g1).powi(2) + g2 * g2) + t_t / 2.0;
            let c12 = k * 2.0 * g2;
            let (e1, e2) = ((c11 - c22) / (c11 + c22), 2.0 * c12 / (c11 + c22));
            let e = (e1 * e1 + e2 * e2).sqrt();
            let f = if e > 0.0 {
                1.0 / (1.0 + (1.0 - e * e).sqrt())
            } else {
                0.5
            };
            (e1 * f, e2 * f)
        };
        let comp = |s: (f64, f64)| g_of(crate::shape::shear_compose((0.05, 0.0), s));
        let r11_exact = (comp((0.01, 0.0)).0 - comp((-0.01, 0.0)).0) / 0.02;
        let r22_exact = (comp((0.0, 0.01)).1 - comp((0.0, -0.01)).1) / 0.02;
        let g0 = g_of((0.05, 0.0));
        eprintln!(
            "admom: g1 {} vs {}, R11 {r11} vs {r11_exact}, R22 {r22} vs {r22_exact}",
            m[0].g[0], g0.0
        );
        assert!(r11 > 0.1 && r11 < 1.0, "R11 = {r11}");
        assert!(
            (m[0].g[0] - g0.0).abs() < 1e-8,
            "g1 {} vs {}",
            m[0].g[0],
            g0.0
        );
        assert!(m[0].g[1].abs() < 1e-8, "g2 {}", m[0].g[1]);
        assert!((r11 - r11_exact).abs() < 2e-6, "R11 = {r11} vs {r11_exact}");
        assert!((r22 - r22_exact).abs() < 2e-5, "R22 = {r22} vs {r22_exact}");
    }

    #[test]
    fn bad_input_is_flagged_not_panicking() {
        let mut mb = oracle_obs((0.0, 0.0));
        mb.bands[0][0].image.set(3, 3, f64::NAN);
        let m = measure_object(&mb, &MeasureConfig::default(), &mut SfRng::from_seed(4));
        assert!(m.iter().all(|x| x.flags & flags::METACAL_FAILURE != 0));
        let mut mb = oracle_obs((0.0, 0.0));
        mb.bands[0][0].psf.image.scale(0.0);
        let m = measure_object(&mb, &MeasureConfig::default(), &mut SfRng::from_seed(4));
        assert!(m.iter().all(|x| x.flags != 0));
        let empty = MultiBandObsList::default();
        let m = measure_object(&empty, &MeasureConfig::default(), &mut SfRng::from_seed(4));
        assert!(m.iter().all(|x| x.flags & flags::BAD_INPUT != 0));
    }
}

/// Before/after equivalence check for speed work (not part of the default suite).
///
/// `SHEARFARM_PERF_DUMP=/tmp/x.txt cargo test -p shearfarm --lib measure::perf_check -- --ignored`
/// writes, for 12 `basic-0.02` objects (64×64), every metacal pixel (5 types) and the measured
/// (g, g_cov, T, flux, nfev, flags); with `SHEARFARM_PERF_REF=/tmp/x.txt` it compares against
/// such a file and fails if a metacal image moves by more than 1e-12 of its peak or a g by more
/// than 1e-8.
#[cfg(test)]
mod perf_check {
    use super::*;
    use crate::job::render_object;
    use crate::rng::Purpose;

    fn run() -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let mut spec = crate::sim::preset("basic-0.02").expect("preset");
        spec.stamp_override = Some(64);
        let cfg = MeasureConfig::default();
        let (mut imgs, mut meas) = (Vec::new(), Vec::new());
        for i in 0..12u32 {
            let Ok((obs, _)) = render_object(&spec, 7, 1000, 0, i) else {
                continue;
            };
            let mut rng = SfRng::for_key(7, Purpose::MetacalNoise, &[i as u64]);
            let Ok(r) = metacal::metacal(&obs, &cfg.metacal, &mut rng) else {
                continue;
            };
            for o in &r.obs {
                imgs.push(o.image.data().to_vec());
            }
            let mut rng = SfRng::for_key(7, Purpose::MetacalNoise, &[i as u64]);
            let m = measure_object(&MultiBandObsList::single(obs), &cfg, &mut rng);
            for x in &m {
                meas.push(vec![
                    x.g[0],
                    x.g[1],
                    x.g_cov[0],
                    x.g_cov[1],
                    x.g_cov[2],
                    x.t,
                    x.flux,
                    x.n_iter as f64,
                    x.flags as f64,
                ]);
            }
        }
        (imgs, meas)
    }

    fn write(path: &str, imgs: &[Vec<f64>], meas: &[Vec<f64>]) {
        use std::fmt::Write;
        let mut s = String::new();
        for v in imgs {
            s.push('I');
            for x in v {
                write!(s, " {x:e}").unwrap();
            }
            s.push('\n');
        }
        for v in meas {
            s.push('M');
            for x in v {
                write!(s, " {x:e}").unwrap();
            }
            s.push('\n');
        }
        std::fs::write(path, s).unwrap();
    }

    #[test]
    #[ignore]
    fn perf_check() {
        let (imgs, meas) = run();
        if let Ok(p) = std::env::var("SHEARFARM_PERF_DUMP") {
            write(&p, &imgs, &meas);
        }
        let Ok(p) = std::env::var("SHEARFARM_PERF_REF") else {
            return;
        };
        let text = std::fs::read_to_string(p).unwrap();
        let parse = |l: &str| -> Vec<f64> {
            l[1..]
                .split_whitespace()
                .map(|t| t.parse().unwrap())
                .collect()
        };
        let ri: Vec<Vec<f64>> = text
            .lines()
            .filter(|l| l.starts_with('I'))
            .map(parse)
            .collect();
        let rm: Vec<Vec<f64>> = text
            .lines()
            .filter(|l| l.starts_with('M'))
            .map(parse)
            .collect();
        assert_eq!(ri.len(), imgs.len());
        assert_eq!(rm.len(), meas.len());
        let mut worst_img = 0.0f64;
        let mut bitwise = 0usize;
        for (a, b) in imgs.iter().zip(&ri) {
            let peak = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for (x, y) in a.iter().zip(b) {
                worst_img = worst_img.max((x - y).abs() / peak);
                bitwise += (x.to_bits() != y.to_bits()) as usize;
            }
        }
        let (mut worst_g, mut worst_t, mut dnfev) = (0.0f64, 0.0f64, 0i64);
        for (a, b) in meas.iter().zip(&rm) {
            assert_eq!(a[8], b[8], "flags");
            worst_g = worst_g.max((a[0] - b[0]).abs()).max((a[1] - b[1]).abs());
            worst_t = worst_t.max((a[5] / b[5] - 1.0).abs());
            dnfev += a[7] as i64 - b[7] as i64;
        }
        eprintln!(
            "images: worst |Δ|/peak {worst_img:e}, {bitwise} pixels not bit-identical; \
             g: worst |Δg| {worst_g:e}; T: worst rel {worst_t:e}; Σ Δnfev {dnfev}"
        );
        assert!(
            worst_img <= 1e-12,
            "metacal images moved by {worst_img:e} of the peak"
        );
        assert!(worst_g <= 1e-8, "g moved by {worst_g:e}");
    }
}
