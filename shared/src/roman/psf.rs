//! [`RomanPsf`]: the Roman optical PSF as a [`KValue`]/[`Psf`], optionally rotated.

use super::PIXEL_SCALE;
use super::optics::{OpticsKey, RomanOptics, STAMP_CACHE, optics_cached};
use crate::error::{Error, Result};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::profile::{KValue, Psf};
use crate::render::{Band, draw_fft};
use num_complex::Complex64;
use std::sync::Arc;

/// The Roman optical PSF of one (band, SCA, field position), achromatic at the band's
/// effective wavelength, flux 1, as a Fourier-space profile: draw it (alone or convolved with
/// a galaxy) with [`draw_fft`](crate::render::draw_fft) and `add_pixel = true` for the PSF ⊗
/// 0.11″ pixel at any sub-pixel offset (through the Jacobian centre).
///
/// Orientation: the native PSF `p_n` follows the SCA pixel axes (u along columns). With a
/// local WCS Jacobian `J` (arcsec per pixel) the sky profile is, as GalSim's
/// `getPSF(wcs=...)`, `p(u) = p_n(A⁻¹u)/|det A|` with `A = J/0.11″` (so `p̃(k) = p̃_n(Aᵀk)`);
/// a position angle θ is the rotation `A = R(θ)` (counter-clockwise from +u toward +v, GalSim
/// `psf.rotate(θ)`).
///
/// GalSim equivalence: GalSim wraps the PSF image (pixel Δθ = λ/L) in an `InterpolatedImage`
/// with the Quintic interpolant, whose k-values are the OTF times the Quintic kernel's
/// transform, `OTF_per(k) Q̂(k_u Δθ/2π) Q̂(k_v Δθ/2π)` in the SCA frame, where `OTF_per` is
/// the OTF repeated with the period 2π/Δθ of the sampled image: Q̂ is 0.98 at half the band
/// limit and 0.57 at the cutoff (GalSim's PSF is slightly softer than the optics), and the
/// repeats, weighted by Q̂'s side lobes, add ripples on the Δθ grid that show when the PSF is
/// drawn finer than Δθ. By default this is what [`KValue::kvalue`] returns (the PSF as GalSim
/// draws it, which the paper used; `tests/roman_psf.rs` measures the agreement);
/// [`RomanPsf::exact`] returns the OTF alone (the optical PSF of the binned pupil itself).
#[derive(Clone, Debug)]
pub struct RomanPsf {
    optics: Arc<RomanOptics>,
    key: OpticsKey,
    /// Aᵀ (None: identity).
    at: Option<[[f64; 2]; 2]>,
    /// Δθ/2π of the GalSim image grid, arcsec/rad (None: exact optics).
    quintic: Option<f64>,
    maxk: f64,
    stepk: f64,
}

/// Tabulated Quintic-kernel transform on u ∈ [0, U_MAX] (linear interpolation; error < 1e-8).
const Q_N: usize = 16384;
const U_MAX: f64 = 2.0;

fn quintic_table() -> &'static [f64] {
    static T: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        (0..=Q_N + 1)
            .map(|i| quintic_ft(i as f64 * U_MAX / Q_N as f64))
            .collect()
    })
}

/// Fourier transform of GalSim's Quintic interpolation kernel at `u` cycles per pixel:
/// `s⁵ [s (55 − 19π²u²) + 2c (π²u² − 27)]`, `s = sin(πu)/(πu)`, `c = cos(πu)`
/// (roman-galsim.md §11 item 14).
pub fn quintic_ft(u: f64) -> f64 {
    let pu = std::f64::consts::PI * u;
    if pu.abs() < 1e-4 {
        return 1.0;
    }
    let s = pu.sin() / pu;
    let c = pu.cos();
    let p2 = pu * pu;
    s.powi(5) * (s * (55.0 - 19.0 * p2) + 2.0 * c * (p2 - 27.0))
}

#[inline]
fn quintic_fast(t: &[f64], u: f64) -> f64 {
    let x = u.abs() * (Q_N as f64 / U_MAX);
    if x >= Q_N as f64 {
        return quintic_ft(u);
    }
    let i = x as usize;
    let f = x - i as f64;
    t[i] + f * (t[i + 1] - t[i])
}

impl RomanPsf {
    /// The PSF of `key` in the SCA frame (not rotated), from the process-wide cache.
    ///
    /// # Errors
    /// As [`RomanOptics::build`].
    pub fn new(key: OpticsKey) -> Result<Self> {
        let optics = optics_cached(&key)?;
        Ok(Self::from_optics(optics, key))
    }

    /// The PSF at the centre of `sca` in `band`.
    ///
    /// # Errors
    /// As [`RomanOptics::build`].
    pub fn centre(band: Band, sca: u8) -> Result<Self> {
        Self::new(OpticsKey::centre(band, sca))
    }

    /// Wraps already built optics (not cached; e.g. a test pupil).
    pub fn from_optics(optics: Arc<RomanOptics>, key: OpticsKey) -> Self {
        let (maxk, stepk) = (optics.maxk, optics.stepk);
        let quintic = Some(optics.image_scale / (2.0 * std::f64::consts::PI));
        Self {
            optics,
            key,
            at: None,
            quintic,
            maxk,
            stepk,
        }
    }

    /// The same PSF without GalSim's Quintic image interpolation (see the type's docs).
    pub fn exact(&self) -> Self {
        Self {
            quintic: None,
            ..self.clone()
        }
    }

    /// The same PSF turned counter-clockwise by `theta` radians on the sky.
    pub fn rotated(&self, theta: f64) -> Self {
        let (s, c) = theta.sin_cos();
        // A = [[c, −s], [s, c]] (acting on the previous frame): compose with any earlier map.
        self.mapped([[c, -s], [s, c]])
    }

    /// The PSF mapped to the sky through a local WCS `jac` (arcsec per pixel; only its linear
    /// part is used): `A = jac.uv_matrix()/0.11`.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for a singular or non-finite Jacobian.
    pub fn with_wcs(&self, jac: &Jacobian) -> Result<Self> {
        let m = jac.uv_matrix();
        let det = jac.det();
        if !(det.is_finite() && det != 0.0) {
            return Err(Error::InvalidInput(
                "Roman PSF: singular or non-finite WCS Jacobian".into(),
            ));
        }
        let a = [
            [m[0][0] / PIXEL_SCALE, m[0][1] / PIXEL_SCALE],
            [m[1][0] / PIXEL_SCALE, m[1][1] / PIXEL_SCALE],
        ];
        Ok(self.mapped(a))
    }

    /// Applies the linear map `a` after the current one.
    fn mapped(&self, a: [[f64; 2]; 2]) -> Self {
        // Total map B = a·A_old; Bᵀ = A_oldᵀ·aᵀ.
        let old = self.at.unwrap_or([[1.0, 0.0], [0.0, 1.0]]);
        let at = [[a[0][0], a[1][0]], [a[0][1], a[1][1]]];
        let bt = [
            [
                old[0][0] * at[0][0] + old[0][1] * at[1][0],
                old[0][0] * at[0][1] + old[0][1] * at[1][1],
            ],
            [
                old[1][0] * at[0][0] + old[1][1] * at[1][0],
                old[1][0] * at[0][1] + old[1][1] * at[1][1],
            ],
        ];
        let (major, minor) = crate::profile::singular_values(bt);
        Self {
            optics: self.optics.clone(),
            key: self.key,
            at: Some(bt),
            quintic: self.quintic,
            maxk: self.optics.maxk / minor,
            stepk: self.optics.stepk / major,
        }
    }

    /// The key (band, SCA, position).
    pub fn key(&self) -> OpticsKey {
        self.key
    }

    /// The optics (OTF table and measured moments) in the SCA frame.
    pub fn optics(&self) -> &RomanOptics {
        &self.optics
    }

    /// Per-axis variance (arcsec²) of the Gaussian with the optical PSF's adaptive second
    /// moments, `T/2` (no pixel; rotation does not change T).
    pub fn sigma2(&self) -> f64 {
        0.5 * self.optics.admom_t
    }

    /// The PSF ⊗ pixel drawn on an `n × n` stamp of `scale` arcsec pixels centred on its true
    /// centre (the image metacal gets), drawn once per (PSF, map, n, scale) and then shared:
    /// every object of a simulation has the same one.
    ///
    /// # Errors
    /// As [`draw_fft`].
    pub fn psf_stamp(&self, n: usize, scale: f64) -> Result<Arc<Image>> {
        let at = self.at.unwrap_or([[1.0, 0.0], [0.0, 1.0]]);
        let key = (
            n,
            scale.to_bits(),
            [
                at[0][0].to_bits(),
                at[0][1].to_bits(),
                at[1][0].to_bits(),
                at[1][1].to_bits(),
            ],
            self.quintic.is_some(),
        );
        let lock = || self.optics.stamps.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, im)) = lock().iter().find(|(k, _)| *k == key) {
            return Ok(im.clone());
        }
        let im = Arc::new(self.draw(n, scale, [0.0, 0.0], true)?);
        let mut st = lock();
        if !st.iter().any(|(k, _)| *k == key) {
            if st.len() >= STAMP_CACHE {
                st.remove(0);
            }
            st.push((key, im.clone()));
        }
        Ok(im)
    }

    /// Draws the PSF on an `n × n` stamp of `scale` arcsec pixels (u along columns), centred
    /// at the stamp's true centre plus `offset` (row, col) pixels, with the pixel response
    /// when `add_pixel` (GalSim `method='auto'`) or point-sampled (`'no_pixel'`).
    ///
    /// # Errors
    /// As [`draw_fft`].
    pub fn draw(&self, n: usize, scale: f64, offset: [f64; 2], add_pixel: bool) -> Result<Image> {
        let c = (n as f64 - 1.0) / 2.0;
        let jac = Jacobian::from_scale(c + offset[0], c + offset[1], scale);
        draw_fft(&[self as &dyn KValue], n, n, &jac, add_pixel)
    }
}

impl KValue for RomanPsf {
    #[inline]
    fn kvalue(&self, ku: f64, kv: f64) -> Complex64 {
        let (x, y) = match self.at {
            None => (ku, kv),
            Some(b) => (b[0][0] * ku + b[0][1] * kv, b[1][0] * ku + b[1][1] * kv),
        };
        match self.quintic {
            None => self.optics.otf(x, y),
            Some(s) => {
                // The image's transform is periodic (period 1/s); the kernel's weights it.
                let (ux, uy) = (x * s, y * s);
                let z = self
                    .optics
                    .otf((ux - ux.round()) / s, (uy - uy.round()) / s);
                let t = quintic_table();
                z * (quintic_fast(t, ux) * quintic_fast(t, uy))
            }
        }
    }
    fn flux(&self) -> f64 {
        1.0
    }
    fn maxk(&self) -> f64 {
        self.maxk
    }
    fn stepk(&self) -> f64 {
        self.stepk
    }
}

impl Psf for RomanPsf {}
