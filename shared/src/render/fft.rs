//! Drawing by FFT with analytic k-values (GalSim `drawImage(method='fft')`).
//!
//! The world-frame profile (u, v) is mapped to pixel coordinates p = (Δcol, Δrow) by the inverse
//! of the Jacobian's linear part M (`(u, v) = M p`); its transform there is
//! `f̃_img(q) = f̃_world(M^{−T} q)` (flux preserved), optionally times the unit pixel box
//! `sinc(qx/2π) sinc(qy/2π)` (GalSim's `wcs.toWorld(Pixel(1))`). The k-grid is sampled with
//! spacing `dq = 2π/N` and inverse transformed, giving values at integer pixel offsets; the
//! sub-pixel part of the Jacobian centre enters as a phase `e^{i q·δ}`.
//!
//! Grid size: `N = good_fft_size(max(2π/stepk_img, 2·max|n| + 2))`, where `n` are the integer
//! offsets of the stamp pixels from the origin pixel, so a periodic copy of the profile lies at
//! least `π/stepk_img` (the profile's folding radius) beyond every stamp pixel: no wrap-around.
//! If `maxk_img` exceeds the Nyquist frequency π, the k-grid is extended to
//! `[−J, J]², J = ceil(maxk_img/dq)`, and folded onto the N-grid (exact aliasing of the point
//! sampled, pixel-convolved profile), as GalSim does.

use crate::error::{Error, Result};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::profile::{KValue, sinc_half, singular_values};
use num_complex::Complex64;
use realfft::{ComplexToReal, RealFftPlanner};
use rustfft::{Fft, FftPlanner};
use std::cell::RefCell;
use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::Arc;

/// Largest folded k-grid side allowed (GalSim's `maximum_fft_size` is 8192; we refuse beyond
/// twice that instead of allocating without bound).
const MAX_KGRID: usize = 16384;

/// Smallest FFT size ≥ n of the form 2^k or 3·2^k (GalSim `good_fft_size`).
pub fn good_fft_size(n: usize) -> usize {
    let n = n.max(2);
    let p2 = n.next_power_of_two();
    let p3 = 3 * (p2 / 4);
    if p3 >= n && p3 > 0 { p3 } else { p2 }
}

struct Plans {
    col: Arc<dyn Fft<f64>>,
    row: Arc<dyn ComplexToReal<f64>>,
}

#[derive(Default)]
struct FftCache {
    planner: Option<FftPlanner<f64>>,
    rplanner: Option<RealFftPlanner<f64>>,
    plans: HashMap<usize, Plans>,
    kgrid: Vec<Complex64>,
    scratch: Vec<Complex64>,
    row_in: Vec<Complex64>,
    row_out: Vec<f64>,
    sx: Vec<Complex64>,
    sy: Vec<Complex64>,
}

impl FftCache {
    fn plans(&mut self, n: usize) -> (Arc<dyn Fft<f64>>, Arc<dyn ComplexToReal<f64>>) {
        if !self.plans.contains_key(&n) {
            let col = self
                .planner
                .get_or_insert_with(FftPlanner::new)
                .plan_fft_inverse(n);
            let row = self
                .rplanner
                .get_or_insert_with(RealFftPlanner::new)
                .plan_fft_inverse(n);
            self.plans.insert(n, Plans { col, row });
        }
        let p = &self.plans[&n];
        (p.col.clone(), p.row.clone())
    }
}

thread_local! {
    static CACHE: RefCell<FftCache> = RefCell::new(FftCache::default());
}

/// Draws the convolution of `components` (plus the pixel box of the Jacobian when
/// `add_pixel`) onto an `nrow × ncol` stamp by FFT with analytic k-values.
///
/// The profile origin (u, v) = (0, 0) lands at the Jacobian's `(row0, col0)`, so a sub-pixel
/// offset is chosen through the Jacobian centre or a shift of a component. Pixel values are flux
/// per pixel (their sum is the flux when the stamp holds the profile). General (sheared, rotated,
/// flipped) Jacobians are handled; the pixel is the Jacobian-distorted unit box, as GalSim's
/// `wcs.toWorld(Pixel(1))`.
///
/// # Errors
/// [`Error::InvalidInput`] for an empty stamp, a singular or non-finite Jacobian, or components
/// with non-finite or non-positive stepk/maxk; [`Error::Render`] if the folded k-grid would
/// exceed 16384² (components with an unbounded spectrum, e.g. bare point sources, need a PSF).
pub fn draw_fft(
    components: &[&dyn KValue],
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    add_pixel: bool,
) -> Result<Image> {
    if nrow == 0 || ncol == 0 {
        return Err(Error::InvalidInput(format!("empty stamp {nrow}x{ncol}")));
    }
    let det = jac.det();
    let m = jac.uv_matrix();
    if !(det.is_finite() && det != 0.0 && jac.row0.is_finite() && jac.col0.is_finite()) {
        return Err(Error::InvalidInput(
            "singular or non-finite Jacobian".into(),
        ));
    }
    // World-frame maxk/stepk of the convolution.
    let mut maxk_w = f64::INFINITY;
    let mut inv_stepk2 = 0.0;
    for c in components {
        maxk_w = maxk_w.min(c.maxk());
        let s = c.stepk();
        if !(s > 0.0) || s.is_nan() {
            return Err(Error::InvalidInput(format!("component stepk {s}")));
        }
        if s.is_finite() {
            inv_stepk2 += 1.0 / (s * s);
        }
    }
    let (major, minor) = singular_values(m);
    // Image frame: positions p = M⁻¹ w, so maxk·major(M) and stepk·minor(M).
    let mut maxk = maxk_w * major;
    let mut inv_stepk2_img = inv_stepk2 / (minor * minor);
    if add_pixel {
        maxk = maxk.min(2.0 / crate::profile::MAXK_THRESHOLD);
        inv_stepk2_img += 1.0 / (PI * PI);
    }
    if !(maxk > 0.0) {
        return Err(Error::InvalidInput(format!("maxk {maxk}")));
    }
    let stepk = if inv_stepk2_img > 0.0 {
        inv_stepk2_img.powf(-0.5)
    } else {
        PI
    };

    // Integer origin pixel and sub-pixel phase offset δ = (integer − true) origin.
    let ri = jac.row0.round();
    let ci = jac.col0.round();
    let (dy, dx) = (ri - jac.row0, ci - jac.col0);
    let max_n = [
        ri.abs(),
        (nrow as f64 - 1.0 - ri).abs(),
        ci.abs(),
        (ncol as f64 - 1.0 - ci).abs(),
    ]
    .into_iter()
    .fold(0.0, f64::max);
    let good = (2.0 * PI / stepk).ceil();
    let want = good.max(2.0 * max_n + 2.0);
    if !(want.is_finite()) || want > MAX_KGRID as f64 {
        return Err(Error::Render(format!("FFT size {want} too large")));
    }
    let n = good_fft_size(want as usize);
    let dq = 2.0 * PI / n as f64;
    let half = n / 2;
    let jmax = if maxk.is_finite() {
        (maxk / dq).ceil()
    } else {
        f64::INFINITY
    };
    if jmax > (MAX_KGRID / 2) as f64 {
        return Err(Error::Render(format!(
            "maxk {maxk:.3e} rad/pixel needs a {}-point k-grid; add a PSF",
            2.0 * jmax
        )));
    }
    let jk = (jmax as usize).max(half) as i64;

    // k_world = M^{−T} q.
    let minv = [
        [m[1][1] / det, -m[0][1] / det],
        [-m[1][0] / det, m[0][0] / det],
    ];
    let nc = half + 1;

    CACHE.with(|cache| {
        let mut cache = cache.borrow_mut();
        let (col_fft, row_fft) = cache.plans(n);
        let cache = &mut *cache;
        cache.kgrid.clear();
        cache.kgrid.resize(nc * n, Complex64::new(0.0, 0.0));
        // Separable factors: phase e^{iqδ} and pixel box, indexed by j + jk.
        let len = (2 * jk + 1) as usize;
        let fill = |v: &mut Vec<Complex64>, d: f64| {
            v.clear();
            v.extend((-jk..=jk).map(|j| {
                let q = j as f64 * dq;
                let (s, c) = (q * d).sin_cos();
                let p = if add_pixel { sinc_half(q) } else { 1.0 };
                Complex64::new(c * p, s * p)
            }));
        };
        fill(&mut cache.sx, dx);
        fill(&mut cache.sy, dy);
        debug_assert_eq!(cache.sx.len(), len);
        let nn = n as i64;
        for jx in -jk..=jk {
            let bx = jx.rem_euclid(nn) as usize;
            if bx > half {
                continue;
            }
            let qx = jx as f64 * dq;
            let fx = cache.sx[(jx + jk) as usize];
            let colbase = bx * n;
            for jy in -jk..=jk {
                let qy = jy as f64 * dq;
                let ku = minv[0][0] * qx + minv[1][0] * qy;
                let kv = minv[0][1] * qx + minv[1][1] * qy;
                let mut z = fx * cache.sy[(jy + jk) as usize];
                for c in components {
                    z *= c.kvalue(ku, kv);
                }
                let by = jy.rem_euclid(nn) as usize;
                cache.kgrid[colbase + by] += z;
            }
        }
        // Inverse complex FFT along rows (q_y) of every kept column, in one batch.
        let need = col_fft
            .get_inplace_scratch_len()
            .max(row_fft.get_scratch_len());
        if cache.scratch.len() < need {
            cache.scratch.resize(need, Complex64::new(0.0, 0.0));
        }
        col_fft.process_with_scratch(
            &mut cache.kgrid,
            &mut cache.scratch[..col_fft.get_inplace_scratch_len()],
        );
        cache.row_in.resize(nc, Complex64::new(0.0, 0.0));
        cache.row_out.resize(n, 0.0);
        let norm = 1.0 / (n as f64 * n as f64);
        let mut out = Vec::with_capacity(nrow * ncol);
        let ri = ri as i64;
        let ci = ci as i64;
        for r in 0..nrow as i64 {
            let y = (r - ri).rem_euclid(nn) as usize;
            for bx in 0..nc {
                cache.row_in[bx] = cache.kgrid[bx * n + y];
            }
            cache.row_in[0].im = 0.0;
            cache.row_in[nc - 1].im = 0.0;
            let sl = row_fft.get_scratch_len();
            row_fft
                .process_with_scratch(
                    &mut cache.row_in,
                    &mut cache.row_out,
                    &mut cache.scratch[..sl],
                )
                .map_err(|e| Error::Render(format!("inverse real FFT: {e}")))?;
            for c in 0..ncol as i64 {
                let x = (c - ci).rem_euclid(nn) as usize;
                out.push(cache.row_out[x] * norm);
            }
        }
        Image::from_vec(nrow, ncol, out)
    })
}
