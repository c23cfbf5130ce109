//! Postage-stamp coadds in the manner of psc (`meds-psc-roman-imsim.md` §B; the paper's
//! Sec. 4.1): the epochs of one object in one band are resampled onto one flat grid and
//! averaged, their PSFs likewise, so that metacal measures one image instead of six.
//!
//! # The algorithm
//! 1. **Usable epochs.** An epoch is left out when its image sums to zero or fewer than
//!    `min_good_fraction` (80 %, roman_imsim's rule) of its pixels have weight > 0 and no
//!    mask bit. None left: [`CoaddError::NoUsableEpoch`].
//! 2. **Output grid.** A diagonal (flat) Jacobian of `pixel_factor` (0.8, the paper's choice)
//!    times the first usable epoch's linear pixel scale, centred on the stamp's true centre
//!    ((n − 1)/2) where the object is; the side covers the same sky as the largest input
//!    stamp (`⌈n_in / pixel_factor⌉`, made the parity of `n_in`). The coadd PSF is drawn
//!    on its own grid: the coadd scale divided by the epochs' PSF oversampling (the ratio of
//!    the first epoch's image scale to its PSF scale, rounded), so an oversampled epoch PSF
//!    gives an oversampled coadd PSF with its own Jacobian.
//! 3. **Resampling.** Each epoch is a continuous surface brightness: its pixel values
//!    interpolated with a Lanczos-3 kernel in its own pixel coordinates, divided by its pixel
//!    area (GalSim's `InterpolatedImage(x_interpolant='lanczos3')`, as psc builds it). The
//!    coadd pixel is that surface brightness at the pixel's centre times the coadd pixel area
//!    (psc draws with `method='no_pixel'`: the inputs already hold their pixel response). The
//!    default kernel is the plain Lanczos-3; [`CoaddInterpolant::Lanczos3Dc`] divides each
//!    axis's taps by their sum, which conserves a constant image exactly, as GalSim's
//!    `conserve_dc` does with a 5-term series (residual 7.3e-6, `roman-galsim.md` §7.2):
//!    that is psc's kernel, and it costs m (see [`CoaddInterpolant`]). Taps outside an
//!    input stamp read zero, as GalSim's do.
//! 4. **Weights.** Epoch `i` weighs `wᵢ = max(weight map)` (psc's `weight_type='noise'`,
//!    a constant per epoch), normalised to sum to one.
//! 5. **Masks** (not in psc, whose callers mask): an epoch whose kernel footprint at a coadd
//!    pixel touches a masked input pixel (weight ≤ 0 or a mask bit) is left out of that
//!    coadd pixel, and the other epochs' weights are renormalised there. A pixel no epoch
//!    covers gets weight 0 and a mask bit.
//! 6. **PSF.** Each epoch's PSF image, normalised to unit sum, is resampled with its own
//!    Jacobian onto the PSF grid and averaged with the global weights `wᵢ` (the per-pixel
//!    mask renormalisation of step 5 is not applied to the PSF, as in any stamp coadd).
//!    psc interpolates the PSF image as given ([`CoaddPsf::Direct`]). For a PSF image
//!    oversampled k times that resampling is nearly exact, while each image went through
//!    Lanczos-3 on its coarse native grid, which smooths it; the default
//!    ([`CoaddPsf::Matched`]) puts the PSF through the same native-grid resampling, averaged
//!    over the k² sub-pixel phases, so the coadd PSF carries the smoothing the image has.
//!    Neither carries the aliasing of an undersampled image, which depends on the object's
//!    sub-pixel phase in each epoch.
//! 7. **Noise.** The epochs' noise images (metacal's symmetrisation input) are coadded exactly
//!    like the images. The weight map is the exact inverse variance of each coadd pixel
//!    for independent input pixels, `1/Σᵢ (wᵢ/W)² (A/Aᵢ)² Σ_taps K² σ²_tap`; psc instead
//!    sets a constant `1/var(coadded noise)`, the stamp mean of the same quantity plus its
//!    sampling noise. Interpolation correlates neighbouring coadd pixels; the noise image
//!    carries that, the weight map does not (as in psc).
//!
//! The coadd of an undersampled band is aliased: resampling cannot undo the undersampling of
//! each epoch (psc does not claim to; imcom would). [`coadd_sampling_factor`] gives the
//! sampling factor Q the coadd grid would have for a Nyquist-limited band (the paper's Table 5
//! column: the native Q over `pixel_factor`).

use crate::image::{BitMask, Image};
use crate::jacobian::Jacobian;
use crate::observation::{ObsList, Observation, PsfObs};
use serde::{Deserialize, Serialize};

/// How epochs are coadded (`[variants.measure.input.coadd]` in a campaign file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoaddSpec {
    /// Coadd pixel scale over the first epoch's native scale (0.8, the paper's choice).
    pub pixel_factor: f64,
    /// An epoch needs at least this fraction of good pixels (0.8, roman_imsim).
    pub min_good_fraction: f64,
    /// How an oversampled epoch PSF is resampled onto the coadd PSF grid (module docs,
    /// step 6).
    pub psf: CoaddPsf,
    /// The resampling kernel (module docs, step 3).
    pub interpolant: CoaddInterpolant,
}

/// The resampling kernel of a coadd ([`CoaddSpec::interpolant`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CoaddInterpolant {
    /// Lanczos-3, `sinc(x)·sinc(x/3)` over its integral (0.99706) (default). The
    /// reconstruction of a well-sampled image is that image convolved with the kernel,
    /// whatever its sub-pixel phase, so an image and its PSF resampled at different phases
    /// stay consistent, and its flux is kept; a constant image comes out with a ripple of
    /// ±0.6 % at the pixel period.
    #[default]
    Lanczos3,
    /// Lanczos-3 with its taps divided by their sum on each axis: a constant image comes out
    /// constant, as with GalSim's `'lanczos3'` (`conserve_dc=True`) that psc uses. The
    /// division multiplies the reconstruction by a function of the sub-pixel phase, which
    /// differs between an image and its PSF: on noiseless ring pairs with a well-sampled PSF
    /// (`coadd::tests::metacal_on_a_well_sampled_coadd_gives_the_g2_response`) the coadd's
    /// m1 is 1.4e-4 above the epochs' joint fit with it and 0.5e-4 with `lanczos3`.
    Lanczos3Dc,
}

/// How each epoch's PSF image is resampled for the coadd PSF ([`CoaddSpec::psf`]). The two
/// agree when the epoch PSFs are drawn at the image's pixel scale.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CoaddPsf {
    /// Interpolate the PSF image as given (psc): an oversampled PSF is resampled almost
    /// exactly, while the images' own resampling (Lanczos-3 on the native grid) smooths them
    /// by the kernel's transfer function, which the coadd PSF then lacks.
    Direct,
    /// Put the PSF through the images' resampling: each of the k² native-pixel sub-lattices
    /// of a k-times oversampled PSF image (the samples an exposure at that sub-pixel phase
    /// records) is Lanczos-3 interpolated on the native grid, and the k² results averaged,
    /// so the coadd PSF carries the same kernel smoothing as the coadd image (default). On
    /// 8 noiseless H158 ring pairs (three epochs) m1 = (−0.00 ± 0.10) % with it and
    /// (−1.8 ± 1.2) % with `direct` (`hlis::sim::tests`).
    #[default]
    Matched,
}

impl Default for CoaddSpec {
    fn default() -> Self {
        Self {
            pixel_factor: 0.8,
            min_good_fraction: 0.8,
            psf: CoaddPsf::Matched,
            interpolant: CoaddInterpolant::Lanczos3,
        }
    }
}

impl CoaddSpec {
    /// Checks the fields; errors name the field under `prefix`.
    ///
    /// # Errors
    /// [`crate::Error::Config`] for the first invalid field.
    pub fn validate(&self, prefix: &str) -> crate::Result<()> {
        let bad = |f: &str, m: String| crate::Error::Config {
            field: format!("{prefix}.{f}"),
            message: m,
        };
        if !(self.pixel_factor >= 0.25 && self.pixel_factor <= 2.0) {
            return Err(bad(
                "pixel_factor",
                format!("must be in [0.25, 2], got {}", self.pixel_factor),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_good_fraction) {
            return Err(bad(
                "min_good_fraction",
                format!("must be in [0, 1], got {}", self.min_good_fraction),
            ));
        }
        Ok(())
    }
}

/// Why no coadd was made.
#[derive(Clone, Debug, PartialEq)]
pub enum CoaddError {
    /// Every epoch failed the usable-epoch test (step 1).
    NoUsableEpoch,
    /// An epoch's PSF image sums to zero or is not finite.
    BadPsf(usize),
}

impl std::fmt::Display for CoaddError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CoaddError::NoUsableEpoch => write!(f, "no usable epoch to coadd"),
            CoaddError::BadPsf(i) => write!(f, "epoch {i}: the PSF image sums to zero"),
        }
    }
}

/// A coadd and what went into it.
#[derive(Clone, Debug)]
pub struct Coadd {
    /// The coadd observation (image, weight, noise when every used epoch has one, mask of
    /// uncovered pixels, flat Jacobian, coadd PSF).
    pub obs: Observation,
    /// Indices of the epochs used.
    pub used: Vec<usize>,
    /// Fraction of coadd pixels where at least one used epoch was left out for a mask.
    pub masked_fraction: f64,
}

/// Mask bit of a coadd pixel that no epoch covers.
pub const UNCOVERED: u32 = 1;

/// The Lanczos-3 kernel `sinc(x)·sinc(x/3)` for |x| < 3.
#[inline]
fn lanczos3(x: f64) -> f64 {
    let ax = x.abs();
    if ax >= 3.0 {
        0.0
    } else if ax < 1e-12 {
        1.0
    } else {
        let px = std::f64::consts::PI * x;
        3.0 * px.sin() * (px / 3.0).sin() / (px * px)
    }
}

/// `∫ L(x) dx` of the Lanczos-3 kernel, 0.99706 (`1 − 2 Σⱼ L̂(j)`): the plain kernel is
/// divided by it, so that a profile keeps its flux.
fn lanczos3_integral() -> f64 {
    static I: std::sync::OnceLock<f64> = std::sync::OnceLock::new();
    *I.get_or_init(|| {
        // Composite Simpson on [0, 3] (the kernel is even and smooth): error ≪ 1e-12.
        let n = 30_000;
        let h = 3.0 / n as f64;
        let mut sum = lanczos3(0.0) + lanczos3(3.0);
        for i in 1..n {
            sum += if i % 2 == 1 { 4.0 } else { 2.0 } * lanczos3(i as f64 * h);
        }
        2.0 * sum * h / 3.0
    })
}

/// The six taps of one axis at position `x`: first index and weights, divided by their sum
/// when `dc` (a constant image then interpolates to itself), else by the kernel's integral.
#[inline]
fn taps(x: f64, dc: bool) -> (i64, [f64; 6]) {
    let f = x.floor();
    let first = f as i64 - 2;
    let mut w = [0.0; 6];
    let mut s = 0.0;
    for (k, wk) in w.iter_mut().enumerate() {
        *wk = lanczos3(x - (first + k as i64) as f64);
        s += *wk;
    }
    let norm = if dc { s } else { lanczos3_integral() };
    for wk in &mut w {
        *wk /= norm;
    }
    (first, w)
}

/// One epoch's surface brightness at a point, resampled: the interpolated pixel value, and
/// the sum of squared kernel weights over its variance (`Σ K²/wpix`) when `weight` is given.
/// `None` when a tap with a nonzero kernel weight hits a masked pixel.
struct Sample {
    value: f64,
    noise: f64,
    var: f64,
}

#[allow(clippy::too_many_arguments)]
fn sample(
    image: &Image,
    noise: Option<&Image>,
    good: Option<&[bool]>,
    weight: Option<&Image>,
    row: f64,
    col: f64,
    dc: bool,
) -> Option<Sample> {
    let (nr, nc) = image.shape();
    let (r0, wr) = taps(row, dc);
    let (c0, wc) = taps(col, dc);
    let mut out = Sample {
        value: 0.0,
        noise: 0.0,
        var: 0.0,
    };
    for (i, &a) in wr.iter().enumerate() {
        let r = r0 + i as i64;
        if r < 0 || r >= nr as i64 || a == 0.0 {
            continue;
        }
        let r = r as usize;
        for (j, &b) in wc.iter().enumerate() {
            let c = c0 + j as i64;
            if c < 0 || c >= nc as i64 || b == 0.0 {
                continue;
            }
            let p = r * nc + c as usize;
            if let Some(g) = good
                && !g[p]
            {
                return None;
            }
            let k = a * b;
            out.value += k * image.data()[p];
            if let Some(n) = noise {
                out.noise += k * n.data()[p];
            }
            if let Some(w) = weight {
                out.var += k * k / w.data()[p];
            }
        }
    }
    Some(out)
}

/// Side of a resampled stamp: covers `n` input pixels of scale `s_in` with pixels of `s_out`,
/// keeping `n`'s parity (so the centre stays on a pixel centre or a pixel corner).
fn output_side(n: usize, s_in: f64, s_out: f64) -> usize {
    let mut m = ((n as f64) * s_in / s_out - 1e-9).ceil().max(1.0) as usize;
    if m % 2 != n % 2 {
        m += 1;
    }
    m
}

/// Whether each pixel of `obs` is good (weight > 0, finite, no mask bit).
fn good_pixels(obs: &Observation) -> Vec<bool> {
    let w = obs.weight.data();
    let im = obs.image.data();
    (0..w.len())
        .map(|p| {
            w[p] > 0.0
                && w[p].is_finite()
                && im[p].is_finite()
                && obs.bmask.as_ref().is_none_or(|m| m[p] == 0)
        })
        .collect()
}

/// Fraction of an observation's good pixels (weight > 0, finite, no mask bit): the
/// usable-epoch test of step 1, also used by `measure.input.min_good_fraction`.
pub fn good_fraction(obs: &Observation) -> f64 {
    let g = good_pixels(obs);
    g.iter().filter(|&&x| x).count() as f64 / g.len().max(1) as f64
}

/// The sampling factor of the coadd grid of `band` (paper Table 5): the native
/// [`crate::roman::bandpass::sampling_factor`] over `pixel_factor` (0.88, 1.08, 1.31 native →
/// 1.10, 1.35, 1.64 at 0.8).
pub fn coadd_sampling_factor(band: crate::render::Band, pixel_factor: f64) -> f64 {
    crate::roman::bandpass::sampling_factor(band) / pixel_factor
}

/// Coadds the epochs of one band (see the module docs).
///
/// # Errors
/// [`CoaddError`] when no epoch is usable or a used epoch's PSF sums to zero.
pub fn coadd(list: &ObsList, spec: &CoaddSpec) -> Result<Coadd, CoaddError> {
    coadd_weighted(list, None, spec)
}

/// The flux-weighted multi-band coadd: every band's epochs in one image, weighted as in one
/// band (step 4), and a PSF whose epochs are weighted by `wᵢ` times their band's flux
/// `fluxes[b]` (negative fluxes count as 0). For a galaxy of the same shape in every band
/// the image is then that galaxy convolved with the coadd PSF, whatever its colours.
/// `Coadd::used` indexes the bands' epochs in order (band 0's first).
///
/// # Errors
/// As [`coadd`].
///
/// # Panics
/// If `fluxes` does not have one entry per band.
pub fn coadd_bands(
    bands: &[ObsList],
    fluxes: &[f64],
    spec: &CoaddSpec,
) -> Result<Coadd, CoaddError> {
    assert_eq!(bands.len(), fluxes.len(), "one flux per band");
    let list: ObsList = bands.iter().flatten().cloned().collect();
    let flux_of: Vec<f64> = bands
        .iter()
        .zip(fluxes)
        .flat_map(|(l, f)| std::iter::repeat_n(f.max(0.0), l.len()))
        .collect();
    coadd_weighted(&list, Some(&flux_of), spec)
}

/// [`coadd`], with the PSF's epoch weights multiplied by `psf_factor[i]` when given.
fn coadd_weighted(
    list: &ObsList,
    psf_factor: Option<&[f64]>,
    spec: &CoaddSpec,
) -> Result<Coadd, CoaddError> {
    let mut used = Vec::new();
    let mut goods = Vec::new();
    for (i, o) in list.iter().enumerate() {
        let g = good_pixels(o);
        let frac = g.iter().filter(|&&x| x).count() as f64 / g.len().max(1) as f64;
        let sum = o.image.sum();
        if sum != 0.0 && sum.is_finite() && frac >= spec.min_good_fraction {
            used.push(i);
            goods.push(g);
        }
    }
    let Some(&first) = used.first() else {
        return Err(CoaddError::NoUsableEpoch);
    };
    let dc = spec.interpolant == CoaddInterpolant::Lanczos3Dc;
    // Epoch weights (step 4).
    let wmax: Vec<f64> = used
        .iter()
        .zip(&goods)
        .map(|(&i, g)| {
            list[i]
                .weight
                .data()
                .iter()
                .zip(g)
                .filter(|(_, ok)| **ok)
                .map(|(w, _)| *w)
                .fold(0.0, f64::max)
        })
        .collect();
    let wsum: f64 = wmax.iter().sum();
    let w: Vec<f64> = wmax.iter().map(|x| x / wsum).collect();
    // Output grids (step 2).
    let e0 = &list[first];
    let s_in = e0.jacobian.scale();
    let scale = spec.pixel_factor * s_in;
    let n_in = used
        .iter()
        .map(|&i| list[i].image.nrow().max(list[i].image.ncol()))
        .max()
        .unwrap_or(1);
    let n = output_side(n_in, s_in, scale);
    let c = (n as f64 - 1.0) / 2.0;
    let jac = Jacobian::from_scale(c, c, scale);
    let area = jac.area();
    let have_noise = used.iter().all(|&i| list[i].noise.is_some());
    let mut image = Image::zeros(n, n);
    let mut noise = have_noise.then(|| Image::zeros(n, n));
    let mut weight = Image::zeros(n, n);
    let mut bmask: BitMask = vec![0; n * n];
    let mut partial = 0usize;
    let mut samples: Vec<Option<Sample>> = Vec::with_capacity(used.len());
    for r in 0..n {
        for col in 0..n {
            let (v, u) = jac.vu(r as f64, col as f64);
            samples.clear();
            for (&i, g) in used.iter().zip(&goods) {
                let o = &list[i];
                let (ri, ci) = o.jacobian.rowcol(v, u);
                samples.push(sample(
                    &o.image,
                    o.noise.as_ref(),
                    Some(g),
                    Some(&o.weight),
                    ri,
                    ci,
                    dc,
                ));
            }
            let wp: f64 = samples
                .iter()
                .zip(&w)
                .filter(|(s, _)| s.is_some())
                .map(|(_, wi)| wi)
                .sum();
            if samples.iter().any(|s| s.is_none()) {
                partial += 1;
            }
            let p = r * n + col;
            if wp <= 0.0 {
                bmask[p] = UNCOVERED;
                continue;
            }
            let (mut val, mut nval, mut var) = (0.0, 0.0, 0.0);
            for ((s, wi), &i) in samples.iter().zip(&w).zip(&used) {
                if let Some(s) = s {
                    let a = wi / wp * area / list[i].jacobian.area();
                    val += a * s.value;
                    nval += a * s.noise;
                    var += a * a * s.var;
                }
            }
            image.data_mut()[p] = val;
            if let Some(nz) = &mut noise {
                nz.data_mut()[p] = nval;
            }
            weight.data_mut()[p] = if var > 0.0 { 1.0 / var } else { 0.0 };
        }
    }
    let pw = match psf_factor {
        None => w.clone(),
        Some(f) => {
            let raw: Vec<f64> = used.iter().zip(&w).map(|(&i, wi)| wi * f[i]).collect();
            let t: f64 = raw.iter().sum();
            if t > 0.0 {
                raw.iter().map(|x| x / t).collect()
            } else {
                w.clone()
            }
        }
    };
    let psf = coadd_psf(list, &used, &pw, scale, spec.psf, dc)?;
    let obs = Observation {
        image,
        weight,
        noise,
        bmask: bmask.iter().any(|&b| b != 0).then_some(bmask),
        jacobian: jac,
        psf,
    };
    Ok(Coadd {
        obs,
        used,
        masked_fraction: partial as f64 / (n * n) as f64,
    })
}

/// The weighted coadd of the used epochs' unit-sum PSFs on the PSF grid (step 6).
fn coadd_psf(
    list: &ObsList,
    used: &[usize],
    w: &[f64],
    scale: f64,
    mode: CoaddPsf,
    dc: bool,
) -> Result<PsfObs, CoaddError> {
    let e0 = &list[used[0]];
    let k = oversampling(e0) as f64;
    let pscale = scale / k;
    let np_in = used
        .iter()
        .map(|&i| list[i].psf.image.nrow().max(list[i].psf.image.ncol()))
        .max()
        .unwrap_or(1);
    let np = output_side(np_in, e0.psf.jacobian.scale(), pscale);
    let pc = (np as f64 - 1.0) / 2.0;
    let pjac = Jacobian::from_scale(pc, pc, pscale);
    let mut out = Image::zeros(np, np);
    for (&i, &wi) in used.iter().zip(w) {
        let p = &list[i].psf;
        let s = p.image.sum();
        if !(s.is_finite() && s != 0.0) {
            return Err(CoaddError::BadPsf(i));
        }
        let a = wi / s * pjac.area() / p.jacobian.area();
        let ki = match mode {
            CoaddPsf::Direct => 1,
            CoaddPsf::Matched => oversampling(&list[i]),
        };
        let phase_weight = 1.0 / (ki * ki) as f64;
        let kf = ki as f64;
        // The taps of each sub-lattice phase along each axis, once per output pixel.
        let (mut rt, mut ct) = (Vec::with_capacity(ki), Vec::with_capacity(ki));
        for r in 0..np {
            for c in 0..np {
                let (v, u) = pjac.vu(r as f64, c as f64);
                let (ri, ci) = p.jacobian.rowcol(v, u);
                rt.clear();
                ct.clear();
                for ph in 0..ki {
                    rt.push(taps((ri - ph as f64) / kf, dc));
                    ct.push(taps((ci - ph as f64) / kf, dc));
                }
                let mut x = 0.0;
                for (pr, row_taps) in rt.iter().enumerate() {
                    for (pcol, col_taps) in ct.iter().enumerate() {
                        x += sample_lattice(&p.image, ki, [pr, pcol], row_taps, col_taps);
                    }
                }
                out.data_mut()[r * np + c] += a * phase_weight * x;
            }
        }
    }
    Ok(PsfObs::new(out, 1.0, pjac))
}

/// How many PSF pixels an epoch's image pixel spans (its PSF oversampling, rounded).
fn oversampling(o: &Observation) -> usize {
    (o.jacobian.scale() / o.psf.jacobian.scale())
        .round()
        .max(1.0) as usize
}

/// Lanczos-3 interpolation, with the row and column taps of [`taps`] (taken at the sub-lattice's
/// own coordinates, `(fine − phase) / k`), of the sub-lattice of every `k`-th pixel of `image`
/// starting at `phase`: the samples an exposure of the native pixel (k fine pixels) would
/// record at that sub-pixel phase. `k = 1`: the whole image.
fn sample_lattice(
    image: &Image,
    k: usize,
    phase: [usize; 2],
    &(r0, wr): &(i64, [f64; 6]),
    &(c0, wc): &(i64, [f64; 6]),
) -> f64 {
    let (nr, nc) = image.shape();
    let mut x = 0.0;
    for (i, &a) in wr.iter().enumerate() {
        let r = phase[0] as i64 + k as i64 * (r0 + i as i64);
        if r < 0 || r >= nr as i64 || a == 0.0 {
            continue;
        }
        let base = r as usize * nc;
        for (j, &b) in wc.iter().enumerate() {
            let c = phase[1] as i64 + k as i64 * (c0 + j as i64);
            if c < 0 || c >= nc as i64 {
                continue;
            }
            x += a * b * image.data()[base + c as usize];
        }
    }
    x
}

#[cfg(test)]
mod tests;
