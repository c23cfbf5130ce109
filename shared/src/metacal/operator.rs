//! The metacal operator for one observation: one deconvolved k-grid and one target, applied
//! for every shear.
//!
//! For a complex stamp `z` (image + i·rotated noise), the output of one type with world shear
//! matrix `S` is, at output pixel frequency `q` (rad/pixel) and world frequency `k = J⁻ᵀq`:
//! `O(q) = G(k) · D(Jᵀ S k)` if `|S k| ≤ maxk_psf`, else 0, with
//! `D(q') = Z(q') / P(q')` (GalSim's deconvolution rule: `1/P` when `|P| ≥ 1e-5·flux_psf`, else
//! `1/(1e-5·flux_psf)`), `Z`, `P` the Lanczos-15 interpolants' FTs (centred on the stamps' true
//! centres) and `G(k) = flux_psf·exp(−|k|²σ²/2)` the dilated target. The stamp is then
//! `out(n) = (1/N²) Σ_q O(q) e^{i q·(n−c)}` on an `N = n_out` grid whose frequencies beyond
//! Nyquist are folded back (GalSim's `wrap`). The operator is real-linear and maps real
//! images to real images, so real and imaginary parts of `z` go through independently.
//!
//! `Z` is tabulated on the `n_pad = 2·n_out` grid (for a 64-pixel stamp: 4× padding, like
//! GalSim) as the plain DFT about the integer pixel `(ncol/2, nrow/2)`, its Lanczos FT and the
//! remaining sub-pixel centring phase applied at the exact sheared frequency (GalSim's order);
//! `P` on GalSim's own padded PSF grid (`goodFFTSize(4·max side)`), factors included. Both are
//! read at the sheared frequencies with the Quintic kernel; the `maxk` cut is applied exactly
//! at each sheared frequency, not on the grid.

use super::TargetPsf;
use super::interp_sizes::{galsim_pad_size, interpolated_maxk_pixel, interpolated_stepk};
use super::kgrid::{
    ExtGrid, MappedPlan, eval_mapped, ext_grid, fft_in_place, good_fft_size, matinv, matmul,
    padded_dft, padded_ext_grid, singular_values, wrap_index,
};
use super::lanczos::lanczos15_uval;
use super::target::{KImage, azgauss_sigma, gauss_sigma};
use crate::error::{Error, Result};
use crate::jacobian::Jacobian;
use crate::row::MetacalType;
use num_complex::Complex64 as C64;
use rustfft::FftDirection;
use std::f64::consts::PI;

#[cfg(test)]
#[path = "operator_exact.rs"]
mod exact;

/// GalSim's kvalue_accuracy.
const KVALUE_ACCURACY: f64 = 1e-5;
/// Margin of the tabulated grids (stencil reach plus the k-image overshoot).
const MARGIN: usize = 6;

/// `Jᵀ` as the map world k → pixel frequency `(q_col, q_row)`.
pub(crate) fn jt(j: &Jacobian) -> [[f64; 2]; 2] {
    [[j.dudcol, j.dvdcol], [j.dudrow, j.dvdrow]]
}

/// The PSF side: its tabulated interpolant, maxk and the derived target.
pub(crate) struct PsfModel {
    /// `P(q)` on the PSF's own padded grid (PSF pixel frequencies, size `grid.n`).
    pub grid: ExtGrid,
    /// `Jpᵀ` of the PSF Jacobian.
    pub jt: [[f64; 2]; 2],
    /// Sum of the PSF image.
    pub flux: f64,
    /// maxk of the PSF interpolant (rad/arcsec).
    pub maxk: f64,
    /// Target σ before dilation (arcsec).
    pub sigma_t: f64,
    /// Spacing (rad/arcsec) and even size `N` of the target-derivation k-image.
    #[allow(dead_code)]
    pub kimage: (f64, usize),
}

/// The largest PSF extent (image pixels) the output grid follows. A PSF stamp wider than this
/// (the Roman PSF's diffraction wings out to 257 native pixels, 99.6 % of its flux) adds only
/// faint, fine structure to the PSF's transform at low k, and the grid it would need (768² for
/// 257) costs 2.8× the CPU of the 129-pixel one without moving m: noiseless ring pairs of
/// `romanpsf-0.02` give the same m within 1e-5 either way (`docs/science.md`). Every PSF of the
/// simple presets is smaller, so their grids do not change.
pub(crate) const GRID_PSF_EXTENT_MAX: usize = 129;

/// Grid sizes for a stamp: `n_out = good(f·max(stamp dims, PSF extent, 64))` with
/// `f = out_factor` (2 by default: at least 128, GalSim's minimum_fft_size, which is what GalSim
/// uses for 44–64-pixel stamps), `n_pad = 2·n_out`. The PSF's extent is its stamp measured in
/// *image* pixels ([`psf_extent`]): a 3× oversampled 195² PSF stamp covers 65 image pixels and
/// sizes the grid as a native 65² stamp does, not as a 195-pixel stamp would; an extent beyond
/// [`GRID_PSF_EXTENT_MAX`] counts as that.
pub(crate) fn sizes(
    nrow: usize,
    ncol: usize,
    psf_extent: (usize, usize),
    out_factor: f64,
) -> (usize, usize) {
    let psf = psf_extent.0.max(psf_extent.1).min(GRID_PSF_EXTENT_MAX);
    let m = nrow.max(ncol).max(psf);
    let n_out =
        good_fft_size(((out_factor * m as f64).ceil() as usize).max((64.0 * out_factor) as usize));
    (n_out, 2 * n_out)
}

/// The output PSF stamp's shape: the input PSF stamp's, each side cut (keeping its parity, so
/// the centre stays on the same kind of point) to the fewest PSF pixels that span
/// [`GRID_PSF_EXTENT_MAX`] image pixels. The output PSF is the dilated target, a small round
/// Gaussian; a 99.5 %-flux Roman stamp (515² fine pixels) would otherwise have the five PSF
/// fits run over 265,000 pixels each for nothing. Every stamp within that extent keeps its
/// shape (and its output, bit for bit).
pub(crate) fn output_psf_shape(
    prow: usize,
    pcol: usize,
    pjac: &Jacobian,
    ijac: &Jacobian,
) -> (usize, usize) {
    let (er, ec) = psf_extent(prow, pcol, pjac, ijac);
    let ratio = psf_pixel_ratio(pjac, ijac);
    let cut = |n: usize, extent: usize| {
        if extent <= GRID_PSF_EXTENT_MAX {
            return n;
        }
        let mut m = (GRID_PSF_EXTENT_MAX as f64 / ratio * (1.0 - 1e-9)).ceil() as usize;
        if m % 2 != n % 2 {
            m += 1;
        }
        m.min(n)
    };
    (cut(prow, er), cut(pcol, ec))
}

/// The PSF pixel's linear size over the image pixel's, `√|det Jp| / √|det J|`; 1 when that is
/// not finite and positive, at most 64.
fn psf_pixel_ratio(pjac: &Jacobian, ijac: &Jacobian) -> f64 {
    let det = |j: &Jacobian| (j.dudcol * j.dvdrow - j.dudrow * j.dvdcol).abs();
    let ratio = (det(pjac) / det(ijac)).sqrt();
    // a singular Jacobian is rejected before metacal gets here; never size a grid from it
    if ratio.is_finite() && ratio > 0.0 {
        ratio.min(64.0)
    } else {
        1.0
    }
}

/// The PSF stamp's `prow × pcol` in image pixels: each side times the ratio of the PSF pixel's
/// linear size to the image pixel's (`√|det Jp| / √|det J|`), rounded up (a relative 1e-9 below
/// an integer counts as that integer, so a native PSF stamp keeps its size exactly). A ratio that
/// is not finite and positive counts as 1, and it is capped at 64.
pub(crate) fn psf_extent(
    prow: usize,
    pcol: usize,
    pjac: &Jacobian,
    ijac: &Jacobian,
) -> (usize, usize) {
    let ratio = psf_pixel_ratio(pjac, ijac);
    let side = |n: usize| {
        let x = n as f64 * ratio;
        ((x * (1.0 - 1e-9)).ceil() as usize).max(1)
    };
    (side(prow), side(pcol))
}

/// Tabulates the PSF interpolant, computes its stepk/maxk and derives the target.
#[allow(clippy::too_many_arguments)]
pub(crate) fn build_psf(
    psf_img: &[f64],
    prow: usize,
    pcol: usize,
    pjac: &Jacobian,
    kind: TargetPsf,
    offset_grid: bool,
) -> Result<PsfModel> {
    let flux: f64 = psf_img.iter().sum();
    if flux.is_nan() || flux <= 0.0 {
        return Err(Error::Metacal(format!(
            "PSF image sums to {flux}, must be > 0"
        )));
    }
    let pz: Vec<C64> = psf_img.iter().map(|&v| C64::new(v, 0.0)).collect();
    // The PSF is tabulated on GalSim's own padded grid (pad factor 4), whose DFT also sets maxk.
    let n_p = galsim_pad_size(prow, pcol);
    let dft = padded_dft(&pz, prow, pcol, n_p, false);
    let (pmaj, pmin) = singular_values(jt(pjac));
    let maxk = interpolated_maxk_pixel(&dft, n_p, flux) / pmaj;
    let stepk = interpolated_stepk(psf_img, prow, pcol, pmin);
    let pcent = ((pcol as f64 - 1.0) / 2.0, (prow as f64 - 1.0) / 2.0);
    let e_big = ((0.13 * n_p as f64).ceil() as usize) + MARGIN;
    let own = ext_grid(&dft, n_p, e_big, pcent, |_, _, v| v);

    // Target from the k-image on GalSim's drawKImage grid.
    let dk = stepk / 4.0;
    let half = (4.0 * maxk / stepk).ceil() as i64;
    let nk = (2 * half) as usize;
    let side = nk + 1;
    let mut re = vec![0.0; side * side];
    let hp = 2.0 * PI / n_p as f64;
    // index map: k = dk·(i, j) → q = Jpᵀ k → a = q / hp
    let jp = jt(pjac);
    let a = [
        [jp[0][0] * dk / hp, jp[0][1] * dk / hp],
        [jp[1][0] * dk / hp, jp[1][1] * dk / hp],
    ];
    eval_mapped(
        &own,
        a,
        (-half, half),
        (-half, half),
        |_, _| true,
        |i, j, v| {
            re[((j + half) as usize) * side + (i + half) as usize] = v.re;
        },
    );
    let kim = KImage { re, n: nk, dk };
    let sigma_t = match kind {
        TargetPsf::Gauss => gauss_sigma(&kim, flux, offset_grid)?,
        TargetPsf::AzGauss => azgauss_sigma(&kim, flux, offset_grid)?,
    };

    Ok(PsfModel {
        grid: own,
        jt: jt(pjac),
        flux,
        maxk,
        sigma_t,
        kimage: (dk, nk),
    })
}

/// Everything that depends on the PSF, the stamp geometry and the configuration but not on
/// the stamp's pixels: the target, and for each shear the reconvolution-over-deconvolution
/// factor on the output frequency grid,
/// `H_t(m) = G(k_m)·e^{−i q_m·c} / P(Jᵀ S_t k_m)` (GalSim's deconvolution rule, 0 outside the
/// maxk cut). Built once per distinct PSF (see [`reconvolver`]'s cache) and shared by all objects
/// and all types, so a stamp costs one forward FFT, one Quintic interpolation of its own k-grid
/// per sheared type and one inverse FFT per type.
pub(crate) struct Reconvolver {
    pub n_out: usize,
    /// Size of the stamp's padded grid.
    pub n_pad: usize,
    nrow: usize,
    ncol: usize,
    /// Target σ after dilation (arcsec).
    pub sigma: f64,
    /// Target σ before dilation (arcsec).
    #[allow(dead_code)]
    pub sigma_t: f64,
    /// Sum of the PSF image.
    pub psf_flux: f64,
    /// Interpolation plans (points, weights) of the stamp grid per sheared type (`None` for
    /// noshear, which reads grid points directly).
    plans: [Option<MappedPlan>; 5],
    /// Per planned point (in plan order): `H_t` there times the stamp's interpolant and
    /// residual-phase factor at the sheared frequency (see [`stamp_factor`]).
    slots: [Vec<C64>; 5],
    /// For the unplanned (noshear) type: the grid points read directly, as
    /// (stamp-grid data index, `H_t` × stamp factor, wrapped output index), in output order.
    direct: [Vec<(usize, C64, usize)>; 5],
    /// The integer pixel `(col, row)` the stamp's DFT is taken about (see [`padded_ext_grid`]).
    origin: (usize, usize),
    /// `mirror_of[b] = Some(a)`: type b has no plan of its own and is evaluated with type a's
    /// plan on the row-reflected grid (2m from 2p when the Jacobian is diagonal).
    pub(crate) mirror_of: [Option<usize>; 5],
    /// The output PSF image (the dilated target on the PSF stamp), drawn on first use.
    psf_image: std::cell::OnceCell<crate::image::Image>,
    /// Each type's index-space map `a = maps[t]·m` (read by the exact evaluation of the tests).
    #[cfg_attr(not(test), allow(dead_code))]
    maps: [[[f64; 2]; 2]; 5],
}

/// The factor that turns the stamp grid (the plain DFT about the integer `origin`) into the
/// FT of the stamp's Lanczos-15 interpolant about its true centre `c`, at the padded-grid
/// index-space frequency `a` (`q = 2π a / n_pad`): `L̂(a_col/n)·L̂(a_row/n)·e^{i q·(c − o)}`.
/// Applied at the exact sheared frequency after the Quintic interpolation of the grid, as
/// GalSim's `InterpolatedImage` applies its x-interpolant and offset.
fn stamp_factor(n_pad: usize, delta: (f64, f64), a_col: f64, a_row: f64) -> C64 {
    let n = n_pad as f64;
    let h = 2.0 * PI / n;
    let l = lanczos15_uval(a_col / n) * lanczos15_uval(a_row / n);
    C64::from_polar(l, h * (a_col * delta.0 + a_row * delta.1))
}

/// Cache key: exact bits of everything a [`Reconvolver`] depends on.
struct Key {
    psf: Vec<f64>,
    dims: [usize; 4],
    jacs: [u64; 8],
    params: [u64; 5],
}

impl Key {
    /// Bitwise equality (no allocation): the small fields first, then the PSF pixels.
    fn matches(&self, psf: &[f64], dims: &[usize; 4], jacs: &[u64; 8], params: &[u64; 5]) -> bool {
        self.dims == *dims
            && self.jacs == *jacs
            && self.params == *params
            && self.psf.len() == psf.len()
            && self
                .psf
                .iter()
                .zip(psf)
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

/// Entries of the per-thread cache. Eight hold a two-variant paired campaign (native and
/// oversampled PSF images) over four stamp sizes: with four entries such a campaign rebuilt a
/// reconvolver for most objects and ran 1.9× slower (`realsize-0.02`, 300 objects × 4
/// realisations × 2 variants, one thread: 32 → 16.5 s CPU). An entry holds the PSF tables and
/// plans of one geometry, up to ~30 MB for 3× oversampled PSF images (worker max RSS 297 → 418
/// MB on that run).
const CACHE_SIZE: usize = 8;

thread_local! {
    static CACHE: std::cell::RefCell<Vec<(Key, std::rc::Rc<Reconvolver>)>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The [`Reconvolver`] for a stamp of `nrow × ncol` with Jacobian `ijac` and PSF `(psf, pjac)`,
/// from a small per-thread cache ([`CACHE_SIZE`] entries, most recent first) keyed on the exact PSF pixels,
/// both Jacobians' linear parts, the sizes and the configuration. Simulations with one PSF
/// therefore derive the target and the PSF tables once per thread.
#[allow(clippy::too_many_arguments)]
pub(crate) fn reconvolver(
    nrow: usize,
    ncol: usize,
    ijac: &Jacobian,
    psf: &[f64],
    prow: usize,
    pcol: usize,
    pjac: &Jacobian,
    step: f64,
    kind: TargetPsf,
    out_factor: f64,
    grid_holds_psf: bool,
    offset_grid: bool,
    target_scale: f64,
) -> Result<std::rc::Rc<Reconvolver>> {
    let b = |v: f64| v.to_bits();
    let dims = [nrow, ncol, prow, pcol];
    let jacs = [
        b(ijac.dudcol),
        b(ijac.dudrow),
        b(ijac.dvdcol),
        b(ijac.dvdrow),
        b(pjac.dudcol),
        b(pjac.dudrow),
        b(pjac.dvdcol),
        b(pjac.dvdrow),
    ];
    let params = [
        b(step),
        kind as u64,
        b(out_factor),
        offset_grid as u64 | (grid_holds_psf as u64) << 1,
        b(target_scale),
    ];
    if let Some(r) = CACHE.with(|c| {
        let mut c = c.borrow_mut();
        let pos = c
            .iter()
            .position(|(k, _)| k.matches(psf, &dims, &jacs, &params))?;
        let e = c.remove(pos);
        let r = e.1.clone();
        c.insert(0, e);
        Some(r)
    }) {
        return Ok(r);
    }
    let key = Key {
        psf: psf.to_vec(),
        dims,
        jacs,
        params,
    };
    let extent = if grid_holds_psf {
        psf_extent(prow, pcol, pjac, ijac)
    } else {
        (0, 0)
    };
    let (n_out, n_pad) = sizes(nrow, ncol, extent, out_factor);
    let mut model = build_psf(psf, prow, pcol, pjac, kind, offset_grid)?;
    model.sigma_t *= target_scale;
    let r = std::rc::Rc::new(build_reconvolver(
        &model, nrow, ncol, ijac, n_out, n_pad, step,
    ));
    CACHE.with(|c| {
        let mut c = c.borrow_mut();
        c.insert(0, (key, r.clone()));
        c.truncate(CACHE_SIZE);
    });
    Ok(r)
}

fn build_reconvolver(
    psf: &PsfModel,
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    n_out: usize,
    n_pad: usize,
    step: f64,
) -> Reconvolver {
    let sigma = psf.sigma_t * (1.0 + 2.0 * step.abs());
    let t = jt(jac);
    let ji = matinv(t);
    let h_out = 2.0 * PI / n_out as f64;
    let h_pad = 2.0 * PI / n_pad as f64;
    // The disc |S k| ≤ maxk maps to |q_out| ≤ ‖Jᵀ‖‖S⁻¹‖ maxk.
    let (jmaj, _) = singular_values(t);
    let g = step.abs();
    let smax = ((1.0 + g) / (1.0 - g * g).sqrt()).max(1.0);
    let mext = ((jmaj * smax * psf.maxk / h_out).ceil() as i64) + 2;
    let side = (2 * mext + 1) as usize;
    // Target × centring phase on the output grid.
    let (cc, cr) = ((ncol as f64 - 1.0) / 2.0, (nrow as f64 - 1.0) / 2.0);
    let phase = |mm: i64, c: f64| C64::from_polar(1.0, -h_out * mm as f64 * c);
    let ph_c: Vec<C64> = (-mext..=mext).map(|mm| phase(mm, cc)).collect();
    let ph_r: Vec<C64> = (-mext..=mext).map(|mm| phase(mm, cr)).collect();
    let two_s2 = 0.5 * sigma * sigma;
    let mut w = Vec::with_capacity(side * side);
    for mr in -mext..=mext {
        for mc in -mext..=mext {
            let (qc, qr) = (h_out * mc as f64, h_out * mr as f64);
            let ku = ji[0][0] * qc + ji[0][1] * qr;
            let kv = ji[1][0] * qc + ji[1][1] * qr;
            let gv = psf.flux * (-(ku * ku + kv * kv) * two_s2).exp();
            w.push(ph_c[(mc + mext) as usize] * ph_r[(mr + mext) as usize] * gv);
        }
    }
    // Strictly inside the cut (relative margin 1e-9): frequencies exactly on the maxk circle
    // (e.g. (π/scale, 0) when maxk is capped at Nyquist) are dropped deterministically. For an
    // even PSF stamp centred between pixels P vanishes on the Nyquist lines, so that single
    // mode would be amplified by the 1e5 cap; GalSim keeps or drops it by float rounding.
    let maxk2 = psf.maxk * psf.maxk * (1.0 - 1e-9);
    let thr = KVALUE_ACCURACY * psf.flux;
    let (thr2, cap) = (thr * thr, 1.0 / thr);
    let shears: [(f64, f64); 5] = std::array::from_fn(|i| MetacalType::ALL[i].shear(step));
    let mut maps = [[[0.0; 2]; 2]; 5];
    let h: [Vec<C64>; 5] = std::array::from_fn(|i| {
        let (g1, g2) = shears[i];
        let f = 1.0 / (1.0 - g1 * g1 - g2 * g2).sqrt();
        let s = [[f * (1.0 + g1), f * g2], [f * g2, f * (1.0 - g1)]];
        // q_in = Jᵀ S J⁻ᵀ q_out; index space: a_in = (h_out/h_pad) · M · m.
        let m = matmul(matmul(t, s), ji);
        let r = h_out / h_pad;
        let a = [[r * m[0][0], r * m[0][1]], [r * m[1][0], r * m[1][1]]];
        maps[i] = a;
        // The PSF is read on its own grid: q_psf = Jpᵀ S J⁻ᵀ q_out (one interpolation), and the
        // cut is tested in world units from the PSF-grid index, k = Jp⁻ᵀ (h_psf a_psf).
        let mp = matmul(matmul(psf.jt, s), ji);
        let h_psf = 2.0 * PI / psf.grid.n as f64;
        let rp = h_out / h_psf;
        let ap = [
            [rp * mp[0][0], rp * mp[0][1]],
            [rp * mp[1][0], rp * mp[1][1]],
        ];
        let jpi = matinv(psf.jt);
        let inside = |x: f64, y: f64| inside_cut(jpi, h_psf, maxk2, x, y);
        let mut hv = vec![C64::new(0.0, 0.0); side * side];
        let mut sink = |mc: i64, mr: i64, p: C64| {
            let idx = (mr + mext) as usize * side + (mc + mext) as usize;
            // GalSim's deconvolution rule.
            let pinv = if p.norm_sqr() >= thr2 {
                p.inv()
            } else {
                C64::new(cap, 0.0)
            };
            hv[idx] = w[idx] * pinv;
        };
        // An integer diagonal map (noshear with the PSF on the image's pixel grid) reads grid
        // points directly; Quintic weights there are exactly (0, 0, 1, 0, 0, 0).
        let k = ap[0][0].round();
        if ap[0][1] == 0.0 && ap[1][0] == 0.0 && ap[0][0] == k && ap[1][1] == k && k >= 1.0 {
            let k = k as i64;
            let lim = psf.grid.hi().min(-psf.grid.lo()) - 1;
            for mr in -mext..=mext {
                for mc in -mext..=mext {
                    let (x, y) = (k * mc, k * mr);
                    if x.abs() <= lim && y.abs() <= lim && inside(x as f64, y as f64) {
                        sink(mc, mr, psf.grid.get(x, y));
                    }
                }
            }
        } else {
            eval_mapped(&psf.grid, ap, (-mext, mext), (-mext, mext), inside, sink);
        }
        hv
    });
    let inside = |x: f64, y: f64| inside_cut(ji, h_pad, maxk2, x, y);
    // A type whose map is F·A·F (F = diag(1, −1)) for another type's map A, with a cut that is
    // even in the row frequency (a diagonal Jacobian: 2m against 2p), is evaluated with that
    // type's plan on the row-reflected grid (`MappedPlan::eval_scatter`'s mirror), so the two
    // share one set of weights.
    let even_cut = ji[0][1] == 0.0 && ji[1][0] == 0.0;
    let mirror_of: [Option<usize>; 5] = std::array::from_fn(|b| {
        let sheared = |t: usize| shears[t] != (0.0, 0.0);
        let (mb, ok) = (maps[b], sheared(b) && even_cut);
        (0..b).find(|&a| {
            let ma = maps[a];
            ok && sheared(a)
                && ma[0][1] != 0.0
                && mb[0][0] == ma[0][0]
                && mb[1][1] == ma[1][1]
                && mb[0][1] == -ma[0][1]
                && mb[1][0] == -ma[1][0]
        })
    });
    let plans: [Option<MappedPlan>; 5] = std::array::from_fn(|t| {
        let (g1, g2) = shears[t];
        ((g1 != 0.0 || g2 != 0.0) && mirror_of[t].is_none())
            .then(|| MappedPlan::new(n_pad, MARGIN, maps[t], (-mext, mext), (-mext, mext), inside))
    });
    let nn = n_out as i64;
    // The stamp's DFT is taken about the pixel (ncol/2, nrow/2); the rest of the shift to the
    // true centre (half a pixel for even sizes) and the Lanczos FT enter with H.
    let origin = (ncol / 2, nrow / 2);
    let delta = (cc - origin.0 as f64, cr - origin.1 as f64);
    // a mirrored type's factors follow its source plan's points (m_col, m_row) ↦ (m_col, −m_row)
    let slots: [Vec<C64>; 5] = std::array::from_fn(|t| {
        let (src, flip) = match mirror_of[t] {
            Some(a) => (a, -1),
            None => (t, 1),
        };
        let Some(plan) = &plans[src] else {
            return Vec::new();
        };
        plan.points()
            .map(|(mc, mr)| {
                let mr = flip * mr;
                let hv = h[t][(mr + mext) as usize * side + (mc + mext) as usize];
                let a = maps[t];
                let (ac, ar) = (mc as f64, mr as f64);
                let fz = stamp_factor(
                    n_pad,
                    delta,
                    a[0][0] * ac + a[0][1] * ar,
                    a[1][0] * ac + a[1][1] * ar,
                );
                hv * fz
            })
            .collect()
    });
    // Noshear: the output frequencies are every other tabulated point of the stamp grid.
    let (zoff, zlen) = ((n_pad / 2 + MARGIN) as i64, n_pad + 2 * MARGIN);
    let lim = zoff - 1;
    let rr = (n_pad / n_out) as i64;
    let direct: [Vec<(usize, C64, usize)>; 5] = std::array::from_fn(|t| {
        let mut v = Vec::new();
        if shears[t] == (0.0, 0.0) {
            for mr in -mext..=mext {
                for mc in -mext..=mext {
                    let (x, y) = (rr * mc, rr * mr);
                    if x.abs() <= lim && y.abs() <= lim && inside(x as f64, y as f64) {
                        let gi = ((y + zoff) as usize) * zlen + (x + zoff) as usize;
                        let hv = h[t][(mr + mext) as usize * side + (mc + mext) as usize];
                        let fz = stamp_factor(n_pad, delta, x as f64, y as f64);
                        v.push((gi, hv * fz, wrap_index(mr, nn) * n_out + wrap_index(mc, nn)));
                    }
                }
            }
        }
        v
    });
    Reconvolver {
        maps,
        mirror_of,
        origin,
        psf_image: std::cell::OnceCell::new(),
        plans,
        slots,
        direct,
        n_out,
        n_pad,
        nrow,
        ncol,
        sigma,
        sigma_t: psf.sigma_t,
        psf_flux: psf.flux,
    }
}

#[inline]
fn inside_cut(ji: [[f64; 2]; 2], h_pad: f64, maxk2: f64, x: f64, y: f64) -> bool {
    let (qc, qr) = (h_pad * x, h_pad * y);
    let ku = ji[0][0] * qc + ji[0][1] * qr;
    let kv = ji[1][0] * qc + ji[1][1] * qr;
    ku * ku + kv * kv <= maxk2
}

impl Reconvolver {
    /// The output PSF image, drawn by `draw` the first time (it depends only on what the
    /// reconvolver is keyed on: PSF stamp, its Jacobian, the target), then cloned.
    pub fn psf_image(&self, draw: impl FnOnce() -> crate::image::Image) -> crate::image::Image {
        self.psf_image.get_or_init(draw).clone()
    }

    /// Applies the five metacal operators to the complex stamp `z = image + i·noise`
    /// (row-major `nrow × ncol`) and returns the five real output images in `MetacalType`
    /// order: `Re(out)` plus, with `fixnoise`, `Im(out)` rotated back by −90° (square stamps;
    /// numpy's `rot90(k=3)`: `img[i][j] += Im(out)[nrow−1−j][i]`).
    ///
    /// On x86-64 with AVX (detected at run time) the same code is compiled with 256-bit
    /// vectors: no FMA, no reassociation, so the output is bit-identical on every machine.
    pub fn apply(&self, z: &[C64], fixnoise: bool) -> [Vec<f64>; 5] {
        assert!(
            !fixnoise || self.nrow == self.ncol,
            "fixnoise needs a square stamp"
        );
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX (checked just above).
            return unsafe { self.apply_avx(z, fixnoise) };
        }
        self.apply_generic(z, fixnoise)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn apply_avx(&self, z: &[C64], fixnoise: bool) -> [Vec<f64>; 5] {
        self.apply_generic(z, fixnoise)
    }

    #[inline(always)]
    fn apply_generic(&self, z: &[C64], fixnoise: bool) -> [Vec<f64>; 5] {
        // The large buffers (a 1 MB grid and two 256 kB accumulators for a 64-pixel stamp) are
        // kept per thread: allocating and freeing them per stamp let the allocator return the
        // memory to the system and page-fault it back in every call.
        let mut s = SCRATCH.with(|c| c.take());
        let zero = C64::new(0.0, 0.0);
        let zg = padded_ext_grid(
            z,
            self.nrow,
            self.ncol,
            self.n_pad,
            MARGIN,
            self.origin,
            std::mem::take(&mut s.grid),
        );
        let n = self.n_out;
        // A plain loop rather than `array::from_fn`: the per-type work stays inside this
        // function (and its target features) instead of a closure called through core.
        let mut outs: [Vec<f64>; 5] = Default::default();
        // one accumulator and one transpose buffer for the five types
        let (acc, acc_b, tbuf) = (&mut s.acc, &mut s.acc_b, &mut s.tbuf);
        for t in 0..5 {
            if self.mirror_of[t].is_some() {
                continue; // done with its source type
            }
            acc.clear();
            acc.resize(n * n, zero); // row-major [m_row][m_col], wrapped
            let mirrored = (t + 1..5).find(|&b| self.mirror_of[b] == Some(t));
            if let Some(plan) = &self.plans[t] {
                let mirror = mirrored.map(|b| {
                    acc_b.clear();
                    acc_b.resize(n * n, zero);
                    (&self.slots[b][..], &mut acc_b[..])
                });
                plan.eval_scatter(&zg, &self.slots[t], n, acc, mirror);
            } else {
                for &(gi, hv, i) in &self.direct[t] {
                    acc[i] += zg.data[gi] * hv;
                }
            }
            outs[t] = inverse_to_image(acc, tbuf, n, self.nrow, self.ncol, fixnoise);
            if let Some(b) = mirrored {
                outs[b] = inverse_to_image(acc_b, tbuf, n, self.nrow, self.ncol, fixnoise);
            }
        }
        s.grid = zg.data;
        SCRATCH.with(|c| c.set(s));
        outs
    }
}

/// Per-thread work buffers of [`Reconvolver::apply`].
#[derive(Default)]
struct Scratch {
    grid: Vec<C64>,
    acc: Vec<C64>,
    acc_b: Vec<C64>,
    tbuf: Vec<C64>,
}

thread_local! {
    static SCRATCH: std::cell::Cell<Scratch> = std::cell::Cell::new(Scratch::default());
}

/// `out(r, c) = (1/n²) Σ acc[m] e^{+2πi m·(r, c)/n}` for the first `nrow × ncol` pixels
/// (`acc` is transformed in place; `t` is scratch), returned as the real image `Re(out)`, plus
/// `Im(out)` rotated by −90° with `fixnoise` (`img[i][j] += Im(out)[nrow−1−j][i]`).
#[inline(always)]
fn inverse_to_image(
    acc: &mut [C64],
    t: &mut Vec<C64>,
    n: usize,
    nrow: usize,
    ncol: usize,
    fixnoise: bool,
) -> Vec<f64> {
    // Along columns index (rows of acc are m_row lines): transform each line over m_col.
    fft_in_place(n, FftDirection::Inverse, acc);
    // acc[m_row][c]; gather the needed columns c (four per sweep, so each cache line of acc
    // is read once), then transform over m_row: t[c·n + r] = out(r, c)·n².
    t.clear();
    t.reserve(ncol * n);
    let spare = &mut t.spare_capacity_mut()[..ncol * n];
    for c0 in (0..ncol).step_by(4) {
        let cw = (ncol - c0).min(4);
        for (mr, row) in acc.chunks_exact(n).enumerate() {
            for (q, &v) in row[c0..c0 + cw].iter().enumerate() {
                spare[(c0 + q) * n + mr].write(v);
            }
        }
    }
    assert!(acc.len() >= n * n);
    // SAFETY: the loops above wrote t[c·n + mr] for every c < ncol and mr < n (acc has n full
    // rows, asserted), i.e. all ncol·n elements.
    unsafe { t.set_len(ncol * n) };
    fft_in_place(n, FftDirection::Inverse, t);
    let norm = 1.0 / (n * n) as f64;
    // the output image's buffer, from the thread's pool (the per-object path recycles it)
    let mut img = crate::scratch::take_filled(nrow * ncol, 0.0);
    for (c, col) in t.chunks_exact(n).enumerate() {
        for (r, v) in col[..nrow].iter().enumerate() {
            img[r * ncol + c] = v.re * norm;
        }
    }
    if fixnoise {
        // out(nrow−1−j, i) = t[i·n + nrow−1−j]/n²: row i of the image reads column i of t
        for (i, row) in img.chunks_exact_mut(ncol).enumerate() {
            let col = &t[i * n..i * n + nrow];
            for (j, x) in row.iter_mut().enumerate() {
                *x += col[nrow - 1 - j].im * norm;
            }
        }
    }
    img
}
