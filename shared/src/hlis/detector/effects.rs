//! The detector effects, one public function each, acting on an [`Image`] in electrons.
//!
//! Formulas follow `galsim/detectors.py` and `galsim/roman/roman_detectors.py` (GalSim 2.8.5),
//! summarised in docs `roman-galsim.md` section 4. [`expose`](super::expose) chains them.

use crate::error::{Error, Result};
use crate::image::{BitMask, Image};
use crate::rng::SfRng;
use serde::{Deserialize, Serialize};

/// Sets negative pixels to 0 (GalSim's `Image.replaceNegative(0)`, the first step of
/// `galsim.roman.allDetectorEffects`). Returns how many pixels were changed.
pub fn clip_negative(img: &mut Image) -> usize {
    let mut n = 0;
    for v in img.data_mut() {
        if *v < 0.0 {
            *v = 0.0;
            n += 1;
        }
    }
    n
}

fn check_nonnegative(img: &Image, what: &str) -> Result<()> {
    if let Some((i, v)) = img
        .data()
        .iter()
        .enumerate()
        .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
    {
        return Err(Error::InvalidInput(format!(
            "{what}: pixel {i} (row {}, col {}) is {v}; it must be finite and ≥ 0",
            i / img.ncol().max(1),
            i % img.ncol().max(1)
        )));
    }
    Ok(())
}

/// Replaces every pixel by a Poisson deviate of that mean ([`poisson_deviate`]; GalSim's
/// `PoissonNoise` on an image whose values are the expected counts). Row-major order, one
/// stream.
///
/// # Errors
/// [`Error::InvalidInput`] for a negative or non-finite pixel (GalSim needs `replaceNegative`
/// first too).
pub fn poisson(img: &mut Image, rng: &mut SfRng) -> Result<()> {
    check_nonnegative(img, "poisson")?;
    for v in img.data_mut() {
        *v = poisson_deviate(rng, *v);
    }
    Ok(())
}

/// `ln k!`: a table below 10, Stirling's series to 1/k⁷ above (error < 2e-14 at k = 10).
pub(super) fn ln_factorial(k: f64) -> f64 {
    const T: [f64; 10] = [
        0.0,
        0.0,
        std::f64::consts::LN_2,
        1.791_759_469_228_055,
        3.178_053_830_347_945_6,
        4.787_491_742_782_046,
        6.579_251_212_010_101,
        8.525_161_361_065_415,
        10.604_602_902_745_25,
        12.801_827_480_081_469,
    ];
    if k < 10.0 {
        return T[k as usize];
    }
    let r = 1.0 / k;
    let r2 = r * r;
    k * k.ln() - k
        + 0.5 * (std::f64::consts::TAU * k).ln()
        + r * (1.0 / 12.0 - r2 * (1.0 / 360.0 - r2 * (1.0 / 1260.0 - r2 / 1680.0)))
}

/// A Poisson deviate of mean `lambda` (0 for `lambda ≤ 0`): sequential inversion with one
/// uniform below 10, Hörmann's transformed rejection with squeeze (PTRS, Insurance Math. Econ.
/// 12, 39, 1993) at and above 10. Exact in distribution at every mean; about two uniforms per
/// deviate at sky levels, where `SfRng::poisson`'s split-and-multiply needs about a hundred.
pub fn poisson_deviate(rng: &mut SfRng, lambda: f64) -> f64 {
    if lambda <= 0.0 {
        return 0.0;
    }
    if lambda < 10.0 {
        let u = rng.uniform();
        let mut p = (-lambda).exp();
        let mut cdf = p;
        let mut k = 0.0;
        // the cdf reaches u within a few dozen terms; the bound only guards rounding at u → 1
        while u > cdf && k < 200.0 {
            k += 1.0;
            p *= lambda / k;
            cdf += p;
        }
        return k;
    }
    let slam = lambda.sqrt();
    let loglam = lambda.ln();
    let b = 0.931 + 2.53 * slam;
    let a = -0.059 + 0.024_83 * b;
    let inv_alpha = 1.1239 + 1.1328 / (b - 3.4);
    let vr = 0.9277 - 3.6224 / (b - 2.0);
    loop {
        let u = rng.uniform() - 0.5;
        let v = rng.uniform();
        let us = 0.5 - u.abs();
        let k = ((2.0 * a / us + b) * u + lambda + 0.43).floor();
        if us >= 0.07 && v <= vr {
            return k;
        }
        if k < 0.0 || (us < 0.013 && v > us) {
            continue;
        }
        if v.ln() + inv_alpha.ln() - (a / (us * us) + b).ln()
            <= -lambda + k * loglam - ln_factorial(k)
        {
            return k;
        }
    }
}

/// Reciprocity failure of one pixel: `p · (p / (t · p′))^(α / ln 10)`, i.e. `p^(1+a) / (t p′)^a`
/// with `a = α / ln 10` (GalSim `Image.addReciprocityFailure`; α per decade of flux, `p′` the
/// base flux in e-/s at which the gain is calibrated, `t` the exposure time in s).
#[inline]
pub fn reciprocity_value(p: f64, exptime: f64, alpha: f64, base_flux: f64) -> f64 {
    let a = alpha / std::f64::consts::LN_10;
    if p == 0.0 {
        return 0.0;
    }
    p * (p / (exptime * base_flux)).powf(a)
}

/// Applies [`reciprocity_value`] to every pixel.
///
/// # Errors
/// [`Error::InvalidInput`] for a negative or non-finite pixel (GalSim warns and returns NaN
/// there; the chain clips negatives to 0 before this step, as `allDetectorEffects` does).
pub fn reciprocity_failure(
    img: &mut Image,
    exptime: f64,
    alpha: f64,
    base_flux: f64,
) -> Result<()> {
    check_nonnegative(img, "reciprocity failure")?;
    for v in img.data_mut() {
        *v = reciprocity_value(*v, exptime, alpha, base_flux);
    }
    Ok(())
}

/// Rounds every pixel to the nearest integer, ties to even: GalSim's `Image.quantize`, which is
/// `numpy.round` (2.5 → 2, 3.5 → 4).
pub fn quantize(img: &mut Image) {
    for v in img.data_mut() {
        *v = v.round_ties_even();
    }
}

/// Adds dark current: an independent Poisson deviate of mean `mean` (= dark rate × exposure
/// time) to every pixel (GalSim `DeviateNoise(PoissonDeviate(rng, dark_current·exptime))`).
pub fn add_dark_current(img: &mut Image, mean: f64, rng: &mut SfRng) {
    for v in img.data_mut() {
        *v += poisson_deviate(rng, mean);
    }
}

/// The parameters of GalSim's Fermi persistence model (`galsim.roman.persistence_fermi_parameters`,
/// "H4RG-lo", the conservative model at low fluence).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FermiPersistence {
    /// Amplitude A, e-/s.
    pub a_amp: f64,
    /// Fermi edge x0, e-.
    pub x0: f64,
    /// Fermi width dx, e-.
    pub dx: f64,
    /// Power-law index of the fluence dependence, `a`.
    pub alpha: f64,
    /// Power-law index of the time decay, `r`.
    pub r: f64,
    /// Half well, e-: below it the model is linear in the fluence.
    pub half_well: f64,
}

impl Default for FermiPersistence {
    /// `[A, x0, dx, a, r, half_well] = [0.017, 60000, 50000, 0.045, 1.0, 50000]`.
    fn default() -> Self {
        Self {
            a_amp: 0.017,
            x0: 60_000.0,
            dx: 50_000.0,
            alpha: 0.045,
            r: 1.0,
            half_well: 50_000.0,
        }
    }
}

impl FermiPersistence {
    /// Persistence current in e-/s, `t` seconds after an exposure that left `x` e- in the pixel:
    /// `A (x/x0)^a (t/1000 s)^(−r) / (exp(−(x−x0)/dx) + 1)` above the half well, linear in `x`
    /// below it (`P(half_well, t) · x / half_well`), 0 for `x ≤ 0` (`fermi_linear` in
    /// `roman_detectors.py`).
    pub fn current(&self, x: f64, t: f64) -> f64 {
        let p = |x: f64| {
            self.a_amp * (x / self.x0).powf(self.alpha) * (t / 1000.0).powf(-self.r)
                / ((-(x - self.x0) / self.dx).exp() + 1.0)
        };
        if x > self.half_well {
            p(x)
        } else if x > 0.0 {
            p(self.half_well) * x / self.half_well
        } else {
            0.0
        }
    }
}

/// Adds the persistence left by previous exposures (most recent first, each the same shape as
/// `img`, in e- before read-out effects): `img += P(prev_i, (0.5 + i)·t) · t`
/// (`galsim.roman.applyPersistence(method='fermi')`; slews and resets are ignored, as in GalSim).
///
/// # Errors
/// [`Error::ShapeMismatch`] if a previous exposure's shape differs.
pub fn add_persistence(
    img: &mut Image,
    previous: &[Image],
    exptime: f64,
    model: &FermiPersistence,
) -> Result<()> {
    for p in previous {
        if p.shape() != img.shape() {
            return Err(Error::ShapeMismatch {
                what: "previous exposure",
                expected: img.shape(),
                actual: p.shape(),
            });
        }
    }
    for (i, p) in previous.iter().enumerate() {
        let t = (0.5 + i as f64) * exptime;
        for (v, x) in img.data_mut().iter_mut().zip(p.data()) {
            *v += model.current(*x, t) * exptime;
        }
    }
    Ok(())
}

/// Clips pixels above `level` to `level` and sets `bit` in their mask entries (roman_imsim's
/// `detector.py::nonlinearity`: `dq[im > saturation] = 1`, then `clip(im, None, saturation)`).
/// A pixel exactly at the level is not saturated. Returns the number of saturated pixels.
///
/// # Errors
/// [`Error::ShapeMismatch`] if the mask length differs from the image's pixel count.
pub fn saturate(img: &mut Image, level: f64, bmask: &mut BitMask, bit: u32) -> Result<usize> {
    if bmask.len() != img.data().len() {
        return Err(Error::ShapeMismatch {
            what: "bit mask",
            expected: img.shape(),
            actual: (bmask.len(), 1),
        });
    }
    let mut n = 0;
    for (v, m) in img.data_mut().iter_mut().zip(bmask.iter_mut()) {
        if *v > level {
            *v = level;
            *m |= bit;
            n += 1;
        }
    }
    Ok(n)
}

/// Classical non-linearity of one pixel: `x + β x²` (`galsim.roman.NLfunc`).
#[inline]
pub fn nonlinearity_value(x: f64, beta: f64) -> f64 {
    x + beta * x * x
}

/// Applies [`nonlinearity_value`] to every pixel.
pub fn nonlinearity(img: &mut Image, beta: f64) {
    for v in img.data_mut() {
        *v = nonlinearity_value(*v, beta);
    }
}

/// The inverse of `x + β x²` on the branch through 0: `x = 2y / (1 + √(1 + 4βy))` (the stable
/// form of the quadratic root). `None` where no real inverse exists (`1 + 4βy < 0`, i.e. above
/// `1/(4|β|)` = 416,667 e- for β = −6e-7) or for non-finite input.
#[inline]
pub fn inverse_nonlinearity_value(y: f64, beta: f64) -> Option<f64> {
    let d = 1.0 + 4.0 * beta * y;
    if !(d >= 0.0 && y.is_finite()) {
        return None;
    }
    Some(2.0 * y / (1.0 + d.sqrt()))
}

/// Applies [`inverse_nonlinearity_value`] to every pixel (a linearity correction).
///
/// # Errors
/// [`Error::InvalidInput`] naming the first pixel without an inverse; the image is unchanged then.
pub fn inverse_nonlinearity(img: &mut Image, beta: f64) -> Result<()> {
    let mut out = Vec::with_capacity(img.data().len());
    for (i, &y) in img.data().iter().enumerate() {
        match inverse_nonlinearity_value(y, beta) {
            Some(x) => out.push(x),
            None => {
                return Err(Error::InvalidInput(format!(
                    "inverse non-linearity: pixel {i} = {y} e- has no inverse for β = {beta}"
                )));
            }
        }
    }
    img.data_mut().copy_from_slice(&out);
    Ok(())
}

/// How [`ipc`] treats the stamp edges.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IpcEdge {
    /// Pixels beyond the edge take the value of the nearest edge pixel. A uniform background
    /// stays uniform up to the edges, which suits stamps cut from a larger image (the default).
    #[default]
    Replicate,
    /// Pixels beyond the edge are 0: GalSim's `applyIPC(edge_treatment='extend')`, the default
    /// of `galsim.roman.applyIPC` and of roman_imsim. Edge pixels lose the kernel's outer
    /// weight (about 1.6 % of a uniform background along a side).
    Zero,
    /// Periodic (GalSim's `'wrap'`): conserves the total flux of any image exactly.
    Wrap,
}

/// The `(pixel index, weight)` pairs that make output pixel `(r, c)` under `edge` (at most 9;
/// replicated inputs are merged so each index appears once). `kernel[1+dy][1+dx]` weights input
/// `(r+dy, c+dx)`: GalSim's `applyIPC` correlates (it does not flip the kernel).
pub(crate) fn ipc_taps(
    nrow: usize,
    ncol: usize,
    r: usize,
    c: usize,
    kernel: &[[f64; 3]; 3],
    edge: IpcEdge,
) -> ([(usize, f64); 9], usize) {
    let mut taps = [(0usize, 0.0f64); 9];
    let mut n = 0;
    let map = |i: isize, len: usize| -> Option<usize> {
        let l = len as isize;
        match edge {
            IpcEdge::Replicate => Some(i.clamp(0, l - 1) as usize),
            IpcEdge::Zero => (0..l).contains(&i).then_some(i as usize),
            IpcEdge::Wrap => Some(i.rem_euclid(l) as usize),
        }
    };
    for (dy, krow) in kernel.iter().enumerate() {
        for (dx, &k) in krow.iter().enumerate() {
            let (Some(rr), Some(cc)) = (
                map(r as isize + dy as isize - 1, nrow),
                map(c as isize + dx as isize - 1, ncol),
            ) else {
                continue;
            };
            let idx = rr * ncol + cc;
            if let Some(t) = taps[..n].iter_mut().find(|t| t.0 == idx) {
                t.1 += k;
            } else {
                taps[n] = (idx, k);
                n += 1;
            }
        }
    }
    (taps, n)
}

/// Inter-pixel capacitance: `out[y,x] = Σ_{dy,dx ∈ {−1,0,1}} K[1+dy][1+dx] · in[y+dy, x+dx]`
/// with the kernel normalised to unit sum (GalSim `applyIPC(kernel_normalization=True)`) and
/// the edge rule `edge`. Flux is conserved exactly for pixels farther than one pixel from the
/// edges, and for any image with [`IpcEdge::Wrap`].
///
/// # Errors
/// [`Error::InvalidInput`] if the kernel has a negative or non-finite entry or sums to ≤ 0.
pub fn ipc(img: &Image, kernel: &[[f64; 3]; 3], edge: IpcEdge) -> Result<Image> {
    let k = normalized_kernel(kernel)?;
    let (nr, nc) = img.shape();
    let src = img.data();
    Ok(Image::from_fn(nr, nc, |r, c| {
        if r > 0 && c > 0 && r + 1 < nr && c + 1 < nc {
            // interior: the same taps in the same order, without the edge bookkeeping
            let mut s = 0.0;
            for (dy, krow) in k.iter().enumerate() {
                let row = (r + dy - 1) * nc + c - 1;
                for (dx, w) in krow.iter().enumerate() {
                    s += w * src[row + dx];
                }
            }
            s
        } else {
            let (taps, n) = ipc_taps(nr, nc, r, c, &k, edge);
            taps[..n].iter().map(|(i, w)| w * src[*i]).sum()
        }
    }))
}

/// The kernel divided by its sum.
///
/// # Errors
/// As [`ipc`].
pub fn normalized_kernel(kernel: &[[f64; 3]; 3]) -> Result<[[f64; 3]; 3]> {
    let flat = kernel.iter().flatten();
    if flat.clone().any(|k| !(k.is_finite() && *k >= 0.0)) {
        return Err(Error::InvalidInput(format!(
            "IPC kernel {kernel:?} has a negative or non-finite entry"
        )));
    }
    let s: f64 = flat.sum();
    if s <= 0.0 {
        return Err(Error::InvalidInput("IPC kernel sums to 0".into()));
    }
    Ok(kernel.map(|row| row.map(|k| k / s)))
}

/// Adds Gaussian read noise of standard deviation `sigma` e- to every pixel.
pub fn add_read_noise(img: &mut Image, sigma: f64, rng: &mut SfRng) {
    for v in img.data_mut() {
        *v += sigma * rng.normal();
    }
}

/// Analog-to-digital conversion: electrons → ADU (`img / gain`, gain in e-/ADU), then, if
/// `quantize_adu`, rounding to integer ADU ([`quantize`]), then back to electrons (`× gain`), so
/// the chain's output stays in electrons with the ADC's resolution of `gain` e-.
pub fn adc(img: &mut Image, gain: f64, quantize_adu: bool) {
    for v in img.data_mut() {
        let adu = *v / gain;
        let adu = if quantize_adu {
            adu.round_ties_even()
        } else {
            adu
        };
        *v = adu * gain;
    }
}
