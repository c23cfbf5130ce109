//! The HLIS stamp rule, measured on the rendered profile.
//!
//! # The rule ([`StampRule::PsfRelative`], the default of [`stamp_size`])
//! The smallest even side `s` whose centred box holds `flux_fraction` of the galaxy's light
//! *relative to what the same box holds of a point source*:
//! `B_gal(o) / F_gal ≥ flux_fraction · B_psf(o) / F_psf`, where `B(o)` is the flux of the
//! PSF- and pixel-convolved image in the centred `o × o` box and `s = o + 1`.
//!
//! Why relative: the Roman optical PSF's diffraction wings cannot be held by any stamp a
//! survey would cut. Measured on the farm's Roman PSF (SCA 1 centre, 0.11″ pixels, pixel
//! included) a point source's centred box holds, in H158, 95.1 % at 33 px, 98.9 % at 129 px and
//! 99.44 % at 257 px (J129 96.3 / 99.1 / 99.58 %, F184 94.2 / 98.7 / 99.34 %; the paper: its
//! 32-pixel PSF stamps lose 2–4 % of the PSF flux). An absolute 99.5 % of the convolved flux
//! therefore needs more than 256 pixels for *every* H158 galaxy. The relative rule asks the
//! stamp to hold the galaxy as completely as it holds a star: the galaxy's own extent (a
//! bulge's r^{1/4} wings, a large disk) sets the size, the PSF's wings do not. For a PSF whose
//! wings are negligible at the stamp's size (Gaussian, Moffat β ≥ 3) it is the absolute rule
//! to within the PSF's missing flux; [`StampRule::Absolute`] is that rule exactly.
//! A point source needs no stamp under the relative rule (side 2): callers apply their own
//! floor (e.g. the 32-pixel PSF stamps of the paper).
//!
//! # Even sides
//! The side is **even** — as roman_imsim's power-of-two stamps and MEDS box sizes (even boxes
//! also keep FFT sizes friendly) — and it is the measured odd box `o` plus one, so an object
//! anywhere within half a pixel of the even stamp's centre (any sub-pixel offset) keeps its
//! whole `o × o` box inside the stamp.
//!
//! # Drawing
//! The profile (already sheared) ⊗ PSF ⊗ pixel is drawn by FFT ([`draw_fft`], GalSim's
//! `method='auto'`) on an odd stamp of `2m + 1` pixels with the object on the centre of the
//! central pixel, and the boxes up to `m` are summed ring by ring. The FFT period is then at
//! least `2m + 2` pixels, so flux wrapping around the periodic grid comes only from beyond
//! 1.5 m of the centre. `m` starts at 63 (the minimum FFT size, 128, costs nothing more) and
//! doubles until the rule is met or the box would exceed `max`. The relative rule draws the
//! PSF alone too (a point source through the same code), twice the cost.

use crate::error::{Error, Result};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::profile::{KValue, Profile};
use crate::render::draw_fft;

/// Smallest box (odd side) measured by the first drawing.
const FIRST_BOX: usize = 63;

/// A drawn point source and its centred box fluxes.
type Star = std::sync::Arc<(Image, Vec<f64>)>;

/// What a stamp must hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StampRule {
    /// `flux_fraction` of the galaxy's light relative to the point source's share in the same
    /// box (see the module docs): the default.
    PsfRelative,
    /// `flux_fraction` of the total convolved flux (profile flux × PSF flux).
    Absolute,
}

/// Stamp side (pixels, **even**; see the module docs) that holds `flux_fraction` of the flux
/// of `profile` (already sheared, before the PSF) convolved with `psf` and the pixel of
/// `pixel_scale` arcsec, measured on the drawn profile, relative to the share of a point
/// source's flux the same box holds ([`StampRule::PsfRelative`]); `None` when it would exceed
/// `max` (roman_imsim drops objects needing more than 256 pixels) — and also when the inputs
/// are invalid or the drawing fails; [`try_stamp_size`] tells those apart. For many objects
/// with one PSF use a [`StampSizer`] (it draws the PSF once).
pub fn stamp_size(
    profile: &Profile,
    psf: &dyn KValue,
    pixel_scale: f64,
    flux_fraction: f64,
    max: usize,
) -> Option<usize> {
    try_stamp_size(
        profile,
        psf,
        pixel_scale,
        flux_fraction,
        max,
        StampRule::PsfRelative,
    )
    .ok()
    .flatten()
}

/// [`stamp_size`] with errors and a choice of rule: `Ok(None)` only when the stamp would exceed
/// `max`.
///
/// # Errors
/// As [`StampSizer::new`] and [`StampSizer::size`].
pub fn try_stamp_size(
    profile: &Profile,
    psf: &dyn KValue,
    pixel_scale: f64,
    flux_fraction: f64,
    max: usize,
    rule: StampRule,
) -> Result<Option<usize>> {
    StampSizer::new(psf, pixel_scale, flux_fraction, max, rule)?.size(profile)
}

/// Flux of the centred odd boxes of `img` (odd side, object on the central pixel): entry `r` is
/// the box of side `2r + 1`, for `r ≤ rmax`.
fn box_fluxes(img: &Image, rmax: usize) -> Vec<f64> {
    let mid = (img.nrow() - 1) / 2;
    let mut out = Vec::with_capacity(rmax + 1);
    let mut sum = img.get(mid, mid);
    out.push(sum);
    for r in 1..=rmax {
        let (lo, hi) = (mid - r, mid + r);
        for col in lo..=hi {
            sum += img.get(lo, col) + img.get(hi, col);
        }
        for row in lo + 1..hi {
            sum += img.get(row, lo) + img.get(row, hi);
        }
        out.push(sum);
    }
    out
}

fn draw_centred(components: &[&dyn KValue], side: usize, pixel_scale: f64) -> Result<Image> {
    let c = (side - 1) as f64 / 2.0;
    let jac = Jacobian::from_scale(c, c, pixel_scale);
    let img = draw_fft(components, side, side, &jac, true)?;
    if !img.all_finite() {
        return Err(Error::Render("stamp size: non-finite pixels".into()));
    }
    Ok(img)
}

/// Splits a profile into its smooth part and its point sources `(flux, [u, v])`, carrying
/// sums and transformations (shear, shift, flux scale) over the points.
fn split_points(p: &Profile, pts: &mut Vec<(f64, [f64; 2])>) -> Option<Profile> {
    match p {
        Profile::Knots { positions, flux } => {
            let f = flux / positions.len().max(1) as f64;
            pts.extend(positions.iter().map(|x| (f, *x)));
            None
        }
        Profile::Sum(parts) => {
            let smooth: Vec<Profile> = parts.iter().filter_map(|q| split_points(q, pts)).collect();
            match smooth.len() {
                0 => None,
                1 => smooth.into_iter().next(),
                _ => Some(Profile::Sum(smooth)),
            }
        }
        Profile::Transformed {
            inner,
            jac,
            offset,
            flux_scale,
        } => {
            let mut inner_pts = Vec::new();
            let smooth = split_points(inner, &mut inner_pts);
            pts.extend(inner_pts.into_iter().map(|(f, x)| {
                (
                    f * flux_scale,
                    [
                        jac[0][0] * x[0] + jac[0][1] * x[1] + offset[0],
                        jac[1][0] * x[0] + jac[1][1] * x[1] + offset[1],
                    ],
                )
            }));
            smooth.map(|s| Profile::Transformed {
                inner: Box::new(s),
                jac: *jac,
                offset: *offset,
                flux_scale: *flux_scale,
            })
        }
        other => Some(other.clone()),
    }
}

/// The stamp rule for one PSF, pixel scale, fraction and limit: the point source's image is
/// drawn once per drawing size and reused for every object (and for the objects' knots).
///
/// Knots: the image of a point source at (u, v) is the drawn point-source image moved by the
/// whole number of pixels nearest to (u/p, v/p) — exact but for that sub-pixel rounding, which
/// the even side's half-pixel margin covers — instead of one more Fourier term per knot and
/// k-point (25 knots cost ~5× the rest of the drawing). The smooth part (bulge, disk) is drawn
/// exactly.
pub struct StampSizer<'a> {
    psf: &'a dyn KValue,
    pixel_scale: f64,
    flux_fraction: f64,
    max: usize,
    rule: StampRule,
    /// Point-source images and their box fluxes per drawing half-width `m`.
    stars: std::sync::Mutex<Vec<(usize, Star)>>,
}

impl<'a> StampSizer<'a> {
    /// A sizer for `psf` on `pixel_scale` arcsec pixels.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for a non-positive pixel scale, a fraction outside (0, 1), `max`
    /// below 2 or a PSF with a non-finite or non-positive flux.
    pub fn new(
        psf: &'a dyn KValue,
        pixel_scale: f64,
        flux_fraction: f64,
        max: usize,
        rule: StampRule,
    ) -> Result<Self> {
        if !(pixel_scale.is_finite() && pixel_scale > 0.0) {
            return Err(Error::InvalidInput(format!(
                "stamp size: pixel scale {pixel_scale} must be > 0"
            )));
        }
        if !(flux_fraction > 0.0 && flux_fraction < 1.0) {
            return Err(Error::InvalidInput(format!(
                "stamp size: flux fraction {flux_fraction} must be in (0, 1)"
            )));
        }
        if max < 2 {
            return Err(Error::InvalidInput(format!(
                "stamp size: max {max} must be >= 2"
            )));
        }
        let fp = psf.flux();
        if !(fp.is_finite() && fp > 0.0) {
            return Err(Error::InvalidInput(format!(
                "stamp size: PSF flux {fp} must be finite and > 0"
            )));
        }
        Ok(Self {
            psf,
            pixel_scale,
            flux_fraction,
            max,
            rule,
            stars: std::sync::Mutex::new(Vec::new()),
        })
    }

    /// The point-source image of half-width `m` and its box fluxes (drawn once).
    fn star(&self, m: usize) -> Result<Star> {
        if let Some((_, s)) = self.lock_stars().iter().find(|(k, _)| *k == m) {
            return Ok(s.clone());
        }
        let point = Profile::point_source(1.0);
        let img = draw_centred(&[&point, self.psf], 2 * m + 1, self.pixel_scale)?;
        let boxes = box_fluxes(&img, (m - 1) / 2);
        let s = std::sync::Arc::new((img, boxes));
        self.lock_stars().push((m, s.clone()));
        Ok(s)
    }

    fn lock_stars(&self) -> std::sync::MutexGuard<'_, Vec<(usize, Star)>> {
        self.stars.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The even stamp side for `profile` (already sheared, before the PSF); `Ok(None)` when it
    /// would exceed `max`.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for an invalid profile or a non-finite or non-positive flux;
    /// rendering errors of [`draw_fft`].
    pub fn size(&self, profile: &Profile) -> Result<Option<usize>> {
        profile.validate()?;
        let (fg, fp) = (profile.total_flux(), self.psf.flux());
        if !(fg.is_finite() && fg > 0.0) {
            return Err(Error::InvalidInput(format!(
                "stamp size: profile flux {fg} must be finite and > 0"
            )));
        }
        let mut pts = Vec::new();
        let smooth = split_points(profile, &mut pts);
        let max = self.max;
        // Largest odd box whose even stamp (box + 1) fits in `max`.
        let largest = if max.is_multiple_of(2) {
            max - 1
        } else {
            max - 2
        };
        let mut m = FIRST_BOX.min(largest);
        loop {
            let side = 2 * m + 1;
            let rmax = (m - 1) / 2;
            let star = self.star(m)?;
            let mut img = match &smooth {
                Some(sm) => draw_centred(&[sm, self.psf], side, self.pixel_scale)?,
                None => Image::zeros(side, side),
            };
            add_points(&mut img, &star.0, &pts, self.pixel_scale);
            let gal = box_fluxes(&img, rmax);
            for (r, &b) in gal.iter().enumerate() {
                let need = match self.rule {
                    StampRule::PsfRelative => self.flux_fraction * fg * star.1[r],
                    StampRule::Absolute => self.flux_fraction * fg * fp,
                };
                if b >= need {
                    let o = 2 * r + 1;
                    return Ok(if o < max { Some(o + 1) } else { None });
                }
            }
            if m >= largest {
                return Ok(None);
            }
            m = (2 * m + 1).min(largest);
        }
    }
}

/// Adds `flux ×` the point-source image `star` moved to each point (nearest whole pixel).
fn add_points(img: &mut Image, star: &Image, pts: &[(f64, [f64; 2])], scale: f64) {
    let n = img.nrow() as i64;
    for &(f, [u, v]) in pts {
        let (dc, dr) = ((u / scale).round() as i64, (v / scale).round() as i64);
        if dc.abs() >= n || dr.abs() >= n {
            continue;
        }
        for row in 0..n {
            let sr = row - dr;
            if !(0..n).contains(&sr) {
                continue;
            }
            for col in 0..n {
                let sc = col - dc;
                if (0..n).contains(&sc) {
                    let add = f * star.get(sr as usize, sc as usize);
                    let cur = img.get(row as usize, col as usize);
                    img.set(row as usize, col as usize, cur + add);
                }
            }
        }
    }
}
