//! The `gauss` galaxy fit: one PSF-convolved Gaussian fitted jointly over bands and epochs by
//! Levenberg–Marquardt (`metacal-ngmix.md` §4.4–4.7).

use super::gmix::GMix;
use super::lm::{LmConfig, LmOutcome, LmStatus, NormalProblem, cholesky_solve, levmar, spd_invert};
use super::minpack;
use super::model::{Epoch, GaussModel, Pixels};
use super::prior::Priors;
use crate::observation::MultiBandObsList;
use crate::rng::SfRng;
use crate::row::flags;

/// When the galaxy fit's Levenberg–Marquardt stops.
///
/// The default is [`Convergence::Tight`]: the only rule whose answer does not depend on where
/// the fit starts, so that the five metacal types (and warm or cold starts) are measured at
/// their own minima. The two tolerance rules are kept for experiments and comparisons
/// (`campaigns/exp-convergence.toml`); their tolerance is [`Stopping::tol`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Convergence {
    /// Our own normal-equation LM with MINPACK-like `ftol`/`xtol` tests on the χ² reduction
    /// and the step (the rule of the first wave). With noise it stops up to ~0.2 σ from the
    /// minimum in g, so results depend on the starting point.
    Ngmix,
    /// MINPACK's `lmder` (scipy `leastsq`, what ngmix runs) on the normal equations: its trust
    /// region, its `lmpar` and its return codes, `ftol = xtol = tol`, gtol = 0 (module
    /// `minpack`; the mapping is documented there and tested against scipy). Return codes 5–8
    /// are flagged, as ngmix does.
    Minpack,
    /// At a Newton decrement ≤ 1e-14 (default): within ~1e-7 σ of the minimum whatever the
    /// start where χ² is smooth there. Gauss–Newton converges only linearly on noisy data (the
    /// decrement falls by ~20× per step at S/N ≈ 15), so this costs about 3× the evaluations of
    /// `ngmix`. The galaxy model's χ² < 25 cut makes χ² non-smooth: against `tight-secant` (the
    /// same test, other steps) the median shape agrees to 5.5e-7 σ, but 17 % of the entries of
    /// 1e5 `basic-0.02` objects differ by more than 1e-4 σ and a few by more than 1 σ.
    #[default]
    Tight,
    /// `tight`'s stopping test, with quasi-Newton steps once within 0.1 σ of the minimum: a
    /// structured-secant estimate of the residual curvature is added to `JᵀJ` (`fit/lm.rs`,
    /// `LmConfig::secant`), which turns the last steps' linear convergence superlinear. Issue
    /// 18's speed experiment, not the default: on 1e5 noisy `basic-0.02` objects
    /// (`campaigns/exp-secant.toml`) the median shape moves by 5.5e-7 σ, but 17 % of the
    /// entries by more than 1e-4 σ and 0.03 % by more than 1e-2 σ (χ² is not smooth: the
    /// model's χ² < 25 cut), and Δm = (−0.50 ± 0.46, −1.01 ± 0.97)e-4 does not show
    /// |Δm| < 1e-4 at 3σ.
    TightSecant,
}

/// The stopping rule of a galaxy fit: [`Convergence`] and, for the two tolerance rules, their
/// `ftol = xtol` (ngmix's default 1e-5; the paper's code used 5e-5). `tight` ignores `tol`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stopping {
    /// The rule.
    pub convergence: Convergence,
    /// `ftol = xtol` of `ngmix` and `minpack`.
    pub tol: f64,
}

impl Default for Stopping {
    fn default() -> Self {
        Convergence::default().into()
    }
}

impl From<Convergence> for Stopping {
    /// With ngmix's tolerance 1e-5.
    fn from(convergence: Convergence) -> Self {
        Stopping {
            convergence,
            tol: 1e-5,
        }
    }
}

impl Stopping {
    /// Maximum function evaluations per try (ngmix `DEFAULT_LM_PARS`).
    pub const MAXFEV: u32 = 4000;

    fn run<P: NormalProblem>(&self, prob: &mut P, x0: &[f64]) -> LmOutcome {
        match self.convergence {
            Convergence::Tight => levmar(prob, x0, &LmConfig::tight()),
            Convergence::TightSecant => levmar(prob, x0, &LmConfig::tight_secant()),
            Convergence::Ngmix => levmar(
                prob,
                x0,
                &LmConfig {
                    ftol: self.tol,
                    xtol: self.tol,
                    ..LmConfig::ngmix()
                },
            ),
            Convergence::Minpack => minpack::lmder(prob, x0, self.tol, self.tol, Self::MAXFEV).0,
        }
    }
}

/// Result of [`fit_gauss`].
///
/// On failure (`flags ≠ 0`) the parameters are the last LM point (or the guess) and every
/// covariance / error entry that could not be computed is NaN.
#[derive(Clone, Debug, PartialEq)]
pub struct GaussFit {
    /// `[v, u, g1, g2, T, flux_band0, …]`: centre (arcsec), reduced shear, pre-PSF T (arcsec²),
    /// fluxes (image units).
    pub pars: Vec<f64>,
    /// Parameter covariance, row-major `npar × npar`: `(JᵀJ)⁻¹ · s²` (prior rows in J).
    pub cov: Vec<f64>,
    /// Reduced shear `(g1, g2)`.
    pub g: [f64; 2],
    /// Shear covariance `[var g1, cov g1g2, var g2]`.
    pub g_cov: [f64; 3],
    /// Pre-PSF `T` in arcsec².
    pub t: f64,
    /// Error on `T` (arcsec²).
    pub t_err: f64,
    /// Flux per band.
    pub flux: Vec<f64>,
    /// Flux error per band.
    pub flux_err: Vec<f64>,
    /// `Σ d m w / sqrt(Σ m² w)` over all pixels, m the PSF-convolved best-fit model.
    pub s2n: f64,
    /// `χ²` (pixel and prior rows) over `npix − npar`.
    pub chi2per: f64,
    /// Function evaluations, summed over every try (and the warm start, if any).
    pub nfev: u32,
    /// `shearfarm::row::flags` bits; 0 on success.
    pub flags: u32,
}

impl GaussFit {
    fn failed(pars: Vec<f64>, nband: usize, flags: u32, nfev: u32) -> GaussFit {
        let npar = 5 + nband;
        let nan = f64::NAN;
        let g = [
            pars.get(2).copied().unwrap_or(nan),
            pars.get(3).copied().unwrap_or(nan),
        ];
        let t = pars.get(4).copied().unwrap_or(nan);
        let flux = pars.get(5..).map(|f| f.to_vec()).unwrap_or_default();
        GaussFit {
            pars,
            cov: vec![nan; npar * npar],
            g,
            g_cov: [nan; 3],
            t,
            t_err: nan,
            flux,
            flux_err: vec![nan; nband],
            s2n: nan,
            chi2per: nan,
            nfev,
            flags,
        }
    }

    /// The parameters, with the other vectors given back to the thread's pools (the
    /// per-object path allocates none of them once warm).
    pub(crate) fn into_pars(self) -> Vec<f64> {
        crate::scratch::recycle(self.cov);
        crate::scratch::recycle(self.flux);
        crate::scratch::recycle(self.flux_err);
        self.pars
    }

    /// The pre-PSF best-fit Gaussian (`None` if the parameters are out of range).
    pub fn gmix(&self, band: usize) -> Option<GMix> {
        let p = &self.pars;
        GMix::gauss(p[0], p[1], p[2], p[3], p[4], *self.flux.get(band)?).ok()
    }
}

/// Turns an LM outcome into a [`GaussFit`]; `fail_flag` is PSF_FAILURE or GAL_FAILURE.
pub(crate) fn finish(model: &mut GaussModel<'_>, out: LmOutcome, fail_flag: u32) -> GaussFit {
    let nband = model.nband;
    let npar = 5 + nband;
    match out.status {
        LmStatus::BadStart => {
            return GaussFit::failed(out.x, nband, fail_flag | flags::RANGE_ERROR, out.nfev);
        }
        LmStatus::MaxFev => {
            return GaussFit::failed(out.x, nband, fail_flag | flags::MAXITER, out.nfev);
        }
        LmStatus::AtBound => {
            return GaussFit::failed(out.x, nband, fail_flag | flags::AT_BOUND, out.nfev);
        }
        LmStatus::Stalled | LmStatus::Converged => {}
    }
    // a fit held against a bound reports that (whether its LM stalled there or met a
    // tolerance test); a stall elsewhere is FIT_STALLED
    if newton_point_leaves_bounds(model, &out) {
        return GaussFit::failed(out.x, nband, fail_flag | flags::AT_BOUND, out.nfev);
    }
    if out.status == LmStatus::Stalled {
        return GaussFit::failed(out.x, nband, fail_flag | flags::FIT_STALLED, out.nfev);
    }
    crate::scratch::recycle(out.b);
    let x = out.x;
    // The closed-form JᵀJ near a stamp edge steers steps but is not used for the covariance:
    // there it is summed exactly (the moment pass where it applies, else the full sum).
    let mut a = out.a;
    if !model.normal_is_cov_grade(&x) {
        a.fill(0.0);
        model.exact_normal = true;
        let ok = crate::scratch::zeroed(npar, |b| model.eval(&x, &mut a, b).is_some());
        model.exact_normal = false;
        if !ok {
            return GaussFit::failed(x, nband, fail_flag | flags::RANGE_ERROR, out.nfev);
        }
    }
    let Some((pixchi2, dmw, mmw)) = model.pixel_sums_at(&x) else {
        return GaussFit::failed(x, nband, fail_flag | flags::RANGE_ERROR, out.nfev);
    };
    let npix = model.npix();
    let mut fl = 0;
    // Note: ngmix sums fdiff[n_prior_pars:] for s², which (because PriorSimpleSep fills one row
    // fewer than it reserves) skips the first pixel residual and adds a zero. We sum every pixel
    // residual: s² = Σ_pixels r² / (npix − npar).
    let dof = npix as f64 - npar as f64;
    let cov = if dof <= 0.0 {
        fl |= flags::BAD_COVARIANCE;
        vec![f64::NAN; npar * npar]
    } else {
        let s2 = pixchi2 / dof;
        // `a` becomes the covariance in place
        match spd_invert(&mut a, npar) {
            true if (0..npar).all(|i| a[i * npar + i] > 0.0) => {
                a.iter_mut().for_each(|v| *v *= s2);
                a
            }
            _ => {
                fl |= flags::BAD_COVARIANCE;
                vec![f64::NAN; npar * npar]
            }
        }
    };
    if fl != 0 {
        fl |= fail_flag;
    }
    let s2n = if mmw > 0.0 { dmw / mmw.sqrt() } else { 0.0 };
    let d = |i: usize| cov[i * npar + i];
    GaussFit {
        g: [x[2], x[3]],
        g_cov: [d(2), cov[2 * npar + 3], d(3)],
        t: x[4],
        t_err: d(4).sqrt(),
        flux: crate::scratch::copy_of(&x[5..]),
        flux_err: crate::scratch::collect(nband, (0..nband).map(|b| d(5 + b).sqrt())),
        s2n,
        chi2per: if dof > 0.0 { out.chi2 / dof } else { f64::NAN },
        nfev: out.nfev,
        flags: fl,
        pars: x,
        cov,
    }
}

/// Whether the undamped Gauss–Newton step from the final point leaves the parameter domain
/// (|g| < 1 and the flat priors on T and the fluxes): the fit is then pinned against a bound
/// rather than at an interior minimum (at an interior minimum that step is tiny). A singular
/// `JᵀJ` is left to the covariance check.
fn newton_point_leaves_bounds(model: &GaussModel<'_>, out: &LmOutcome) -> bool {
    let n = out.x.len();
    crate::scratch::zeroed_parts([n * n, n], |[m, d]| {
        m.copy_from_slice(&out.a);
        for (d, b) in d.iter_mut().zip(&out.b) {
            *d = -b;
        }
        if !cholesky_solve(m, d, n) {
            return false;
        }
        // the Newton point x + δ, in place of δ
        for (d, x) in d.iter_mut().zip(&out.x) {
            *d += x;
        }
        !model.within_bounds(d)
    })
}

/// Fits the PSF-convolved `gauss` model jointly to every band and epoch of `obs`.
///
/// * `psfs[b][e]` is the PSF mixture of epoch `e` of band `b` (same layout as `obs.bands`), in
///   the sky frame of that epoch's Jacobian; it is normalised and re-centred internally.
/// * `priors`: `None` for a maximum-likelihood fit.
/// * Guesses as ngmix `TFluxGuesser`: centre `U(±0.01)`″, g `U(±0.02)`, `guess_t × U(0.9, 1.1)`,
///   `guess_flux[b] × U(0.9, 1.1)`, redrawn for each of up to `ntry` tries (stopping at the first
///   success). A missing band flux guess defaults to the band's pixel sum.
/// * LM: [`Stopping::default`] ([`Convergence::Tight`]).
///
/// Failures are flags (`GAL_FAILURE` plus a reason; `ZERO_WEIGHT`, `NONFINITE_INPUT` for bad
/// input, `PSF_FAILURE` for an unusable PSF mixture), never panics.
pub fn fit_gauss(
    obs: &MultiBandObsList,
    psfs: &[Vec<GMix>],
    priors: Option<&Priors>,
    guess_t: f64,
    guess_flux: &[f64],
    rng: &mut SfRng,
    ntry: u32,
) -> GaussFit {
    fit_gauss_from(
        obs,
        psfs,
        priors,
        None,
        guess_t,
        guess_flux,
        rng,
        ntry,
        Stopping::default(),
    )
}

/// [`fit_gauss`] with an optional exact starting point `start` (`[v, u, g1, g2, T, F…]`, e.g.
/// the noshear solution for the sheared metacal images). The first try starts at `start`
/// without drawing from `rng`; if it fails (or `start` is `None`, has the wrong length or is
/// not finite) the usual randomised guesses follow, up to `ntry` of them.
///
/// Starting a sheared type at the noshear solution (a distance of about one metacal step in
/// g) saves LM evaluations. It is only safe with [`Convergence::Tight`]: a fit that stops
/// short of its minimum stops on the side of its start, so 1p and 1m (started at the same
/// point, minima on opposite sides) both fall short and the response is biased low. With the
/// ngmix tolerances that bias was +4 % in m on noisy basic-0.02 objects.
///
/// `stop`: the LM stopping rule (see [`Convergence`], [`Stopping`]).
///
/// Failure flags beyond the input checks: `MAXITER` (maxfev), `FIT_STALLED` (see
/// [`Convergence`]: no progress short of convergence), `AT_BOUND` (pinned against a flat-prior
/// bound or |g| → 1), `RANGE_ERROR`, `BAD_COVARIANCE`, each with `GAL_FAILURE`.
#[allow(clippy::too_many_arguments)]
pub fn fit_gauss_from(
    obs: &MultiBandObsList,
    psfs: &[Vec<GMix>],
    priors: Option<&Priors>,
    start: Option<&[f64]>,
    guess_t: f64,
    guess_flux: &[f64],
    rng: &mut SfRng,
    ntry: u32,
    stop: Stopping,
) -> GaussFit {
    let nband = obs.nband();
    // the band sums, the flux guesses and a try's start, lent from the thread's scratch
    crate::scratch::zeroed_parts([nband, nband, 5 + nband], |[sums, fguess, x0]| {
        let mut epochs = super::model::take_epochs();
        let mut bad = 0;
        if nband == 0 {
            bad |= flags::ZERO_WEIGHT;
        }
        for (b, band) in obs.bands.iter().enumerate() {
            if band.is_empty() {
                bad |= flags::ZERO_WEIGHT;
            }
            for (e, o) in band.iter().enumerate() {
                let psf = psfs.get(b).and_then(|p| p.get(e));
                let Some(psf) = psf else {
                    bad |= flags::PSF_FAILURE;
                    continue;
                };
                // the band's pixel sum is the flux guess only where none is given
                let need_sum = guess_flux.get(b).is_none();
                match Pixels::new(&o.image, &o.weight, &o.jacobian).and_then(|p| {
                    if need_sum {
                        sums[b] += p.sum();
                    }
                    Epoch::new(p, Some(psf), b)
                }) {
                    Ok(ep) => epochs.push(ep),
                    // an epoch with no usable pixel is dropped; the band must keep one
                    Err(f) if f == flags::ZERO_WEIGHT => {}
                    Err(f) => bad |= f,
                }
            }
        }
        for b in 0..nband {
            if !epochs.iter().any(|e| e.band == b) {
                bad |= flags::ZERO_WEIGHT;
            }
        }
        if !(guess_t.is_finite()) || guess_flux.iter().any(|f| !f.is_finite()) {
            bad |= flags::NONFINITE_INPUT;
        }
        if bad != 0 {
            return GaussFit::failed(
                vec![f64::NAN; 5 + nband],
                nband,
                bad | flags::GAL_FAILURE,
                0,
            );
        }
        for (b, f) in fguess.iter_mut().enumerate() {
            *f = guess_flux.get(b).copied().unwrap_or(sums[b]);
        }
        let mut model = GaussModel::new(epochs, nband, priors);
        model.fast = true;
        let mut last: Option<GaussFit> = None;
        let mut nfev = 0;
        // one try from `x0`, its evaluations added to the fit's
        let mut attempt = |model: &mut GaussModel<'_>, x0: &[f64]| {
            model.clear_sums();
            let out = stop.run(model, x0);
            let mut res = finish(model, out, flags::GAL_FAILURE);
            nfev += res.nfev;
            res.nfev = nfev;
            res
        };
        if let Some(x0) = start.filter(|x| x.len() == 5 + nband && x.iter().all(|v| v.is_finite()))
        {
            let res = attempt(&mut model, x0);
            if res.flags == 0 {
                return res;
            }
            last = Some(res);
        }
        for _ in 0..ntry.max(1) {
            // in ngmix's order: centre, g, T, then one flux per band
            x0[0] = rng.uniform_range(-0.01, 0.01);
            x0[1] = rng.uniform_range(-0.01, 0.01);
            x0[2] = rng.uniform_range(-0.02, 0.02);
            x0[3] = rng.uniform_range(-0.02, 0.02);
            x0[4] = guess_t * rng.uniform_range(0.9, 1.1);
            for (x, f) in x0[5..].iter_mut().zip(fguess.iter()) {
                *x = f * rng.uniform_range(0.9, 1.1);
            }
            let res = attempt(&mut model, x0);
            if res.flags == 0 {
                return res;
            }
            last = Some(res);
        }
        last.expect("at least one try")
    })
}
