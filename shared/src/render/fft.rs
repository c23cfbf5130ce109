//! Drawing by FFT with analytic k-values (GalSim `drawImage(method='fft')`).
//!
//! The world-frame profile (u, v) is mapped to pixel coordinates p = (Δcol, Δrow) by the inverse
//! of the Jacobian's linear part M (`(u, v) = M p`); its transform there is
//! `f̃_img(q) = f̃_world(M^{−T} q)` (flux preserved), optionally times the unit pixel box
//! `sinc(qx/2π) sinc(qy/2π)` (GalSim's `wcs.toWorld(Pixel(1))`). The k-grid is sampled with
//! spacing `dq = 2π/N` and inverse transformed, giving values at integer pixel offsets; the
//! sub-pixel part of the Jacobian centre enters as a phase `e^{i q·δ}`.
//!
//! Grid size: `N = good_fft_size(max(2π/stepk_img, 2·max|n| + 2, 128))`, where `n` are the
//! integer offsets of the stamp pixels from the origin pixel, so a periodic copy of the profile
//! lies at least `π/stepk_img` (the profile's folding radius) beyond every stamp pixel: no
//! wrap-around; 128 is GalSim's `minimum_fft_size`.
//! If `maxk_img` exceeds the Nyquist frequency π, the k-grid is extended to
//! `[−J, J]², J = ceil(maxk_img/dq)`, and folded onto the N-grid (exact aliasing of the point
//! sampled, pixel-convolved profile), as GalSim does.

use crate::error::{Error, Result};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::profile::{KValue, Profile, sinc_half, singular_values};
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
/// GalSim `minimum_fft_size`. The 99.5 % flux radius behind stepk leaves the wings of
/// heavy-tailed profiles (Moffat β = 2.5 falls as r⁻⁵) wrapping at ~5e-5 of the peak on small
/// grids; this floor makes the wrap negligible and keeps the result equal to GalSim's.
const MIN_FFT: usize = 128;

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
    active: Vec<bool>,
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

/// The FFT grid chosen for one drawing.
struct Grid {
    n: usize,
    /// Half-width of the (possibly folded) k-grid in grid steps.
    jk: i64,
    dq: f64,
    /// Integer origin pixel (row, col).
    ri: i64,
    ci: i64,
    /// Sub-pixel phase offsets (Δcol, Δrow) = integer − true origin.
    dx: f64,
    dy: f64,
    /// M^{−1}: sky (u, v) → pixel (Δcol, Δrow).
    minv: [[f64; 2]; 2],
}

/// Chooses N, the folding extent and the origin from the world maxk/stepk of the components.
fn plan_grid(
    maxk_w: f64,
    inv_stepk2_w: f64,
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    add_pixel: bool,
) -> Result<Grid> {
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
    let (major, minor) = singular_values(m);
    // Image frame: positions p = M⁻¹ w, so maxk·major(M) and stepk·minor(M).
    let mut maxk = maxk_w * major;
    let mut inv_stepk2 = inv_stepk2_w / (minor * minor);
    if add_pixel {
        maxk = maxk.min(2.0 / crate::profile::MAXK_THRESHOLD);
        inv_stepk2 += 1.0 / (PI * PI);
    }
    if maxk.is_nan() || maxk <= 0.0 || inv_stepk2.is_nan() {
        return Err(Error::InvalidInput(format!(
            "maxk {maxk}, 1/stepk² {inv_stepk2}"
        )));
    }
    let stepk = if inv_stepk2 > 0.0 {
        inv_stepk2.powf(-0.5)
    } else {
        PI
    };
    let ri = jac.row0.round();
    let ci = jac.col0.round();
    let max_n = [
        ri.abs(),
        (nrow as f64 - 1.0 - ri).abs(),
        ci.abs(),
        (ncol as f64 - 1.0 - ci).abs(),
    ]
    .into_iter()
    .fold(0.0, f64::max);
    let want = (2.0 * PI / stepk)
        .ceil()
        .max(2.0 * max_n + 2.0)
        .max(MIN_FFT as f64);
    if !want.is_finite() || want > MAX_KGRID as f64 {
        return Err(Error::Render(format!("FFT size {want} too large")));
    }
    let n = good_fft_size(want as usize);
    let dq = 2.0 * PI / n as f64;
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
    let jk = (jmax as usize).max(n / 2) as i64;
    let minv = [
        [m[1][1] / det, -m[0][1] / det],
        [-m[1][0] / det, m[0][0] / det],
    ];
    Ok(Grid {
        n,
        jk,
        dq,
        ri: ri as i64,
        ci: ci as i64,
        dx: ci - jac.col0,
        dy: ri - jac.row0,
        minv,
    })
}

/// Fills the folded half-plane k-grid with `sx[jx]·sy[jy]·kfun(jx, jy, qx, qy)` (sx, sy: the
/// separable phase e^{iqδ} and pixel factors, indexed by j + jk), transforms it and copies the
/// stamp out. `extra` is an additional pixel-frame shift (Δcol, Δrow) folded into the phase.
///
/// `zero_col(ix)` may report that the whole k-column jx = ix − jk vanishes (it is then skipped,
/// and so is the inverse FFT of a bin that receives only vanishing columns).
fn render_grid<F, Z>(
    g: &Grid,
    nrow: usize,
    ncol: usize,
    add_pixel: bool,
    extra: [f64; 2],
    zero_col: Z,
    mut kfun: F,
) -> Result<Image>
where
    F: FnMut(usize, usize, f64, f64) -> Complex64,
    Z: Fn(usize) -> bool,
{
    let (n, jk, dq) = (g.n, g.jk, g.dq);
    let half = n / 2;
    let nc = half + 1;
    CACHE.with(|cell| {
        // A k-value that itself draws (re-entrant use on this thread) gets a private cache.
        let mut private;
        let mut guard;
        let cache: &mut FftCache = match cell.try_borrow_mut() {
            Ok(g) => {
                guard = g;
                &mut guard
            }
            Err(_) => {
                private = FftCache::default();
                &mut private
            }
        };
        let (col_fft, row_fft) = cache.plans(n);
        cache.kgrid.clear();
        cache.kgrid.resize(nc * n, Complex64::new(0.0, 0.0));
        let fill = |v: &mut Vec<Complex64>, d: f64| {
            v.clear();
            v.extend((-jk..=jk).map(|j| {
                let q = j as f64 * dq;
                let (s, c) = (q * d).sin_cos();
                let p = if add_pixel { sinc_half(q) } else { 1.0 };
                Complex64::new(c * p, s * p)
            }));
        };
        fill(&mut cache.sx, g.dx - extra[0]);
        fill(&mut cache.sy, g.dy - extra[1]);
        let nn = n as i64;
        cache.active.clear();
        cache.active.resize(nc, false);
        for jx in -jk..=jk {
            let bx = jx.rem_euclid(nn) as usize;
            if bx > half {
                continue;
            }
            let ix = (jx + jk) as usize;
            if zero_col(ix) {
                continue;
            }
            cache.active[bx] = true;
            let qx = jx as f64 * dq;
            let fx = cache.sx[ix];
            let col = &mut cache.kgrid[bx * n..(bx + 1) * n];
            for jy in -jk..=jk {
                let iy = (jy + jk) as usize;
                let z = kfun(ix, iy, qx, jy as f64 * dq);
                let by = jy.rem_euclid(nn) as usize;
                col[by] += fx * cache.sy[iy] * z;
            }
        }
        // Inverse complex FFT along q_y of every kept column, in one batch.
        let need = col_fft
            .get_inplace_scratch_len()
            .max(row_fft.get_scratch_len());
        if cache.scratch.len() < need {
            cache.scratch.resize(need, Complex64::new(0.0, 0.0));
        }
        let sl = col_fft.get_inplace_scratch_len();
        for bx in 0..nc {
            if cache.active[bx] {
                col_fft.process_with_scratch(
                    &mut cache.kgrid[bx * n..(bx + 1) * n],
                    &mut cache.scratch[..sl],
                );
            }
        }
        cache.row_in.resize(nc, Complex64::new(0.0, 0.0));
        cache.row_out.resize(n, 0.0);
        let norm = 1.0 / (n as f64 * n as f64);
        let mut out = crate::scratch::take(nrow * ncol);
        for r in 0..nrow as i64 {
            let y = (r - g.ri).rem_euclid(nn) as usize;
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
                let x = (c - g.ci).rem_euclid(nn) as usize;
                out.push(cache.row_out[x] * norm);
            }
        }
        Image::from_vec(nrow, ncol, out)
    })
}

fn world_limits<'a>(maxk_stepk: impl Iterator<Item = (f64, f64)> + 'a) -> Result<(f64, f64)> {
    let mut maxk = f64::INFINITY;
    let mut inv_stepk2 = 0.0;
    for (mk, s) in maxk_stepk {
        maxk = maxk.min(mk);
        if s.is_nan() || s <= 0.0 {
            return Err(Error::InvalidInput(format!("component stepk {s}")));
        }
        if s.is_finite() {
            inv_stepk2 += 1.0 / (s * s);
        }
    }
    Ok((maxk, inv_stepk2))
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
/// GalSim equivalence: `obj.drawImage(nx=ncol, ny=nrow, wcs=JacobianWCS(dudcol, dudrow,
/// dvdcol, dvdrow), offset=(dx, dy), method='auto' or 'fft')` is this function with
/// `add_pixel = true` and `row0 = (nrow−1)/2 + dy`, `col0 = (ncol−1)/2 + dx`
/// (`method='no_pixel'`: `add_pixel = false`). Checked against GalSim 2.8.5 renders of
/// Gaussian, exponential, de Vaucouleurs, Moffat and bulge+disk+knots profiles on square and
/// sheared/rotated Jacobians: ≤ 2e-10 of the peak, except sheared Gaussians at ≤ 1e-5, where
/// GalSim zeroes k-values below `kvalue_accuracy` (1e-5) and this function does not (it agrees
/// with the exact pixel integral to 1e-10 there).
///
/// For [`Profile`] components prefer [`draw_fft_profiles`]: same result, with fast paths for
/// Gaussians and point sources.
///
/// The k-grid: values beyond maxk are dropped only through the grid extent (the full
/// `N × N` Nyquist box, or the folded `[−maxk, maxk]²` box), exactly as GalSim's drawFFT.
///
/// # Errors
/// [`Error::InvalidInput`] for an empty stamp, a singular or non-finite Jacobian, or components
/// with NaN or non-positive stepk/maxk; [`Error::Render`] if the folded k-grid would exceed
/// 16384² (components with an unbounded spectrum, e.g. bare point sources, need a PSF).
pub fn draw_fft(
    components: &[&dyn KValue],
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    add_pixel: bool,
) -> Result<Image> {
    let (maxk_w, inv_stepk2_w) = world_limits(components.iter().map(|c| (c.maxk(), c.stepk())))?;
    let g = plan_grid(maxk_w, inv_stepk2_w, nrow, ncol, jac, add_pixel)?;
    let minv = g.minv;
    render_grid(
        &g,
        nrow,
        ncol,
        add_pixel,
        [0.0, 0.0],
        |_| false,
        |_, _, qx, qy| {
            // k_world = M^{−T} q.
            let ku = minv[0][0] * qx + minv[1][0] * qy;
            let kv = minv[0][1] * qx + minv[1][1] * qy;
            let mut z = Complex64::new(1.0, 0.0);
            for c in components {
                z *= c.kvalue(ku, kv);
            }
            z
        },
    )
}

/// A profile that is a (transformed) Gaussian: flux, world covariance, world offset.
fn as_gaussian(p: &Profile) -> Option<(f64, [[f64; 2]; 2], [f64; 2])> {
    match p {
        Profile::Gaussian { sigma, flux } => Some((
            *flux,
            [[sigma * sigma, 0.0], [0.0, sigma * sigma]],
            [0.0, 0.0],
        )),
        Profile::Transformed {
            inner,
            jac: j,
            offset,
            flux_scale,
        } => {
            let (f, c, o) = as_gaussian(inner)?;
            // C' = J C Jᵀ, offset' = J o + offset.
            let jc = [
                [
                    j[0][0] * c[0][0] + j[0][1] * c[1][0],
                    j[0][0] * c[0][1] + j[0][1] * c[1][1],
                ],
                [
                    j[1][0] * c[0][0] + j[1][1] * c[1][0],
                    j[1][0] * c[0][1] + j[1][1] * c[1][1],
                ],
            ];
            let c2 = [
                [
                    jc[0][0] * j[0][0] + jc[0][1] * j[0][1],
                    jc[0][0] * j[1][0] + jc[0][1] * j[1][1],
                ],
                [
                    jc[1][0] * j[0][0] + jc[1][1] * j[0][1],
                    jc[1][0] * j[1][0] + jc[1][1] * j[1][1],
                ],
            ];
            let o2 = [
                j[0][0] * o[0] + j[0][1] * o[1] + offset[0],
                j[1][0] * o[0] + j[1][1] * o[1] + offset[1],
            ];
            Some((f * flux_scale, c2, o2))
        }
        _ => None,
    }
}

/// Splits a profile into its smooth part and its point sources `(flux, (u, v))`, distributing
/// sums and transformations over the knots.
type Points = Vec<(f64, [f64; 2])>;
fn split_points(p: &Profile) -> (Option<Profile>, Points) {
    match p {
        Profile::Knots { positions, flux } => {
            let each = if positions.is_empty() {
                0.0
            } else {
                flux / positions.len() as f64
            };
            (None, positions.iter().map(|x| (each, *x)).collect())
        }
        Profile::Sum(parts) => {
            let mut smooth = Vec::new();
            let mut pts = Vec::new();
            for q in parts {
                let (s, mut k) = split_points(q);
                smooth.extend(s);
                pts.append(&mut k);
            }
            let smooth = match smooth.len() {
                0 => None,
                1 => smooth.pop(),
                _ => Some(Profile::Sum(smooth)),
            };
            (smooth, pts)
        }
        Profile::Transformed {
            inner,
            jac: j,
            offset,
            flux_scale,
        } => {
            let (s, pts) = split_points(inner);
            let s = s.map(|s| Profile::Transformed {
                inner: Box::new(s),
                jac: *j,
                offset: *offset,
                flux_scale: *flux_scale,
            });
            let pts = pts
                .into_iter()
                .map(|(a, x)| {
                    let u = j[0][0] * x[0] + j[0][1] * x[1] + offset[0];
                    let v = j[1][0] * x[0] + j[1][1] * x[1] + offset[1];
                    (a * flux_scale, [u, v])
                })
                .collect();
            (s, pts)
        }
        other => (Some(other.clone()), Vec::new()),
    }
}

/// [`draw_fft`] for [`Profile`] components, with two fast paths that choose the same grid and
/// agree with [`draw_fft`] to rounding:
/// * every component a (sheared, shifted, rotated, dilated) Gaussian: their convolution is one
///   anisotropic Gaussian, whose k-values factor into per-axis tables and one cross-term
///   exponential (none for a diagonal pixel-frame covariance); k-values below 1e-18 of the
///   flux are dropped, and with them every k-column that holds no larger value;
/// * components holding point sources (knots): each point's phase `e^{−i q·p}` factors into
///   per-axis tables, so a knot costs one complex product per k-point instead of a sine and a
///   cosine (25 knots: ~10× faster).
///
/// # Errors
/// As [`draw_fft`].
pub fn draw_fft_profiles(
    components: &[&Profile],
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    add_pixel: bool,
) -> Result<Image> {
    // the convolution of Gaussians: fluxes multiply, covariances and centres add
    let mut flux = 1.0;
    let mut cw = [[0.0; 2]; 2];
    let mut ow = [0.0; 2];
    for p in components {
        let Some((f, c, o)) = as_gaussian(p) else {
            return draw_fft_with(components, &[], nrow, ncol, jac, add_pixel);
        };
        flux *= f;
        for a in 0..2 {
            ow[a] += o[a];
            for b in 0..2 {
                cw[a][b] += c[a][b];
            }
        }
    }
    let (maxk_w, inv_stepk2_w) = world_limits(components.iter().map(|c| (c.maxk(), c.stepk())))?;
    let g = plan_grid(maxk_w, inv_stepk2_w, nrow, ncol, jac, add_pixel)?;
    // Pixel frame: p = M⁻¹ w, so C_img = M⁻¹ C M⁻ᵀ and p0 = M⁻¹ o.
    let mi = g.minv;
    let t = [
        [
            mi[0][0] * cw[0][0] + mi[0][1] * cw[1][0],
            mi[0][0] * cw[0][1] + mi[0][1] * cw[1][1],
        ],
        [
            mi[1][0] * cw[0][0] + mi[1][1] * cw[1][0],
            mi[1][0] * cw[0][1] + mi[1][1] * cw[1][1],
        ],
    ];
    let cxx = t[0][0] * mi[0][0] + t[0][1] * mi[0][1];
    let cxy = t[0][0] * mi[1][0] + t[0][1] * mi[1][1];
    let cyy = t[1][0] * mi[1][0] + t[1][1] * mi[1][1];
    let p0 = [
        mi[0][0] * ow[0] + mi[0][1] * ow[1],
        mi[1][0] * ow[0] + mi[1][1] * ow[1],
    ];
    let (jk, dq) = (g.jk, g.dq);
    let diag = cxy.abs() <= 1e-15 * (cxx + cyy);
    // Per-axis exponents. The diagonal case multiplies per-axis tables; with a cross term the
    // factors e^{−cxx qx²/2}·e^{−cxy qx qy} can underflow and overflow (0·∞ = NaN for very
    // elongated, diagonal objects), so the whole exponent is evaluated at once there. The
    // tables are lent from the thread's pool.
    let len = (2 * jk + 1) as usize;
    crate::scratch::zeroed_parts([len; 5], |[ax, ay, ex, ey, col_max_exp]| {
        let q2 = |i: usize| ((i as i64 - jk) as f64 * dq).powi(2);
        for i in 0..len {
            ax[i] = -0.5 * cxx * q2(i);
            ay[i] = -0.5 * cyy * q2(i);
        }
        for i in 0..len {
            ex[i] = flux * ax[i].exp();
            ey[i] = ay[i].exp();
        }
        // A column can be skipped when even its largest value (over qy) is negligible: for the
        // correlated form that maximum's exponent is −qx² (cxx − cxy²/cyy)/2, not −cxx qx²/2.
        let cond = if diag { cxx } else { cxx - cxy * cxy / cyy };
        for (i, c) in col_max_exp.iter_mut().enumerate() {
            *c = -0.5 * cond * q2(i);
        }
        // k-values below NEGLIGIBLE_K of the flux are dropped (columns whose largest value is
        // below it are skipped with their FFTs, other points without their exponential): together
        // they change no pixel by more than ~1e-20 of the flux, far below rounding at the peak.
        let cut = NEGLIGIBLE_K.ln();
        render_grid(
            &g,
            nrow,
            ncol,
            add_pixel,
            p0,
            |ix| col_max_exp[ix] < cut,
            |ix, iy, qx, qy| {
                let v = if diag {
                    ex[ix] * ey[iy]
                } else {
                    let e = ax[ix] + ay[iy] - cxy * qx * qy;
                    if e < cut { 0.0 } else { flux * e.exp() }
                };
                Complex64::new(v, 0.0)
            },
        )
    })
}

/// Relative size (to the k = 0 value, the flux) below which the Gaussian fast path drops
/// k-values.
const NEGLIGIBLE_K: f64 = 1e-18;

/// Amplitudes and per-axis phase tables `[point][j + jk]` of one component's point sources.
type PointTables = (Vec<f64>, Vec<Vec<Complex64>>, Vec<Vec<Complex64>>);

/// [`draw_fft`] of `profiles` convolved with `others` (e.g. an image-based or optical PSF that
/// is not a [`Profile`]), in that order: the same grid as `draw_fft` of the concatenated
/// list, with the knots of `profiles` drawn from separable phase tables as in
/// [`draw_fft_profiles`] (agreeing with [`draw_fft`] to rounding; a realistic HLIS galaxy with 25
/// knots spent about a quarter of its render time in their sines and cosines).
///
/// # Errors
/// As [`draw_fft`].
pub fn draw_fft_with(
    profiles: &[&Profile],
    others: &[&dyn KValue],
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    add_pixel: bool,
) -> Result<Image> {
    let split: Vec<(Option<Profile>, Points)> = profiles.iter().map(|p| split_points(p)).collect();
    if split.iter().all(|(_, pts)| pts.is_empty()) {
        let mut dyns: Vec<&dyn KValue> = profiles.iter().map(|p| *p as &dyn KValue).collect();
        dyns.extend_from_slice(others);
        return draw_fft(&dyns, nrow, ncol, jac, add_pixel);
    }
    draw_with_points(profiles, &split, others, nrow, ncol, jac, add_pixel)
}

/// Generic drawing where point sources use separable phase tables; `others` are convolved in
/// after the profiles (k-values multiplied in that order, as [`draw_fft`] does).
fn draw_with_points(
    components: &[&Profile],
    split: &[(Option<Profile>, Points)],
    others: &[&dyn KValue],
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    add_pixel: bool,
) -> Result<Image> {
    let (maxk_w, inv_stepk2_w) = world_limits(
        components
            .iter()
            .map(|c| (c.maxk(), c.stepk()))
            .chain(others.iter().map(|c| (c.maxk(), c.stepk()))),
    )?;
    let g = plan_grid(maxk_w, inv_stepk2_w, nrow, ncol, jac, add_pixel)?;
    let (jk, dq, mi) = (g.jk, g.dq, g.minv);
    let len = (2 * jk + 1) as usize;
    // Per component: phase tables [point][j] for both axes (pixel-frame positions).
    let tables: Vec<PointTables> = split
        .iter()
        .map(|(_, pts)| {
            let mut amps = Vec::with_capacity(pts.len());
            let mut tx = Vec::with_capacity(pts.len());
            let mut ty = Vec::with_capacity(pts.len());
            for (a, w) in pts {
                let px = mi[0][0] * w[0] + mi[0][1] * w[1];
                let py = mi[1][0] * w[0] + mi[1][1] * w[1];
                let tab = |p: f64| -> Vec<Complex64> {
                    (-jk..=jk)
                        .map(|j| {
                            let (s, c) = (-(j as f64) * dq * p).sin_cos();
                            Complex64::new(c, s)
                        })
                        .collect()
                };
                amps.push(*a);
                tx.push(tab(px));
                ty.push(tab(py));
            }
            debug_assert!(tx.iter().all(|t| t.len() == len));
            (amps, tx, ty)
        })
        .collect();
    render_grid(
        &g,
        nrow,
        ncol,
        add_pixel,
        [0.0, 0.0],
        |_| false,
        |ix, iy, qx, qy| {
            let ku = mi[0][0] * qx + mi[1][0] * qy;
            let kv = mi[0][1] * qx + mi[1][1] * qy;
            let mut z = Complex64::new(1.0, 0.0);
            for ((smooth, _), (amps, tx, ty)) in split.iter().zip(&tables) {
                let mut f = match smooth {
                    Some(p) => p.kvalue(ku, kv),
                    None => Complex64::new(0.0, 0.0),
                };
                for ((a, x), y) in amps.iter().zip(tx).zip(ty) {
                    f += x[ix] * y[iy] * *a;
                }
                z *= f;
            }
            for c in others {
                z *= c.kvalue(ku, kv);
            }
            z
        },
    )
}
