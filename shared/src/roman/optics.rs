//! The optical transfer function of the Roman telescope at one wavelength, by FFT.
//!
//! What GalSim's `OpticalPSF` does (roman-galsim.md §5.2, §5.6), but kept in Fourier space:
//! 1. the pupil field `E = mask · exp(2πi W/λ)` on the mask grid (4.694 mm pixels), with
//!    `W/λ = (1293 nm/λ) Σ_{j=4}^{22} a_j Z_j(u/R, v/R)`, R = D/2 = 1.18 m, zero-padded to
//!    `N = 1024` (`L = N·dx ≥ 2 D`, so no wrap-around);
//! 2. the PSF `I(θ) = |Σ_x E(x) e^{+2πi x·θ/λ}|²` (GalSim's inverse-FFT sign; the forward sign
//!    would turn the PSF by 180°), on a grid of λ/L rad;
//! 3. the OTF `Ĩ(k) = Σ_θ I(θ) e^{−i k·θ}`, normalised to `Ĩ(0) = 1`: exactly the
//!    autocorrelation of E at pupil lag `s = λk/2π`, sampled every pupil pixel, i.e. every
//!    `dk = 2π dx/λ` rad⁻¹. It is band-limited (zero beyond the lag of the pupil's extent).
//!
//! [`RomanOptics::otf`] interpolates this table bicubically (Catmull–Rom) between lags. In
//! real space that is the PSF seen through a smooth window of width ~λ/dx (69″ in H158), far
//! beyond any stamp; drawn images agree with GalSim's (which interpolate the image instead) to
//! ≤ 1e-4 of the peak (`shared/tests/roman_psf.rs`). The
//! [`KValue`](crate::profile::KValue) built on it is [`RomanPsf`](super::RomanPsf).
//!
//! Also measured on the PSF image: stepk (from the radius holding 99.5 % of the flux, GalSim's
//! `folding_threshold`), maxk (the largest |k| where |OTF| > [`OTF_MAXK_THRESHOLD`]) and the
//! adaptive (Gaussian-weighted, ngmix admom) second moments used by the stamp rule.

use super::pupil::PupilMask;
use super::zernike::{AberrationTable, J_MAX, Zernike};
use super::{ARCSEC_PER_RAD, DIAMETER_M, SCA_CENTER, ZEMAX_WAVELENGTH_NM};
use crate::error::{Error, Result};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::observation::PsfObs;
use crate::render::Band;
use crate::rng::SfRng;
use num_complex::{Complex32, Complex64};
use rustfft::FftPlanner;
use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::{Arc, Mutex, OnceLock};

/// |OTF| below which the transfer function counts as zero for maxk (the exact support is the
/// pupil's extent; 1e-4 drops a negligible rim).
pub const OTF_MAXK_THRESHOLD: f64 = 1e-4;
/// Fraction of the flux the stepk radius must hold (1 − GalSim's folding_threshold 5e-3).
const STEPK_FLUX: f64 = 0.995;
/// Zero lags added around the table so the 4×4 stencil never leaves it.
const PAD: usize = 2;

/// Which PSF: band (its effective wavelength), SCA and field position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpticsKey {
    /// Band.
    pub band: Band,
    /// Sensor chip assembly, 1..=18.
    pub sca: u8,
    /// Field position on the SCA, GalSim pixels (x = column, y = row; 1-based, centre 2044).
    pub sca_pos: [f64; 2],
}

impl OpticsKey {
    /// The PSF at the centre of `sca` in `band` (GalSim's default `SCA_pos`).
    pub fn centre(band: Band, sca: u8) -> Self {
        Self {
            band,
            sca,
            sca_pos: [SCA_CENTER, SCA_CENTER],
        }
    }

    fn bits(&self) -> (u8, u8, u64, u64) {
        (
            self.band as u8,
            self.sca,
            self.sca_pos[0].to_bits(),
            self.sca_pos[1].to_bits(),
        )
    }
}

/// The OTF table of one optical PSF with its measured properties. All k in rad/arcsec,
/// lengths in arcsec; the frame is the SCA's (u along pixel columns, v along rows).
#[derive(Debug)]
pub struct RomanOptics {
    /// Wavelength, nm.
    pub wavelength_nm: f64,
    /// Aberrations used, waves at 1293 nm, index = Noll j (0–3 are zero).
    pub aberrations: [f64; J_MAX + 1],
    /// k-spacing of the table, rad/arcsec (one pupil pixel of lag).
    pub dk: f64,
    /// Largest |k| with |OTF| > [`OTF_MAXK_THRESHOLD`], rad/arcsec.
    pub maxk: f64,
    /// π / (radius holding 99.5 % of the flux), rad/arcsec.
    pub stepk: f64,
    /// Adaptive-moment T = Irr + Icc of the optical PSF (no pixel), arcsec².
    pub admom_t: f64,
    /// Adaptive-moment ellipticity (distortion e1, e2) of the optical PSF.
    pub admom_e: [f64; 2],
    /// PSF image pixel λ/L, arcsec.
    pub image_scale: f64,
    half: usize,
    side: usize,
    inv_dk: f64,
    table: Vec<Complex32>,
    /// Drawn PSF stamps (see `RomanPsf::psf_stamp`), at most [`STAMP_CACHE`].
    pub(crate) stamps: Mutex<Vec<(StampKey, Arc<Image>)>>,
}

/// Identifies one drawn, centred PSF stamp: side, pixel scale bits, map bits, GalSim mode.
pub(crate) type StampKey = (usize, u64, [u64; 4], bool);
/// Drawn stamps kept per PSF.
pub(crate) const STAMP_CACHE: usize = 8;

/// 2-d FFT in place (rows then columns), `inverse` = the e^{+2πi} sign, unnormalised.
fn fft2(data: &mut [Complex64], n: usize, inverse: bool) {
    let mut planner = FftPlanner::new();
    let f = if inverse {
        planner.plan_fft_inverse(n)
    } else {
        planner.plan_fft_forward(n)
    };
    f.process(data);
    transpose(data, n);
    f.process(data);
    transpose(data, n);
}

fn transpose(d: &mut [Complex64], n: usize) {
    for r in 0..n {
        for c in r + 1..n {
            d.swap(r * n + c, c * n + r);
        }
    }
}

impl RomanOptics {
    /// Builds the OTF of the Roman PSF `key`: the band's effective wavelength, the SCA's
    /// pupil mask and its Z4–Z22 at the field position (waves at 1293 nm, scaled by 1293/λ).
    ///
    /// # Errors
    /// [`Error::Config`] for an SCA outside 1..=18 or a non-finite position.
    pub fn build(key: &OpticsKey) -> Result<Self> {
        if !key.sca_pos.iter().all(|p| p.is_finite()) {
            return Err(Error::Config {
                field: "sim.psf.sca_pos".into(),
                message: format!("must be finite, got {:?}", key.sca_pos),
            });
        }
        let mask = PupilMask::roman(key.sca, key.band)?;
        let ab = AberrationTable::load(key.sca)?.at(key.sca_pos[0], key.sca_pos[1])?;
        let lam = super::band_info(key.band).effective_wavelength;
        Self::from_pupil(&mask, &ab, lam, DIAMETER_M)
    }

    /// The OTF of an arbitrary pupil `mask` with aberrations `aberrations` (waves at 1293 nm,
    /// index = Noll j ≤ 22, normalised over the radius `diameter/2` m) at `wavelength_nm`.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for a non-positive wavelength or diameter, an empty pupil, or
    /// non-finite aberrations.
    pub fn from_pupil(
        mask: &PupilMask,
        aberrations: &[f64; J_MAX + 1],
        wavelength_nm: f64,
        diameter: f64,
    ) -> Result<Self> {
        if !(wavelength_nm.is_finite() && wavelength_nm > 0.0 && diameter > 0.0) {
            return Err(Error::InvalidInput(format!(
                "Roman optics: wavelength {wavelength_nm} nm, diameter {diameter} m"
            )));
        }
        if !aberrations.iter().all(|a| a.is_finite()) {
            return Err(Error::InvalidInput(
                "Roman optics: non-finite aberration".into(),
            ));
        }
        let np = mask.npix;
        // GalSim pads the pupil to good_fft_size(ceil(2D/dx)) (`Aperture.good_pupil_size`
        // = 2·D): 1024 for most Roman masks, 1536 for those whose pixel is a little finer
        // (e.g. SCAs 7 and 9), which refines the image grid λ/L. At least 2·np so
        // the autocorrelation does not wrap.
        let want = (2.0 * diameter / mask.scale).ceil();
        if !(want.is_finite() && want <= 16384.0) {
            return Err(Error::InvalidInput(format!(
                "Roman optics: pupil pixel {} m too small",
                mask.scale
            )));
        }
        let n = crate::render::good_fft_size((want as usize).max(2 * np));
        let radius = 0.5 * diameter;
        let scale_ab = ZEMAX_WAVELENGTH_NM / wavelength_nm;
        let zern: Vec<(Zernike, f64)> = (4..=J_MAX)
            .filter(|&j| aberrations[j] != 0.0)
            .map(|j| (Zernike::new(j), aberrations[j] * scale_ab))
            .collect();
        let off = (n - np) / 2;
        let c = (np / 2) as f64;
        let mut e = vec![Complex64::new(0.0, 0.0); n * n];
        let mut open = 0usize;
        for r in 0..np {
            let v = (r as f64 - c) * mask.scale / radius;
            for col in 0..np {
                if !mask.open[r * np + col] {
                    continue;
                }
                open += 1;
                let u = (col as f64 - c) * mask.scale / radius;
                let (rho, th) = (u.hypot(v), v.atan2(u));
                let w: f64 = zern.iter().map(|(z, a)| a * z.eval_polar(rho, th)).sum();
                let (s, co) = (2.0 * PI * w).sin_cos();
                e[(r + off) * n + col + off] = Complex64::new(co, s);
            }
        }
        if open == 0 {
            return Err(Error::InvalidInput("Roman optics: empty pupil".into()));
        }
        // PSF image I(θ) = |IFFT(E)|², θ index t ↔ t·λ/L (wrapped; origin at index 0).
        fft2(&mut e, n, true);
        let mut img: Vec<f64> = e.iter().map(|z| z.norm_sqr()).collect();
        let total: f64 = img.iter().sum();
        img.iter_mut().for_each(|p| *p /= total);
        let mut otf: Vec<Complex64> = img.iter().map(|&p| Complex64::new(p, 0.0)).collect();
        fft2(&mut otf, n, false);
        let lam_m = wavelength_nm * 1e-9;
        let big_l = n as f64 * mask.scale;
        let image_scale = lam_m / big_l * ARCSEC_PER_RAD;
        let dk = 2.0 * PI * mask.scale / lam_m / ARCSEC_PER_RAD;
        // Table of lags −half..=half: the autocorrelation vanishes beyond the mask's extent
        // (np − 1 lags), and |s| < N/2 (the lag N/2 aliases).
        let half = (n / 2 - 1).min(np);
        let side = 2 * (half + PAD) + 1;
        let mut table = vec![Complex32::new(0.0, 0.0); side * side];
        let mut maxk2 = 0.0f64;
        let nn = n as i64;
        for sy in -(half as i64)..=half as i64 {
            let ry = sy.rem_euclid(nn) as usize;
            for sx in -(half as i64)..=half as i64 {
                let z = otf[ry * n + sx.rem_euclid(nn) as usize];
                let iy = (sy + (half + PAD) as i64) as usize;
                let ix = (sx + (half + PAD) as i64) as usize;
                table[iy * side + ix] = Complex32::new(z.re as f32, z.im as f32);
                if z.norm() > OTF_MAXK_THRESHOLD {
                    maxk2 = maxk2.max((sx * sx + sy * sy) as f64);
                }
            }
        }
        let maxk = (maxk2.sqrt() + 1.0) * dk;
        let stepk = PI / (ee_radius(&img, n, STEPK_FLUX) * image_scale);
        let (admom_t, admom_e) = image_moments(&img, n, image_scale)?;
        Ok(Self {
            wavelength_nm,
            aberrations: *aberrations,
            dk,
            maxk,
            stepk,
            admom_t,
            admom_e,
            image_scale,
            half,
            side,
            inv_dk: 1.0 / dk,
            table,
            stamps: Mutex::new(Vec::new()),
        })
    }

    /// The OTF at lag `(sx, sy)` pupil pixels (grid value; zero outside the table).
    pub fn otf_at_lag(&self, sx: i64, sy: i64) -> Complex64 {
        let h = self.half as i64;
        if sx.abs() > h || sy.abs() > h {
            return Complex64::new(0.0, 0.0);
        }
        let o = (self.half + PAD) as i64;
        let z = self.table[((sy + o) as usize) * self.side + (sx + o) as usize];
        Complex64::new(z.re as f64, z.im as f64)
    }

    /// Largest tabulated lag (pupil pixels).
    pub fn half_lags(&self) -> usize {
        self.half
    }

    /// The OTF at (ku, kv) rad/arcsec in the SCA frame: Catmull–Rom bicubic between the
    /// tabulated lags, zero beyond the table.
    #[inline]
    pub fn otf(&self, ku: f64, kv: f64) -> Complex64 {
        let x = ku * self.inv_dk;
        let y = kv * self.inv_dk;
        let lim = self.half as f64 + 1.0;
        // Also rejects NaN.
        if !(x.abs() < lim && y.abs() < lim) {
            return Complex64::new(0.0, 0.0);
        }
        let fx = x.floor();
        let fy = y.floor();
        let wx = catmull_rom(x - fx);
        let wy = catmull_rom(y - fy);
        let o = (self.half + PAD) as i64;
        let ix = fx as i64 + o - 1;
        let iy = fy as i64 + o - 1;
        let (mut re, mut im) = (0.0f64, 0.0f64);
        for (a, wya) in wy.iter().enumerate() {
            let row = &self.table[(iy as usize + a) * self.side + ix as usize..][..4];
            let (mut rr, mut ri) = (0.0f64, 0.0f64);
            for (z, w) in row.iter().zip(&wx) {
                rr += w * z.re as f64;
                ri += w * z.im as f64;
            }
            re += wya * rr;
            im += wya * ri;
        }
        Complex64::new(re, im)
    }
}

/// Catmull–Rom weights of the taps at −1, 0, 1, 2 for a fractional position t ∈ [0, 1).
#[inline]
fn catmull_rom(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    [
        -0.5 * t3 + t2 - 0.5 * t,
        1.5 * t3 - 2.5 * t2 + 1.0,
        -1.5 * t3 + 2.0 * t2 + 0.5 * t,
        0.5 * t3 - 0.5 * t2,
    ]
}

/// Radius (pixels) of the circle about the origin of the wrapped image holding `frac` of the
/// flux (one-pixel radial bins, linear within the bin).
fn ee_radius(img: &[f64], n: usize, frac: f64) -> f64 {
    let nb = n / 2 + 2;
    let mut hist = vec![0.0; nb];
    let h = (n / 2) as i64;
    for (i, &p) in img.iter().enumerate() {
        let y = ((i / n) as i64 + h).rem_euclid(n as i64) - h;
        let x = ((i % n) as i64 + h).rem_euclid(n as i64) - h;
        let r = ((x * x + y * y) as f64).sqrt();
        let b = (r.floor() as usize).min(nb - 1);
        hist[b] += p;
    }
    let mut acc = 0.0;
    for (b, &v) in hist.iter().enumerate() {
        if acc + v >= frac {
            return b as f64 + (frac - acc) / v.max(1e-300) + 0.5;
        }
        acc += v;
    }
    (n / 2) as f64
}

/// Adaptive moments (T arcsec², e) of the central 129² pixels of the wrapped image.
fn image_moments(img: &[f64], n: usize, scale: f64) -> Result<(f64, [f64; 2])> {
    let w = 129usize.min(n - 1);
    let h = (w / 2) as i64;
    let nn = n as i64;
    let stamp = Image::from_fn(w, w, |r, c| {
        let y = (r as i64 - h).rem_euclid(nn) as usize;
        let x = (c as i64 - h).rem_euclid(nn) as usize;
        img[y * n + x]
    });
    let jac = Jacobian::from_scale(h as f64, h as f64, scale);
    let psf = PsfObs::new(stamp, 1.0, jac);
    let guess = 2.0 * (4.0 * scale).powi(2);
    let res = crate::fit::admom_psf(&psf, guess, &mut SfRng::from_seed(0));
    if res.flags != 0 || !res.t.is_finite() {
        return Err(Error::InvalidInput(format!(
            "Roman optics: adaptive moments of the PSF failed (flags {:#x})",
            res.flags
        )));
    }
    Ok((res.t, res.e))
}

/// Largest number of PSFs kept by [`optics_cached`] (each holds a 1027² complex-f32 OTF table,
/// 8.4 MB).
pub const CACHE_CAPACITY: usize = 24;

type Slot = Arc<OnceLock<std::result::Result<Arc<RomanOptics>, Error>>>;

struct Cache {
    map: HashMap<(u8, u8, u64, u64), (Slot, u64)>,
    clock: u64,
}

/// The optics of `key`, built at most once per process while it stays among the
/// [`CACHE_CAPACITY`] most recently used (thread-safe: concurrent callers of one key wait for
/// the single build; different keys build in parallel). A failed build is cached as its error.
///
/// # Errors
/// As [`RomanOptics::build`].
pub fn optics_cached(key: &OpticsKey) -> Result<Arc<RomanOptics>> {
    static CACHE: OnceLock<Mutex<Cache>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| {
        Mutex::new(Cache {
            map: HashMap::new(),
            clock: 0,
        })
    });
    let slot: Slot = {
        let mut c = cache.lock().unwrap_or_else(|p| p.into_inner());
        c.clock += 1;
        let now = c.clock;
        let k = key.bits();
        if let Some((slot, t)) = c.map.get_mut(&k) {
            *t = now;
            slot.clone()
        } else {
            if c.map.len() >= CACHE_CAPACITY
                && let Some(old) = c.map.iter().min_by_key(|(_, (_, t))| *t).map(|(k, _)| *k)
            {
                c.map.remove(&old);
            }
            let slot: Slot = Arc::new(OnceLock::new());
            c.map.insert(k, (slot.clone(), now));
            slot
        }
    };
    slot.get_or_init(|| RomanOptics::build(key).map(Arc::new))
        .clone()
}
