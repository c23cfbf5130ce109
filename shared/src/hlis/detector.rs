//! Detector effects of one Roman exposure (issue 15, deliverable 3; paper Sec. 3).
//!
//! [`expose`] turns the expected source electrons of one exposure's stamp into what metacal
//! measures: a background-subtracted image in electrons, an inverse-variance weight map, a bit
//! mask and an independent noise realisation. The chain, in the paper's order ("reciprocity
//! failure, quantization, dark current, persistence, non-linearity, interpixel capacitance, read
//! noise, and electron-to-ADU conversion", Sec. 3, citing Mosby et al. 2020) with the steps
//! around it as the paper-era roman_imsim (`roman_imsim/detector.py::add_effects`, the
//! Troxel et al. 2021 pipeline) placed them:
//!
//! | # | step | switch | what | constant (source) |
//! |---|---|---|---|---|
//! | 0 | negatives | (with `poisson` or `reciprocity`) | negative signal pixels → 0 | GalSim `allDetectorEffects`' `replaceNegative(0)` |
//! | 1 | sky | `sky` | + (zodiacal × (1 + 0.1) × pixel area + thermal) × t | GalSim table ([`sky`]), `stray_light_fraction` 0.1, `thermal_backgrounds` |
//! | 2 | Poisson | `poisson` | each pixel → Poisson(value) | — |
//! | 3 | reciprocity | `reciprocity` | p → p^(1+a)/(t p′)^a, a = α/ln 10 | α = 0.0065, p′ = 1 e-/s (`reciprocity_alpha`) |
//! | 4 | quantisation | `quantize` | round to integer e- (ties to even, numpy) | — |
//! | 5 | dark | `dark` | + Poisson(dark × t) | 0.015 e-/pix/s (`dark_current`) |
//! | 6 | persistence | `persistence` | + Fermi model of previous exposures | `persistence_fermi_parameters` ("H4RG-lo") |
//! | 7 | saturation | `saturation` | clip above the level, bit [`BMASK_SATURATED`], weight 0 | 100,000 e- (paper Sec. 3.1; roman_imsim) |
//! | 8 | non-linearity | `nonlinearity` | x → x + βx² | β = −6e-7 (`nonlinearity_beta`) |
//! | 9 | IPC | `ipc` | 3×3 kernel, normalised; edges replicated ([`IpcEdge`]; GalSim pads with 0) | `galsim.roman.ipc_kernel` |
//! | 10 | read noise | `read_noise` | + N(0, σ²) | σ = 8.5 e- (`read_noise`) |
//! | 11 | gain / ADC | `gain`, `quantize` | ÷ gain, round to integer ADU, × gain back | 1.0 e-/ADU (`gain`) |
//! | 12 | background | `sky_subtract` | − the expected background | see [`SkySubtractMode`] |
//!
//! Constants are GalSim 2.8.5's `galsim.roman` values (GalSim ≥ PR #1017: exposure time
//! 139.8 s, etc.; docs `roman-galsim.md` sections 1, 3, 4); each is a field of [`DetectorSpec`].
//! Differences from GalSim's `allDetectorEffects`: it quantises before reciprocity failure and
//! has no saturation; we follow the paper and roman_imsim (reciprocity, then quantisation;
//! saturation before non-linearity).
//!
//! **Units.** Everything is in electrons. The ADC step divides by the gain, rounds to integer
//! ADU and multiplies back, so the output keeps electron units with the ADC's resolution.
//!
//! **Persistence** is off by default: the paper cites (arXiv:2106.10273) that it will not be an
//! issue for Roman, roman_imsim never applied it to stamps (`ps_save=False`) and its configs had
//! `use_persistence: False`. When switched on, it adds GalSim's Fermi model for previous
//! exposures given as uniform fluence levels ([`DetectorSpec::persistence_previous`], most recent
//! first); with the list empty (the default) the step is a no-op. A background-level previous
//! exposure (≈ 90 e-) adds ≈ 0.03 e- per pixel, which the background subtraction removes.
//!
//! **Weights and noise image.** The weight is 1 / the variance of the *background* noise
//! (sky, dark, read noise and quantisation, propagated through reciprocity failure,
//! non-linearity and IPC; source shot noise excluded, as for metacal and roman_imsim), from the
//! moments of [`background_model`]; saturated pixels have weight 0. When no step adds noise the
//! variance is 0 and the weight is 1 everywhere (a noiseless image). roman_imsim's weight was
//! 1/(quantised sky + dark) alone, without read noise. The noise image is the same chain applied
//! to a signal-free stamp with the independent stream `noise_rng`, minus the same expected
//! background (always, even with `sky_subtract` off), so each object and exposure gets its own
//! realisation (not roman_imsim's fixed seed 1234). Recommended stream:
//! `SfRng::for_key(seed, Purpose::MetacalNoise, &[object, exposure, band])`.

mod effects;
pub mod sky;
#[cfg(test)]
mod tests;

pub use effects::{
    FermiPersistence, IpcEdge, adc, add_dark_current, add_persistence, add_read_noise,
    clip_negative, inverse_nonlinearity, inverse_nonlinearity_value, ipc, nonlinearity,
    nonlinearity_value, normalized_kernel, poisson, poisson_deviate, quantize, reciprocity_failure,
    reciprocity_value, saturate,
};
pub use sky::{
    EclipticPosition, STRAY_LIGHT_FRACTION, sky_rate, sky_rate_at, thermal_rate, zodiacal_rate,
    zodiacal_rate_at,
};

use crate::error::{Error, Result};
use crate::image::{BitMask, Image};
use crate::render::Band;
use crate::render::photometry::{EXPTIME_S, GAIN};
use crate::rng::SfRng;
use serde::{Deserialize, Serialize};

/// Bit set in [`Exposed::bmask`] for pixels clipped at the saturation level (value 1, the
/// data-quality value roman_imsim's `detector.py` gave clipped pixels). No other bit is set here;
/// MEDS' `BMASK_EDGE` (2³⁰) stays free for off-image stamp parts.
pub const BMASK_SATURATED: u32 = 1;

/// `galsim.roman.ipc_kernel` before normalisation (rows are image y − 1, y, y + 1; columns x − 1,
/// x, x + 1); it sums to 1.065870267 and is divided by its sum when applied.
pub const ROMAN_IPC_KERNEL: [[f64; 3]; 3] = [
    [0.001_269_938, 0.015_399_776, 0.001_199_862],
    [0.013_800_177, 1.0, 0.015_600_367],
    [0.001_270_391, 0.016_129_619, 0.001_200_137],
];

/// How the background is estimated for subtraction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkySubtractMode {
    /// The expected background through the whole chain (sky, dark and persistence, with
    /// reciprocity failure, quantisation, non-linearity and IPC applied to its moments; per
    /// pixel, so IPC's edge rule is included). The background-only image then has mean 0 to
    /// first order in β and in the rounding (the default).
    #[default]
    Expected,
    /// roman_imsim's `finalize_background_subtract`: round(sky + thermal) + round(dark mean),
    /// ÷ gain, rounded, × gain. It ignores the fractional parts of the means and the
    /// reciprocity failure and non-linearity of the background: at the default H158 background
    /// (96.15 e- sky and thermal, 2.10 e- dark) +0.24 e- per pixel stays in the image; at a
    /// 1000 e- background reciprocity failure alone leaves ≈ +5.6 e-.
    RomanImsim,
}

/// The detector effects of one exposure: a switch per effect and every constant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorSpec {
    /// Add the sky: zodiacal light (GalSim's table at [`Self::sky_position`], or
    /// [`Self::sky_level`]) × (1 + [`Self::stray_light_fraction`]) × pixel area, plus the band's
    /// thermal background × exposure time.
    pub sky: bool,
    /// Poisson noise on signal + sky.
    pub poisson: bool,
    /// Reciprocity failure (GalSim `addReciprocityFailure`).
    pub reciprocity: bool,
    /// Quantisation: rounding to integer e- after reciprocity failure and to integer ADU at the
    /// ADC.
    pub quantize: bool,
    /// Dark current (Poisson).
    pub dark: bool,
    /// Persistence (Fermi model); off by default, see the module docs.
    pub persistence: bool,
    /// Saturation: clip at [`Self::saturation_level`], mask with [`BMASK_SATURATED`].
    pub saturation: bool,
    /// Classical non-linearity x + βx².
    pub nonlinearity: bool,
    /// Inter-pixel capacitance.
    pub ipc: bool,
    /// Gaussian read noise.
    pub read_noise: bool,
    /// Electron-to-ADU conversion by [`Self::gain_e_per_adu`] (and back to electrons).
    pub gain: bool,
    /// Subtract the background (see [`Self::sky_subtract_mode`]).
    pub sky_subtract: bool,

    /// Exposure time, s (`galsim.roman.exptime` = 139.8).
    pub exptime: f64,
    /// Ecliptic position for the zodiacal table (default GalSim's β = 30°, λ_rel = 90°).
    pub sky_position: EclipticPosition,
    /// Stray light as a fraction of the zodiacal light (`galsim.roman.stray_light_fraction`).
    pub stray_light_fraction: f64,
    /// If set, the sky in e-/arcsec² per exposure, replacing the table and the stray-light
    /// factor (e.g. the paper's simple-simulation 5714.36).
    pub sky_level: Option<f64>,
    /// If set, the thermal background in e-/pixel/s, replacing [`thermal_rate`].
    pub thermal_rate: Option<f64>,
    /// Reciprocity-failure α per decade of flux (`galsim.roman.reciprocity_alpha` = 0.0065).
    pub reciprocity_alpha: f64,
    /// Base flux p′ in e-/s at which the gain is calibrated (galsim.roman uses 1.0).
    pub reciprocity_base_flux: f64,
    /// Dark current, e-/pixel/s (`galsim.roman.dark_current` = 0.015).
    pub dark_current: f64,
    /// Fermi persistence model (`galsim.roman.persistence_fermi_parameters`).
    pub persistence_model: FermiPersistence,
    /// Fluence in e- of previous exposures at these pixels, most recent first (uniform over the
    /// stamp); empty = no persistence even when switched on.
    pub persistence_previous: Vec<f64>,
    /// Saturation level, e- (100,000: paper Sec. 3.1, roman_imsim's `saturation=100000`;
    /// galsim.roman has none).
    pub saturation_level: f64,
    /// Non-linearity β per e- (`galsim.roman.nonlinearity_beta` = −6e-7).
    pub nonlinearity_beta: f64,
    /// IPC kernel, rows y−1..y+1, columns x−1..x+1, normalised to unit sum when applied
    /// (default [`ROMAN_IPC_KERNEL`]).
    pub ipc_kernel: [[f64; 3]; 3],
    /// IPC edge rule (default [`IpcEdge::Replicate`]; GalSim's is [`IpcEdge::Zero`]).
    pub ipc_edge: IpcEdge,
    /// Read noise σ, e- (`galsim.roman.read_noise` = 8.5).
    pub read_noise_sigma: f64,
    /// Gain, e-/ADU (`galsim.roman.gain` = 1.0).
    pub gain_e_per_adu: f64,
    /// Background estimate subtracted when [`Self::sky_subtract`] is on.
    pub sky_subtract_mode: SkySubtractMode,
}

impl Default for DetectorSpec {
    /// Every effect on except persistence (module docs), with galsim.roman's constants.
    fn default() -> Self {
        Self {
            sky: true,
            poisson: true,
            reciprocity: true,
            quantize: true,
            dark: true,
            persistence: false,
            saturation: true,
            nonlinearity: true,
            ipc: true,
            read_noise: true,
            gain: true,
            sky_subtract: true,
            exptime: EXPTIME_S,
            sky_position: EclipticPosition::GALSIM_DEFAULT,
            stray_light_fraction: STRAY_LIGHT_FRACTION,
            sky_level: None,
            thermal_rate: None,
            reciprocity_alpha: 0.0065,
            reciprocity_base_flux: 1.0,
            dark_current: 0.015,
            persistence_model: FermiPersistence::default(),
            persistence_previous: Vec::new(),
            saturation_level: 1e5,
            nonlinearity_beta: -6e-7,
            ipc_kernel: ROMAN_IPC_KERNEL,
            ipc_edge: IpcEdge::Replicate,
            read_noise_sigma: 8.5,
            gain_e_per_adu: GAIN,
            sky_subtract_mode: SkySubtractMode::Expected,
        }
    }
}

fn cfg_err(field: &str, message: impl Into<String>) -> Error {
    Error::Config {
        field: format!("detector.{field}"),
        message: message.into(),
    }
}

impl DetectorSpec {
    /// Every switch off, constants at their defaults: [`expose`] then returns the signal
    /// unchanged (weight 1, empty mask, zero noise).
    pub fn all_off() -> Self {
        Self {
            sky: false,
            poisson: false,
            reciprocity: false,
            quantize: false,
            dark: false,
            persistence: false,
            saturation: false,
            nonlinearity: false,
            ipc: false,
            read_noise: false,
            gain: false,
            sky_subtract: false,
            ..Self::default()
        }
    }

    /// Checks every constant (also those of switched-off effects, so a typo never waits for a
    /// switch to bite).
    ///
    /// # Errors
    /// [`Error::Config`] naming the field (`detector.<name>`) and the rule it breaks.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(cfg_err(name, format!("must be finite and > 0, got {v}")))
            }
        };
        let nonneg = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(cfg_err(name, format!("must be finite and ≥ 0, got {v}")))
            }
        };
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(cfg_err(name, format!("must be finite, got {v}")))
            }
        };
        positive("exptime", self.exptime)?;
        nonneg("stray_light_fraction", self.stray_light_fraction)?;
        if let Some(s) = self.sky_level {
            nonneg("sky_level", s)?;
        } else {
            zodiacal_rate_at(Band::H158, self.sky_position)
                .map_err(|e| cfg_err("sky_position", e.to_string()))?;
        }
        if let Some(t) = self.thermal_rate {
            nonneg("thermal_rate", t)?;
        }
        finite("reciprocity_alpha", self.reciprocity_alpha)?;
        positive("reciprocity_base_flux", self.reciprocity_base_flux)?;
        nonneg("dark_current", self.dark_current)?;
        let m = &self.persistence_model;
        finite("persistence_model.a_amp", m.a_amp)?;
        positive("persistence_model.x0", m.x0)?;
        positive("persistence_model.dx", m.dx)?;
        finite("persistence_model.alpha", m.alpha)?;
        finite("persistence_model.r", m.r)?;
        positive("persistence_model.half_well", m.half_well)?;
        for (i, &l) in self.persistence_previous.iter().enumerate() {
            nonneg(&format!("persistence_previous[{i}]"), l)?;
        }
        positive("saturation_level", self.saturation_level)?;
        finite("nonlinearity_beta", self.nonlinearity_beta)?;
        normalized_kernel(&self.ipc_kernel).map_err(|e| cfg_err("ipc_kernel", e.to_string()))?;
        nonneg("read_noise_sigma", self.read_noise_sigma)?;
        positive("gain_e_per_adu", self.gain_e_per_adu)?;
        Ok(())
    }

    /// The mean background per pixel added by the `sky` step, e- per exposure: sky level
    /// (e-/arcsec²) × `pixel_area` + thermal rate × exposure time.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for a non-positive or non-finite pixel area, or a sky position
    /// too close to the Sun.
    pub fn sky_per_pixel(&self, band: Band, pixel_area: f64) -> Result<f64> {
        if !(pixel_area.is_finite() && pixel_area > 0.0) {
            return Err(Error::InvalidInput(format!(
                "pixel area {pixel_area} arcsec² must be finite and > 0"
            )));
        }
        let level = match self.sky_level {
            Some(s) => s,
            None => {
                zodiacal_rate_at(band, self.sky_position)?
                    * (1.0 + self.stray_light_fraction)
                    * self.exptime
            }
        };
        let thermal = self.thermal_rate.unwrap_or_else(|| thermal_rate(band));
        Ok(level * pixel_area + thermal * self.exptime)
    }

    /// The ADC's gain (1 when the gain step is off).
    fn adc_gain(&self) -> f64 {
        if self.gain { self.gain_e_per_adu } else { 1.0 }
    }

    /// Persistence charge per pixel from [`Self::persistence_previous`], e-.
    fn persistence_charge(&self) -> f64 {
        self.persistence_previous
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                self.persistence_model
                    .current(x, (0.5 + i as f64) * self.exptime)
                    * self.exptime
            })
            .sum()
    }
}

/// The exposure's products for one stamp.
#[derive(Clone, Debug, PartialEq)]
pub struct Exposed {
    /// Background-subtracted image (when `sky_subtract` is on), electrons.
    pub image: Image,
    /// Inverse variance of the background noise, e-⁻²; 0 at saturated pixels.
    pub weight: Image,
    /// Bit mask ([`BMASK_SATURATED`]).
    pub bmask: BitMask,
    /// Noise realisation: the chain on a signal-free stamp with the independent stream, minus the
    /// expected background.
    pub noise: Image,
    /// The background subtracted from `image` (zeros when `sky_subtract` is off), electrons.
    pub background: Image,
}

/// The expected background of an exposure and the variance of its noise, per pixel, after
/// every switched-on step (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct Background {
    /// Mean, e-.
    pub mean: Image,
    /// Variance, e-².
    pub variance: Image,
}

/// Mean and variance of `q(r(X))`, X ~ Poisson(b) (or X = b without Poisson noise), r the
/// reciprocity failure and q the rounding when switched on: exact sums over the Poisson
/// distribution (the rounding after reciprocity failure is not a uniform 1/12 error at
/// background levels, where r shifts integers by ≈ 0.1 e-).
fn first_stage_moments(spec: &DetectorSpec, b: f64) -> (f64, f64) {
    let f = |x: f64| {
        let y = if spec.reciprocity {
            reciprocity_value(
                x,
                spec.exptime,
                spec.reciprocity_alpha,
                spec.reciprocity_base_flux,
            )
        } else {
            x
        };
        if spec.quantize {
            y.round_ties_even()
        } else {
            y
        }
    };
    if !spec.poisson || b <= 0.0 {
        return (f(b.max(0.0)), 0.0);
    }
    // unnormalised pmf by the recurrences p(k+1) = p(k) b/(k+1), p(k−1) = p(k) k/b from the mode
    let mode = b.floor();
    let half = 12.0 * b.sqrt() + 12.0;
    let (mut s0, mut s1, mut s2) = (0.0, 0.0, 0.0);
    let mut add = |k: f64, p: f64| {
        let v = f(k);
        s0 += p;
        s1 += p * v;
        s2 += p * v * v;
    };
    add(mode, 1.0);
    let (mut k, mut p) = (mode, 1.0);
    while k < mode + half && p > 1e-300 {
        p *= b / (k + 1.0);
        k += 1.0;
        add(k, p);
    }
    let (mut k, mut p) = (mode, 1.0);
    while k > 0.0 && k > mode - half && p > 1e-300 {
        p *= k / b;
        k -= 1.0;
        add(k, p);
    }
    let mean = s1 / s0;
    (mean, (s2 / s0 - mean * mean).max(0.0))
}

/// The expected background and the variance of the background noise per pixel for a stamp of
/// `shape`, through every switched-on step (moments propagated to second order: exact through
/// Poisson, reciprocity failure, the first rounding, dark current, persistence and IPC; the
/// non-linearity to order β² for a Gaussian; the ADC rounding adds gain²/12 when read noise or
/// IPC makes the values continuous). Saturation is ignored (a background never reaches it).
///
/// # Errors
/// As [`DetectorSpec::validate`] and [`DetectorSpec::sky_per_pixel`].
pub fn background_model(
    spec: &DetectorSpec,
    band: Band,
    pixel_area: f64,
    shape: (usize, usize),
) -> Result<Background> {
    spec.validate()?;
    let b = if spec.sky {
        spec.sky_per_pixel(band, pixel_area)?
    } else {
        0.0
    };
    let (mut m, mut v) = first_stage_moments(spec, b);
    if spec.dark {
        let d = spec.dark_current * spec.exptime;
        m += d;
        v += d;
    }
    if spec.persistence {
        m += spec.persistence_charge();
    }
    if spec.nonlinearity {
        let beta = spec.nonlinearity_beta;
        let g = 1.0 + 2.0 * beta * m;
        (m, v) = (
            m + beta * (m * m + v),
            g * g * v + 2.0 * beta * beta * v * v,
        );
    }
    let (nr, nc) = shape;
    let (mut mean, mut variance) = (Image::filled(nr, nc, m), Image::filled(nr, nc, v));
    if spec.ipc {
        let k = normalized_kernel(&spec.ipc_kernel)?;
        let w_in: f64 = k.iter().flatten().sum();
        let w2_in: f64 = k.iter().flatten().map(|x| x * x).sum();
        for r in 0..nr {
            for c in 0..nc {
                if r > 0 && c > 0 && r + 1 < nr && c + 1 < nc {
                    mean.set(r, c, w_in * m);
                    variance.set(r, c, w2_in * v);
                    continue;
                }
                let (taps, n) = effects::ipc_taps(nr, nc, r, c, &k, spec.ipc_edge);
                let w: f64 = taps[..n].iter().map(|t| t.1).sum();
                let w2: f64 = taps[..n].iter().map(|t| t.1 * t.1).sum();
                mean.set(r, c, w * m);
                variance.set(r, c, w2 * v);
            }
        }
    }
    let mut extra = 0.0;
    if spec.read_noise {
        extra += spec.read_noise_sigma * spec.read_noise_sigma;
    }
    if spec.quantize && (spec.read_noise || spec.ipc) {
        let g = spec.adc_gain();
        extra += g * g / 12.0;
    }
    variance.data_mut().iter_mut().for_each(|x| *x += extra);
    Ok(Background { mean, variance })
}

/// The background roman_imsim subtracted (its `finalize_background_subtract`), e- per pixel.
fn roman_imsim_background(spec: &DetectorSpec, b: f64) -> f64 {
    let mut s = if spec.sky { b.round_ties_even() } else { 0.0 };
    if spec.dark {
        s += (spec.dark_current * spec.exptime).round_ties_even();
    }
    let g = spec.adc_gain();
    let adu = s / g;
    (if spec.quantize {
        adu.round_ties_even()
    } else {
        adu
    }) * g
}

/// Steps 0–11 on `img` (expected source electrons, or zeros for the noise image).
fn run_chain(
    spec: &DetectorSpec,
    sky_per_pixel: f64,
    img: &mut Image,
    bmask: &mut BitMask,
    rng: &mut SfRng,
) -> Result<()> {
    if spec.poisson || spec.reciprocity {
        clip_negative(img);
    }
    if spec.sky {
        img.data_mut().iter_mut().for_each(|v| *v += sky_per_pixel);
    }
    if spec.poisson {
        poisson(img, rng)?;
    }
    if spec.reciprocity {
        reciprocity_failure(
            img,
            spec.exptime,
            spec.reciprocity_alpha,
            spec.reciprocity_base_flux,
        )?;
    }
    if spec.quantize {
        quantize(img);
    }
    if spec.dark {
        add_dark_current(img, spec.dark_current * spec.exptime, rng);
    }
    if spec.persistence {
        let p = spec.persistence_charge();
        img.data_mut().iter_mut().for_each(|v| *v += p);
    }
    if spec.saturation {
        saturate(img, spec.saturation_level, bmask, BMASK_SATURATED)?;
    }
    if spec.nonlinearity {
        nonlinearity(img, spec.nonlinearity_beta);
    }
    if spec.ipc {
        *img = ipc(img, &spec.ipc_kernel, spec.ipc_edge)?;
    }
    if spec.read_noise {
        add_read_noise(img, spec.read_noise_sigma, rng);
    }
    if spec.gain || spec.quantize {
        adc(img, spec.adc_gain(), spec.quantize);
    }
    Ok(())
}

/// Applies the chain (module docs), in the paper's and roman_imsim's order, to one exposure's
/// stamp.
///
/// * `signal`: expected electrons from the sources per pixel for the whole exposure (no
///   background). Negative pixels (e.g. FFT ringing) are set to 0 when Poisson noise or
///   reciprocity failure is on, as `galsim.roman.allDetectorEffects` does; otherwise they pass.
///   A NaN or infinite pixel is an error (GalSim has no defined behaviour for it).
/// * `pixel_area`: arcsec² of each pixel (a scalar from the exposure's WCS).
/// * `rng`: the exposure's stream (Poisson, dark, read noise, in that order, each row-major).
/// * `noise_rng`: an independent stream for the noise image, chosen by the caller.
///
/// # Errors
/// [`Error::Config`] for an invalid spec, [`Error::InvalidInput`] for a non-finite signal pixel,
/// a bad pixel area or a sky position too close to the Sun. Never panics on input.
pub fn expose(
    spec: &DetectorSpec,
    band: Band,
    signal: &Image,
    pixel_area: f64,
    rng: &mut SfRng,
    noise_rng: &mut SfRng,
) -> Result<Exposed> {
    spec.validate()?;
    if let Some((i, v)) = signal
        .data()
        .iter()
        .enumerate()
        .find(|(_, v)| !v.is_finite())
    {
        return Err(Error::InvalidInput(format!(
            "detector: signal pixel {i} (row {}, col {}) is {v}",
            i / signal.ncol().max(1),
            i % signal.ncol().max(1)
        )));
    }
    let shape = signal.shape();
    let n = signal.data().len();
    let sky_pp = if spec.sky {
        spec.sky_per_pixel(band, pixel_area)?
    } else {
        0.0
    };
    let model = background_model(spec, band, pixel_area, shape)?;

    let mut image = signal.clone();
    let mut bmask: BitMask = vec![0; n];
    run_chain(spec, sky_pp, &mut image, &mut bmask, rng)?;

    let mut noise = Image::zeros(shape.0, shape.1);
    let mut noise_mask: BitMask = vec![0; n];
    run_chain(spec, sky_pp, &mut noise, &mut noise_mask, noise_rng)?;
    noise
        .data_mut()
        .iter_mut()
        .zip(model.mean.data())
        .for_each(|(x, m)| *x -= m);

    let background = if spec.sky_subtract {
        match spec.sky_subtract_mode {
            SkySubtractMode::Expected => model.mean.clone(),
            SkySubtractMode::RomanImsim => {
                Image::filled(shape.0, shape.1, roman_imsim_background(spec, sky_pp))
            }
        }
    } else {
        Image::zeros(shape.0, shape.1)
    };
    image
        .data_mut()
        .iter_mut()
        .zip(background.data())
        .for_each(|(x, b)| *x -= b);

    let weight_data = model
        .variance
        .data()
        .iter()
        .zip(&bmask)
        .map(|(&v, &m)| {
            if m & BMASK_SATURATED != 0 {
                0.0
            } else if v > 0.0 {
                1.0 / v
            } else {
                1.0
            }
        })
        .collect();
    let weight = Image::from_vec(shape.0, shape.1, weight_data)?;
    Ok(Exposed {
        image,
        weight,
        bmask,
        noise,
        background,
    })
}
