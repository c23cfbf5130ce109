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
//! `D` is tabulated once on the `n_pad = 2·n_out` grid (for a 64-pixel stamp: 4× padding,
//! like GalSim) and read at the sheared frequencies with the Quintic kernel; the `maxk` cut is
//! applied exactly at each sheared frequency, not on the grid.

use super::kgrid::{
    ExtGrid, Pair, eval_mapped, ext_grid, good_fft_size, interpolated_maxk, interpolated_stepk, matinv, matmul,
    padded_dft, singular_values, with_fft,
};
use super::target::{KImage, azgauss_sigma, gauss_sigma};
use super::TargetPsf;
use crate::error::{Error, Result};
use crate::jacobian::Jacobian;
use num_complex::Complex64 as C64;
use rustfft::FftDirection;
use std::f64::consts::PI;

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
    /// `P(q)` on the image's padded grid (image pixel frequencies).
    pub grid: ExtGrid,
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

/// Grid sizes for a stamp: `n_out = good(f·max(stamp and PSF dims, 64))` with `f = out_factor`
/// (2 by default: at least 128, GalSim's minimum_fft_size, which is what GalSim uses for
/// 44–64-pixel stamps), `n_pad = 2·n_out`.
pub(crate) fn sizes(nrow: usize, ncol: usize, psf_dims: (usize, usize), out_factor: f64) -> (usize, usize) {
    let m = nrow.max(ncol).max(psf_dims.0).max(psf_dims.1);
    let n_out = good_fft_size(((out_factor * m as f64).ceil() as usize).max((64.0 * out_factor) as usize));
    (n_out, 2 * n_out)
}

/// Tabulates the PSF interpolant, computes its stepk/maxk and derives the target.
pub(crate) fn build_psf(
    psf_img: &[f64],
    prow: usize,
    pcol: usize,
    pjac: &Jacobian,
    ijac: &Jacobian,
    n_pad: usize,
    kind: TargetPsf,
    offset_grid: bool,
) -> Result<PsfModel> {
    let flux: f64 = psf_img.iter().sum();
    if !(flux > 0.0) {
        return Err(Error::Metacal(format!("PSF image sums to {flux}, must be > 0")));
    }
    let pz: Vec<C64> = psf_img.iter().map(|&v| C64::new(v, 0.0)).collect();
    // Pad the PSF at least 4× its own size for its own tabulation.
    let n_p = good_fft_size(4 * prow.max(pcol)).max(n_pad);
    let dft = padded_dft(&pz, prow, pcol, n_p, false);
    let (pmaj, pmin) = singular_values(jt(pjac));
    let maxk = interpolated_maxk(&dft, n_p, flux, pmaj);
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
    let a = [[jp[0][0] * dk / hp, jp[0][1] * dk / hp], [jp[1][0] * dk / hp, jp[1][1] * dk / hp]];
    eval_mapped(&own, a, (-half, half), (-half, half), |_, _| true, |i, j, v| {
        re[((j + half) as usize) * side + (i + half) as usize] = v.re;
    });
    let kim = KImage { re, n: nk, dk };
    let sigma_t = match kind {
        TargetPsf::Gauss => gauss_sigma(&kim, flux, offset_grid)?,
        TargetPsf::AzGauss => azgauss_sigma(&kim, flux, offset_grid)?,
    };

    // P on the image's padded grid.
    let same = n_p == n_pad && {
        let (x, y) = (jt(pjac), jt(ijac));
        (0..2).all(|r| (0..2).all(|c| (x[r][c] - y[r][c]).abs() <= 1e-12 * (x[r][c].abs() + y[r][c].abs() + 1e-300)))
    };
    let grid = if same {
        let mut g = own;
        // Re-use with the smaller margin the image grid has.
        let e = MARGIN;
        let len = n_pad + 2 * e;
        let mut data = Vec::with_capacity(len * len);
        let shift = g.e - e;
        for ic in 0..len {
            let src = (ic + shift) * g.len + shift;
            data.extend_from_slice(&g.data[src..src + len]);
        }
        g.data = data;
        g.e = e;
        g.len = len;
        g
    } else {
        // q_psf = Jpᵀ J⁻ᵀ q_img; indices a_psf = (h_img/hp) · that map · a_img.
        let m = matmul(jt(pjac), matinv(jt(ijac)));
        let r = (2.0 * PI / n_pad as f64) / hp;
        let am = [[m[0][0] * r, m[0][1] * r], [m[1][0] * r, m[1][1] * r]];
        let e = MARGIN;
        let len = n_pad + 2 * e;
        let off = (n_pad / 2 + e) as i64;
        let mut data = vec![C64::new(0.0, 0.0); len * len];
        eval_mapped(&own, am, (-off, off - 1), (-off, off - 1), |_, _| true, |c, rr, v| {
            data[((c + off) as usize) * len + (rr + off) as usize] = v;
        });
        ExtGrid { n: n_pad, e, len, data }
    };
    Ok(PsfModel { grid, flux, maxk, sigma_t, kimage: (dk, nk) })
}

/// The tabulated k-grids of one complex stamp and of its PSF, ready to be sheared.
pub(crate) struct Deconvolved {
    d: ExtGrid<Pair>,
    nrow: usize,
    ncol: usize,
    n_out: usize,
    jt: [[f64; 2]; 2],
    jt_inv: [[f64; 2]; 2],
    maxk: f64,
    psf_flux: f64,
}

/// Tabulates `Z` (the complex stamp's interpolant) next to `P` on the shared padded grid. Both
/// are read with the same Quintic weights at each sheared frequency and divided there, as
/// GalSim does (`Z/P` itself is singular where `P` vanishes, e.g. on the Nyquist lines of an
/// even-sized PSF stamp centred between pixels, so it must not be interpolated).
pub(crate) fn deconvolve(
    z: &[C64],
    nrow: usize,
    ncol: usize,
    jac: &Jacobian,
    psf: &PsfModel,
    n_out: usize,
) -> Deconvolved {
    let n_pad = psf.grid.n;
    let dft = padded_dft(z, nrow, ncol, n_pad, false);
    let cent = ((ncol as f64 - 1.0) / 2.0, (nrow as f64 - 1.0) / 2.0);
    let pg = &psf.grid;
    let zg = ext_grid(&dft, n_pad, pg.e, cent, |_, _, v| v);
    let d = ExtGrid {
        n: zg.n,
        e: zg.e,
        len: zg.len,
        data: zg.data.iter().zip(&pg.data).map(|(&z, &p)| Pair { z, p }).collect(),
    };
    let t = jt(jac);
    Deconvolved { d, nrow, ncol, n_out, jt: t, jt_inv: matinv(t), maxk: psf.maxk, psf_flux: psf.flux }
}

impl Deconvolved {
    /// The stamp for world shear `(g1, g2)` reconvolved with the round Gaussian of σ `sigma`
    /// (arcsec), point-sampled on the input grid. Returns a complex row-major stamp.
    pub fn draw(&self, g1: f64, g2: f64, sigma: f64) -> Result<Vec<C64>> {
        let gsq = g1 * g1 + g2 * g2;
        if gsq >= 1.0 {
            return Err(Error::Metacal(format!("shear |g| = {} ≥ 1", gsq.sqrt())));
        }
        let f = 1.0 / (1.0 - gsq).sqrt();
        let s = [[f * (1.0 + g1), f * g2], [f * g2, f * (1.0 - g1)]];
        // q_in = Jᵀ S J⁻ᵀ q_out; index space: a_in = (h_out/h_pad) · M · m = 2 M m.
        let m = matmul(matmul(self.jt, s), self.jt_inv);
        let a = [[2.0 * m[0][0], 2.0 * m[0][1]], [2.0 * m[1][0], 2.0 * m[1][1]]];
        let n = self.n_out;
        let h_pad = 2.0 * PI / self.d.n as f64;
        let h_out = 2.0 * PI / n as f64;
        // world k of an input index: k = J⁻ᵀ (h_pad a)
        let ji = self.jt_inv;
        // Strictly inside the cut (relative margin 1e-9): frequencies exactly on the maxk circle
        // (e.g. (π/scale, 0) when maxk is capped at Nyquist) are dropped deterministically. For an
        // even PSF stamp centred between pixels P vanishes on the Nyquist lines, so that single
        // mode would be amplified by the 1e5 cap; GalSim keeps or drops it by float rounding.
        let maxk2 = self.maxk * self.maxk * (1.0 - 1e-9);
        let inside = |x: f64, y: f64| {
            let (qc, qr) = (h_pad * x, h_pad * y);
            let ku = ji[0][0] * qc + ji[0][1] * qr;
            let kv = ji[1][0] * qc + ji[1][1] * qr;
            ku * ku + kv * kv <= maxk2
        };
        // Output index range: the disc |S k| ≤ maxk maps to |q_out| ≤ ‖Jᵀ‖‖S⁻¹‖ maxk.
        let (jmaj, _) = singular_values(self.jt);
        let smax = ((1.0 + gsq.sqrt()) / (1.0 - gsq).sqrt()).max(1.0);
        let mext = ((jmaj * smax * self.maxk / h_out).ceil() as i64) + 2;
        let cc = (self.ncol as f64 - 1.0) / 2.0;
        let cr = (self.nrow as f64 - 1.0) / 2.0;
        let phase = |mm: i64, c: f64| C64::from_polar(1.0, -h_out * mm as f64 * c);
        let ph_c: Vec<C64> = (-mext..=mext).map(|mm| phase(mm, cc)).collect();
        let ph_r: Vec<C64> = (-mext..=mext).map(|mm| phase(mm, cr)).collect();
        let two_s2 = 0.5 * sigma * sigma;
        let thr = KVALUE_ACCURACY * self.psf_flux;
        let cap = 1.0 / thr;
        let gflux = self.psf_flux;
        let mut acc = vec![C64::new(0.0, 0.0); n * n]; // row-major [m_row][m_col], wrapped
        eval_mapped(&self.d, a, (-mext, mext), (-mext, mext), inside, |mc, mr, zp: Pair| {
            // GalSim's deconvolution rule.
            let v = if zp.p.norm() >= thr { zp.z / zp.p } else { zp.z * cap };
            let (qc, qr) = (h_out * mc as f64, h_out * mr as f64);
            let ku = ji[0][0] * qc + ji[0][1] * qr;
            let kv = ji[1][0] * qc + ji[1][1] * qr;
            let g = gflux * (-(ku * ku + kv * kv) * two_s2).exp();
            let ph = ph_c[(mc + mext) as usize] * ph_r[(mr + mext) as usize];
            let ic = mc.rem_euclid(n as i64) as usize;
            let ir = mr.rem_euclid(n as i64) as usize;
            acc[ir * n + ic] += v * (g * ph);
        });
        Ok(inverse_to_stamp(acc, n, self.nrow, self.ncol))
    }
}

/// `out(r, c) = (1/n²) Σ acc[m] e^{+2πi m·(r, c)/n}` for the first `nrow × ncol` pixels.
fn inverse_to_stamp(mut acc: Vec<C64>, n: usize, nrow: usize, ncol: usize) -> Vec<C64> {
    // Along columns index (rows of acc are m_row lines): transform each line over m_col.
    with_fft(n, FftDirection::Inverse, |f| f.process(&mut acc));
    // acc[m_row][c]; now transform over m_row for the needed c.
    let mut t = vec![C64::new(0.0, 0.0); ncol * n];
    for mr in 0..n {
        for c in 0..ncol {
            t[c * n + mr] = acc[mr * n + c];
        }
    }
    with_fft(n, FftDirection::Inverse, |f| f.process(&mut t));
    let norm = 1.0 / (n * n) as f64;
    let mut out = vec![C64::new(0.0, 0.0); nrow * ncol];
    for r in 0..nrow {
        for c in 0..ncol {
            out[r * ncol + c] = t[c * n + r] * norm;
        }
    }
    out
}
