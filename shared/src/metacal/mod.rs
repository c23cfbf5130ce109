//! Metacalibration, the ngmix recipe for `psf = 'gauss'` and `'azgauss'`
//! (`metacal-ngmix.md` §1–2, `roman-galsim.md` §7).
//!
//! For one [`Observation`]: deconvolve the image by the Lanczos-15 interpolant of its PSF image
//! (GalSim's deconvolution rule), shear by `±step` in g1 and g2 (GalSim's area-preserving
//! reduced-shear matrix, about the stamp's true centre), reconvolve with a round Gaussian target
//! derived once from the PSF (`'gauss'` or `'azgauss'`) and dilated by `1 + 2|step|`, and
//! point-sample on the original grid and WCS with no extra pixel. `noshear` uses the same
//! target. All five types share one deconvolved k-grid and one target derivation.
//!
//! **Noise symmetrisation** (`fixnoise`): a noise field (drawn from `1/weight`, or `obs.noise`)
//! is rotated by +90°, put through the same operator, rotated back and added; the weight is
//! halved. Image and rotated noise are processed together as one complex field
//! `image + i·noise`: the operator is real-linear and maps real images to real images.
//!
//! **Masked pixels.** ngmix interpolates through bad pixels; here a pixel with weight ≤ 0 or a
//! nonzero bit mask is replaced, before the operator, by its 180°-symmetric partner about the
//! stamp centre when that one is good, else by 0. The noise field is not filled (simulated
//! noise there uses the median error, as ngmix does). Weights and masks are copied unchanged.
//!
//! **Output PSF.** The dilated target point-sampled on a PSF-sized stamp with the PSF Jacobian,
//! flux = sum of the input PSF image, Jacobian centre reset to the stamp centre; PSF weight
//! `(5e4/max)²` as in ngmix. ngmix also adds one `N(0, max/5e4)` field to the PSF images when
//! given an rng; that is `MetacalConfig::psf_noise`, off by default (the fits then see the
//! exact Gaussian).
//!
//! **How it is computed.** Per PSF (and stamp geometry and config) an `operator`-level
//! "reconvolver" is built once: the PSF image's Lanczos-15 interpolant tabulated on GalSim's
//! zero-padded DFT grid (4× its size, rounded up to a good FFT size), its GalSim stepk/maxk, the target σ from GalSim's
//! `drawKImage(scale = stepk/4)` grid (ngmix's −dk/2 offset reproduced), and for each of the five
//! shears the factor `H(q) = G(k)·e^{−iq·c}/P(Jᵀ S k)` on the output frequency grid (GalSim's
//! deconvolution rule: `1/P` when `|P| ≥ 1e-5·flux`, else `1/(1e-5·flux)`; zero for
//! `|S k| ≥ maxk_psf`). A small per-thread cache (8 entries, keyed on the exact PSF pixels,
//! Jacobians, sizes and config) reuses it, so simulations with one PSF pay for it once per
//! thread. Per stamp: one forward FFT of `image + i·noise` zero-padded to `n_pad`, about the
//! integer pixel `(ncol/2, nrow/2)` and with no other factor, then per sheared type one Quintic
//! interpolation of that grid at `Jᵀ S J⁻ᵀ q` (two 1-D passes along straight lines, ~18 taps
//! per output frequency), multiplication by `H` times the Lanczos FT and the residual
//! sub-pixel centring phase at the sheared frequency (precomputed per point, as GalSim applies
//! its x-interpolant and offset after the k-interpolation), folding beyond Nyquist and one
//! inverse FFT; noshear reads the grid directly.
//!
//! **Sizes and accuracy.** `n_out = good(2·max(stamp, PSF extent, 64))` (128 for 44–64-pixel
//! stamps, as GalSim's minimum_fft_size gives), `n_pad = 2·n_out` (4× a 64-pixel stamp, as
//! GalSim). The PSF extent is its stamp in image pixels: a 3× oversampled 99² stamp counts as
//! 33 (it used to count as 99, which made oversampled PSF images 4.7× dearer; test
//! `oversampled_psf_sizes_the_grid_by_its_extent_in_image_pixels`). Measured (tests): a noiseless Gaussian galaxy ⊗ Gaussian PSF matches the analytic
//! galaxy ⊗ dilated target to ~1e-6 of the peak for all five types (general WCS included),
//! ~3e-5 when the PSF has its own rotated Jacobian; a doubled output grid changes galaxy
//! images by < 3e-6 of the peak. Pure noise fields change by ~1e-3 σ rms with the grid, because
//! the recipe's sharp maxk cut gives the operator long real-space tails (GalSim has the same).
//!
//! **Even PSF stamps and undersampled PSFs.** The interpolant of an even-sized PSF stamp
//! centred between pixels has an FT that vanishes on the Nyquist lines, so for an
//! undersampled PSF the deconvolution hits the cap near `(π/scale, 0)` while the target is
//! still ~2e-3 there: the metacal noise then depends strongly on which k-points are sampled
//! (0.1 σ rms between grids; see `tests_grid.rs`). This is intrinsic to the recipe (GalSim
//! samples the same 128 grid). Frequencies exactly on the maxk circle are dropped (a 1e-9
//! relative margin) so that this mode is not amplified by 1e5 at random. Prefer odd PSF
//! stamps centred on a pixel for undersampled PSFs.
//!
//! **Parity with GalSim/ngmix.** The PSF is tabulated on GalSim's own padded grid
//! (`goodFFTSize(4·max side)`), and its stepk, maxk and the target grid follow GalSim's rules
//! exactly (`interp_sizes`: the flux box about pixel `(nrow/2, ncol/2)`, the maxk ring scan
//! with its stopping counter), so the target σ is GalSim's own: measured against GalSim 2.8.5
//! (`shared/tests/galsim_reference.rs`) to ≤ 3e-8 relative ('azgauss'; 'gauss' to 1e-10), and
//! the five images to ≤ 5e-7 of the peak (≤ 1e-9 for the basic-0.11 g1 types and 8e-8 for
//! its g2 types since the Lanczos factor and the sub-pixel phase are applied after the
//! interpolation, as in GalSim; before, on the grid, they were 4–5e-7). What remains different:
//! the Lanczos FT is tabulated differently, sheared frequencies are read by two 1-D Quintic
//! passes instead of GalSim's 2-D Quintic, and the galaxy grid is `2·n_out` (GalSim pads the
//! galaxy stamp 4×, e.g. 192 instead of 256 for 48-pixel stamps).
//!
//! **Speed** (`cargo test -p shearfarm --release --lib metacal::tests_grid:: -- --ignored
//! --nocapture --test-threads 1`; thread CPU time on the shared 2-core VM under load ~7, where a
//! 256-point complex FFT took ~0.4 µs): 64×64 stamp, five types, fixnoise, cached PSF
//! ≈ 2.9–3.0 ms/object (the stamp part alone ≈ 2.5 ms); a new PSF per object adds ≈ 3.2 ms
//! (PSF model and target ≈ 0.7–1.2 ms, the PSF tables of the four sheared types the rest), i.e.
//! ≈ 6 ms/object without cache hits. Most of the time is the
//! scalar two-pass Quintic interpolation; FFTs are < 10%.
//! Later (`cargo bench -p shearfarm --bench object`, 64×64 basic-0.02, cached PSF): 18 M
//! instructions per object under callgrind (22 M before the stamp DFT was fused with the
//! extended grid, the Lanczos grid factors cached and the operator compiled for AVX) and
//! 1.6–2.3 ms thread CPU on the loaded VM where the old code took 3.3–4.8 ms: the stamp
//! path is bound by memory traffic (1 MB grids, multi-MB interpolation plans) more than by
//! instructions. AVX is chosen at run time without FMA, so results are bit-identical on
//! every x86-64 machine. Session 4 (same bench): 14.1 M instructions and 1.0–1.2 ms thread CPU
//! per object at 64×64 (AVX first pass for the g1 shears, no per-type allocations; the g2
//! plans of 128-pixel stamps recompute their first-pass weights instead of streaming 6 MB).
//! Against GalSim + ngmix's metacal in the same run (`scripts/bench_ratio.sh`): 30× at 64×64,
//! 8× at 128×128. Session 5: the stamp grid carries no factors (the Lanczos FT and the
//! sub-pixel phase go into `H` at the sheared frequency), 2m is 2p's plan on the row-reflected
//! grid, the second pass scatters into the output grid itself, the operator writes the real
//! output images directly and keeps its buffers per thread: `Reconvolver::apply` took 1.00 ms
//! at the session's start and 0.72–0.76 ms at its end (separate runs of one in-process harness,
//! not kept), 11.3 M instructions per stamp; 46× GalSim + ngmix's metacal at 64×64 and 10× at
//! 128×128 in the same run.

pub mod lanczos;

mod interp_sizes;
mod kgrid;
mod operator;
mod target;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_exact;
#[cfg(test)]
mod tests_grid;
#[cfg(test)]
mod tests_parity;
#[cfg(test)]
mod tests_target;

use crate::error::{Error, Result};
use crate::image::Image;
use crate::observation::{MultiBandObsList, Observation, PsfObs};
use crate::rng::SfRng;
use num_complex::Complex64 as C64;
use serde::{Deserialize, Serialize};

pub use kgrid::good_fft_size;

/// The round Gaussian reconvolution PSF recipe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetPsf {
    /// ngmix `'gauss'`: the smallest |k| where the PSF k-image drops below 1e-2 of its flux;
    /// the target is 3e-3 there.
    Gauss,
    /// ngmix `'azgauss'`: the annular average crosses 3e-2 of the flux; the target is 9e-3 there.
    AzGauss,
}

/// Metacal settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MetacalConfig {
    /// Shear step (dimensionless reduced shear), default 0.01.
    pub step: f64,
    /// Target PSF recipe, default `Gauss`.
    pub target: TargetPsf,
    /// Noise symmetrisation (ngmix `fixnoise`), default true. Needs square stamps.
    pub fixnoise: bool,
    /// Use `obs.noise` as the noise field when present (ngmix `use_noise_image`), default true;
    /// otherwise draw `N(0,1)·sqrt(1/weight)` from the rng.
    pub use_noise_image: bool,
    /// Add one `N(0, max(psf)/5e4)` field to every output PSF image, as ngmix does when given an
    /// rng. Default false: the output PSF is the exact target Gaussian.
    pub psf_noise: bool,
    /// The size of the periodic grid the five images are computed on (see [`OutputGrid`]),
    /// default [`OutputGrid::Default`]. Not serialised when default, so campaign fingerprints
    /// (and state directories) from before the setting existed stay valid.
    #[serde(skip_serializing_if = "OutputGrid::is_default")]
    pub grid: OutputGrid,
    /// The target PSF's σ as a multiple of the recipe's (`target`), before the `1 + 2|step|`
    /// dilation; default 1 (ngmix's rule). A wider target weights down the frequencies near the
    /// image's Nyquist limit, where an undersampled galaxy image holds aliased power that no
    /// deconvolution can undo (galaxies of the PSF's size on Roman's 0.11″ pixels,
    /// `docs/science.md`). Must lie in [1, 4]. Not serialised when 1 (fingerprints unchanged).
    #[serde(skip_serializing_if = "is_one")]
    pub target_scale: f64,
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

/// The periodic output grid of metacal's inverse FFTs. The operator has long real-space tails
/// (the recipe's sharp cuts in k), so a grid too small wraps them onto the stamp: on native Roman
/// PSF images (65²) with 64-pixel stamps of hlr-1″ galaxies, m moves by 3e-4 between GalSim's
/// 128 grid and a converged one (`docs/science.md`, "the size and S/N grid").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OutputGrid {
    /// `good(2·max(stamp, PSF extent in image pixels, 64))`.
    #[default]
    Default,
    /// `good(2·max(stamp, 64))`, the PSF stamp left out: the size GalSim (and so ngmix) uses for
    /// the galaxies of these simulations, for parity checks when the PSF stamp is the larger.
    Galsim,
    /// `good(4·max(stamp, PSF extent, 64))`: twice the default, for convergence checks.
    Wide,
}

impl OutputGrid {
    fn is_default(&self) -> bool {
        *self == OutputGrid::Default
    }
}

impl Default for MetacalConfig {
    fn default() -> Self {
        Self {
            step: 0.01,
            target: TargetPsf::Gauss,
            fixnoise: true,
            use_noise_image: true,
            psf_noise: false,
            grid: OutputGrid::Default,
            target_scale: 1.0,
        }
    }
}

/// The five metacal observations of one input observation.
#[derive(Clone, Debug, PartialEq)]
pub struct MetacalResult {
    /// Indexed by `MetacalType as usize`: noshear, 1p, 1m, 2p, 2m.
    pub obs: [Observation; 5],
    /// σ of the reconvolution Gaussian in arcsec, after the `1 + 2|step|` dilation.
    pub target_sigma: f64,
}

/// Internal knobs used by the tests (output grid factor, ngmix's −dk/2 grid offset).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Knobs {
    pub out_factor: f64,
    pub offset_grid: bool,
}

impl Default for Knobs {
    fn default() -> Self {
        Self {
            out_factor: 2.0,
            offset_grid: true,
        }
    }
}

/// σ (arcsec) of the target Gaussian for a PSF observation, **before** the metacal dilation.
///
/// # Errors
/// [`Error::InvalidInput`] for non-finite pixels or a singular Jacobian, [`Error::Metacal`] if
/// the PSF sums to ≤ 0 or its k-image never crosses the threshold.
pub fn target_sigma(psf: &PsfObs, kind: TargetPsf) -> Result<f64> {
    check_psf(psf)?;
    let (pr, pc) = psf.image.shape();
    let m = operator::build_psf(psf.image.data(), pr, pc, &psf.jacobian, kind, true)?;
    Ok(m.sigma_t)
}

/// Metacalibrates one observation: the five types with the same target PSF.
///
/// Draws from `rng` only when a noise field must be simulated (`fixnoise` without a usable
/// `obs.noise`: one normal deviate per pixel, row-major) and then, if `psf_noise`, one field for
/// the PSF images.
///
/// # Errors
/// Typed errors naming the problem: non-finite pixels, a PSF that sums to ≤ 0, all weights
/// ≤ 0, a non-square stamp with `fixnoise`, inconsistent shapes, a singular Jacobian.
pub fn metacal(obs: &Observation, cfg: &MetacalConfig, rng: &mut SfRng) -> Result<MetacalResult> {
    metacal_with(obs, cfg, rng, Knobs::default())
}

/// Metacalibrates every epoch of every band independently (each with its own target), and
/// returns one [`MultiBandObsList`] per type, indexed by `MetacalType as usize`.
///
/// # Errors
/// The first error of any epoch.
pub fn metacal_multiband(
    obs: &MultiBandObsList,
    cfg: &MetacalConfig,
    rng: &mut SfRng,
) -> Result<[MultiBandObsList; 5]> {
    let mut out: [MultiBandObsList; 5] = Default::default();
    for band in &obs.bands {
        let mut lists: [Vec<Observation>; 5] = Default::default();
        for o in band {
            let r = metacal(o, cfg, rng)?;
            for (l, ob) in lists.iter_mut().zip(r.obs) {
                l.push(ob);
            }
        }
        for (o, l) in out.iter_mut().zip(lists) {
            o.bands.push(l);
        }
    }
    Ok(out)
}

fn check_psf(psf: &PsfObs) -> Result<()> {
    if !psf.image.all_finite() {
        return Err(Error::InvalidInput(
            "PSF image has non-finite pixels".into(),
        ));
    }
    if psf.image.nrow() == 0 || psf.image.ncol() == 0 {
        return Err(Error::InvalidInput("PSF image is empty".into()));
    }
    check_jac(&psf.jacobian, "PSF jacobian")?;
    Ok(())
}

fn check_jac(j: &crate::jacobian::Jacobian, what: &str) -> Result<()> {
    let d = j.det();
    if !d.is_finite() || d == 0.0 || ![j.row0, j.col0].iter().all(|v| v.is_finite()) {
        return Err(Error::InvalidInput(format!(
            "{what} is singular or not finite (det {d})"
        )));
    }
    Ok(())
}

fn check_obs(obs: &Observation, cfg: &MetacalConfig) -> Result<()> {
    let shape = obs.image.shape();
    if shape.0 == 0 || shape.1 == 0 {
        return Err(Error::InvalidInput("image is empty".into()));
    }
    if obs.weight.shape() != shape {
        return Err(Error::ShapeMismatch {
            what: "weight",
            expected: shape,
            actual: obs.weight.shape(),
        });
    }
    if let Some(n) = &obs.noise
        && n.shape() != shape
    {
        return Err(Error::ShapeMismatch {
            what: "noise",
            expected: shape,
            actual: n.shape(),
        });
    }
    if let Some(m) = &obs.bmask
        && m.len() != shape.0 * shape.1
    {
        return Err(Error::ShapeMismatch {
            what: "bmask",
            expected: shape,
            actual: (m.len(), 1),
        });
    }
    if !obs.image.all_finite() {
        return Err(Error::InvalidInput(
            "image has non-finite (NaN or inf) pixels".into(),
        ));
    }
    if !obs.weight.all_finite() {
        return Err(Error::InvalidInput("weight has non-finite pixels".into()));
    }
    if !obs.weight.data().iter().any(|&w| w > 0.0) {
        return Err(Error::InvalidInput(
            "all weights are ≤ 0 (no usable pixel)".into(),
        ));
    }
    if cfg.fixnoise && !obs.image.is_square() {
        return Err(Error::InvalidInput(format!(
            "noise symmetrisation (fixnoise) needs a square stamp, got {}×{}",
            shape.0, shape.1
        )));
    }
    if !(cfg.step.is_finite() && cfg.step.abs() < 0.5) {
        return Err(Error::Config {
            field: "metacal.step".into(),
            message: format!("{} not in (-0.5, 0.5)", cfg.step),
        });
    }
    if !(1.0..=4.0).contains(&cfg.target_scale) {
        return Err(Error::Config {
            field: "metacal.target_scale".into(),
            message: format!("{} not in [1, 4]", cfg.target_scale),
        });
    }
    check_jac(&obs.jacobian, "jacobian")?;
    check_psf(&obs.psf)
}

/// Image with bad pixels (weight ≤ 0 or bmask ≠ 0) replaced by their 180°-symmetric partner
/// when good, else 0; the image itself (not copied) when no pixel is bad.
pub(crate) fn fill_bad(obs: &Observation) -> std::borrow::Cow<'_, [f64]> {
    let (nr, nc) = obs.image.shape();
    let w = obs.weight.data();
    let bad = |i: usize| w[i] <= 0.0 || obs.bmask.as_ref().is_some_and(|m| m[i] != 0);
    let src = obs.image.data();
    if !(0..src.len()).any(bad) {
        return std::borrow::Cow::Borrowed(src);
    }
    let mut out = src.to_vec();
    for (i, o) in out.iter_mut().enumerate() {
        if bad(i) {
            let (r, c) = (i / nc, i % nc);
            let j = (nr - 1 - r) * nc + (nc - 1 - c);
            *o = if bad(j) { 0.0 } else { src[j] };
        }
    }
    std::borrow::Cow::Owned(out)
}

/// `f(w)`, recomputed only when `w` differs (in its bits) from the previous call's: a uniform
/// weight map costs one evaluation, and every value is the one `f` gives.
fn per_distinct(f: impl Fn(f64) -> f64) -> impl FnMut(f64) -> f64 {
    let mut last = (f64::NAN, f64::NAN);
    move |w| {
        if w.to_bits() != last.0.to_bits() {
            last = (w, f(w));
        }
        last.1
    }
}

/// ngmix's simulated noise: `N(0,1)·sqrt(1/w)`, the median error of the positive-weight pixels
/// where `w ≤ 0`. Draws one deviate per pixel in row-major order.
pub(crate) fn simulate_noise(weight: &Image, rng: &mut SfRng) -> Image {
    // the median is needed only where some weight is ≤ 0 (it costs a sort of the stamp)
    let med = if weight.data().iter().all(|&w| w > 0.0) {
        f64::NAN
    } else {
        let mut errs: Vec<f64> = weight
            .data()
            .iter()
            .filter(|&&w| w > 0.0)
            .map(|&w| (1.0 / w).sqrt())
            .collect();
        errs.sort_by(|a, b| a.total_cmp(b));
        if errs.is_empty() {
            1e15
        } else if errs.len() % 2 == 1 {
            errs[errs.len() / 2]
        } else {
            0.5 * (errs[errs.len() / 2 - 1] + errs[errs.len() / 2])
        }
    };
    let (nr, nc) = weight.shape();
    let mut out = Image::zeros(nr, nc);
    let mut err = per_distinct(|w| (1.0 / w).sqrt());
    for (o, &w) in out.data_mut().iter_mut().zip(weight.data()) {
        let e = if w > 0.0 { err(w) } else { med };
        *o = rng.normal() * e;
    }
    out
}

pub(crate) fn metacal_with(
    obs: &Observation,
    cfg: &MetacalConfig,
    rng: &mut SfRng,
    knobs: Knobs,
) -> Result<MetacalResult> {
    check_obs(obs, cfg)?;
    let (nr, nc) = obs.image.shape();
    let (pr, pc) = obs.psf.image.shape();

    // The complex field: filled image + i·(noise rotated by +90°).
    let img = fill_bad(obs);
    // the complex field in a buffer of the thread's pool (given back after the operator)
    let mut z: Vec<C64> = crate::scratch::take(nr * nc);
    let mut simulated = None;
    if cfg.fixnoise {
        let noise = match (&obs.noise, cfg.use_noise_image) {
            (Some(n), true) => {
                if !n.all_finite() {
                    return Err(Error::InvalidInput(
                        "noise image has non-finite pixels".into(),
                    ));
                }
                n
            }
            _ => simulated.insert(simulate_noise(&obs.weight, rng)),
        };
        // numpy rot90 k=1 of the (square) noise: rot[i][j] = noise[j][nc−1−i]
        let nd = noise.data();
        z.extend(img.chunks_exact(nc).enumerate().flat_map(|(i, row)| {
            row.iter()
                .enumerate()
                .map(move |(j, &a)| C64::new(a, nd[j * nc + (nc - 1 - i)]))
        }));
    } else {
        z.extend(img.iter().map(|&a| C64::new(a, 0.0)));
    }
    if let Some(n) = simulated {
        n.recycle();
    }

    let rec = operator::reconvolver(
        nr,
        nc,
        &obs.jacobian,
        obs.psf.image.data(),
        pr,
        pc,
        &obs.psf.jacobian,
        cfg.step,
        cfg.target,
        match cfg.grid {
            OutputGrid::Wide => 2.0 * knobs.out_factor,
            OutputGrid::Default | OutputGrid::Galsim => knobs.out_factor,
        },
        cfg.grid != OutputGrid::Galsim,
        knobs.offset_grid,
        cfg.target_scale,
    )?;
    let sigma = rec.sigma;
    let outs_c = rec.apply(&z, cfg.fixnoise);
    crate::scratch::recycle(z);

    // Output PSF.
    let psf_max = obs.psf.image.max();
    let psf_err = psf_max / 5e4;
    // the dilated target on the PSF stamp (at most GRID_PSF_EXTENT_MAX image pixels across),
    // drawn once per cached reconvolver
    let mut psf_img = rec.psf_image(|| {
        let (opr, opc) = operator::output_psf_shape(pr, pc, &obs.psf.jacobian, &obs.jacobian);
        gaussian_stamp(opr, opc, &obs.psf.jacobian, sigma, rec.psf_flux)
    });
    if cfg.psf_noise {
        for v in psf_img.data_mut() {
            *v += psf_err * rng.normal();
        }
    }
    let psf_w = if psf_err > 0.0 {
        1.0 / (psf_err * psf_err)
    } else {
        1.0
    };
    let (pcr, pcc) = psf_img.true_center();
    let psf_out = PsfObs::new(psf_img, psf_w, obs.psf.jacobian.with_center(pcr, pcc));

    let mut weight = obs.weight.clone();
    if cfg.fixnoise {
        // halved, as ngmix computes it
        let mut half = per_distinct(|w| 1.0 / (1.0 / w + 1.0 / w));
        for w in weight.data_mut() {
            if *w > 0.0 {
                *w = half(*w);
            }
        }
    }

    if outs_c.iter().any(|o| o.len() != nr * nc) {
        return Err(Error::Metacal("internal: output image size".into()));
    }
    // Re(out) + rot90(Im(out), 3) with fixnoise (numpy k=3: rot[i][j] = a[nr−1−j][i])
    let obs: [Observation; 5] = outs_c.map(|out| Observation {
        image: Image::from_vec(nr, nc, out).expect("sizes checked above"),
        weight: weight.clone(),
        noise: obs.noise.clone(),
        bmask: obs.bmask.clone(),
        jacobian: obs.jacobian,
        psf: psf_out.clone(),
    });
    weight.recycle();
    psf_out.recycle();
    Ok(MetacalResult {
        obs,
        target_sigma: sigma,
    })
}

/// A round Gaussian of σ `sigma` (arcsec) and total flux `flux`, point-sampled (density × pixel
/// area) on an `nr × nc` stamp centred on its true centre, with the Jacobian's linear part.
pub(crate) fn gaussian_stamp(
    nr: usize,
    nc: usize,
    jac: &crate::jacobian::Jacobian,
    sigma: f64,
    flux: f64,
) -> Image {
    let (cr, cc) = ((nr as f64 - 1.0) / 2.0, (nc as f64 - 1.0) / 2.0);
    let j = jac.with_center(cr, cc);
    let norm = flux * j.area() / (2.0 * std::f64::consts::PI * sigma * sigma);
    Image::from_fn(nr, nc, |r, c| {
        let (v, u) = j.vu(r as f64, c as f64);
        norm * (-(u * u + v * v) / (2.0 * sigma * sigma)).exp()
    })
}
