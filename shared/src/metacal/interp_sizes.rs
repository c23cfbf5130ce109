//! GalSim's `InterpolatedImage` size parameters, reproduced rule for rule (GalSim 2.8,
//! `galsim/interpolatedimage.py` and `src/SBInterpolatedImage.cpp`, default `GSParams`):
//! the padded FFT size, `stepk` (from the box that encloses `1 − folding_threshold` of the
//! flux) and `maxk` (from the square rings of the padded image's DFT). The metacal target
//! recipes read the PSF k-image on a `stepk/4` grid, so the target σ depends on these numbers
//! exactly; `tests_parity.rs` checks them against the values GalSim printed for the reference
//! cases in `shared/tests/data/galsim/`.

use super::kgrid::good_fft_size;
use num_complex::Complex64 as C64;
use std::f64::consts::PI;

/// GalSim's default `folding_threshold`.
pub const FOLDING_THRESHOLD: f64 = 5e-3;
/// GalSim's default `maxk_threshold`.
pub const MAXK_THRESHOLD: f64 = 1e-3;
/// GalSim's default `pad_factor` of `InterpolatedImage`.
pub const PAD_FACTOR: f64 = 4.0;
/// `xrange` of the Lanczos-15 x-interpolant (pixels).
pub const LANCZOS15_XRANGE: f64 = 15.0;

/// Side of the square zero-padded image GalSim builds for an `nrow × ncol` stamp:
/// `goodFFTSize(ceil(pad_factor · max(nrow, ncol)))`.
pub fn galsim_pad_size(nrow: usize, ncol: usize) -> usize {
    good_fft_size((PAD_FACTOR * nrow.max(ncol) as f64).ceil() as usize)
}

/// The index (zero-offset) of the pixel GalSim takes as the image origin after
/// `setCenter(0, 0)` on an axis of `n` pixels: `n / 2` (integer division), i.e. the centre
/// pixel for odd `n` and the pixel just above the true centre for even `n`.
#[inline]
pub fn galsim_origin(n: usize) -> usize {
    n / 2
}

/// GalSim's `CalculateSizeContainingFlux`: half-size (pixels, to the pixel edge) of the
/// smallest square box about the origin pixel `(nrow/2, ncol/2)` whose pixels sum to at least
/// `target` (at most in magnitude when `target < 0`). The box grows one ring at a time from
/// `d = 1` (a 3×3 box; the lone origin pixel is never tested) up to
/// `dmax = min((ncol−1)/2, (nrow−1)/2)`, and the result is `d + 0.5` (`dmax + 1.5` when no box
/// is enough). Pixels are summed in GalSim's order, so a borderline ring decides the same way.
pub fn size_containing_flux(img: &[f64], nrow: usize, ncol: usize, target: f64) -> f64 {
    let (cr, cc) = (galsim_origin(nrow) as i64, galsim_origin(ncol) as i64);
    let dmax = (((ncol as i64) - 1) / 2).min(((nrow as i64) - 1) / 2);
    let p = if target > 0.0 { 1.0 } else { -1.0 };
    // GalSim's im(x, y): x along columns, y along rows, both relative to the origin pixel.
    let im = |x: i64, y: i64| img[((cr + y) * ncol as i64 + (cc + x)) as usize];
    let mut flux = im(0, 0);
    let mut d = 1i64;
    while d <= dmax {
        for x in -d..d {
            flux += im(x, -d);
            flux += im(d, x);
            flux += im(-x, d);
            flux += im(-d, -x);
        }
        if p * flux >= p * target {
            break;
        }
        d += 1;
    }
    d as f64 + 0.5
}

/// `numpy.sum` of a float64 array (pairwise summation with numpy's 8-way unrolled blocks of
/// 128), so that a total compared against a ring sum rounds as GalSim's does.
pub fn numpy_sum(v: &[f64]) -> f64 {
    fn pairwise(v: &[f64]) -> f64 {
        let n = v.len();
        if n < 8 {
            v.iter().fold(0.0, |a, &b| a + b)
        } else if n <= 128 {
            let mut r = [0.0f64; 8];
            r.copy_from_slice(&v[..8]);
            let mut i = 8;
            while i < n - (n % 8) {
                for (k, rk) in r.iter_mut().enumerate() {
                    *rk += v[i + k];
                }
                i += 8;
            }
            let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
            for &x in &v[i..] {
                res += x;
            }
            res
        } else {
            let mut n2 = n / 2;
            n2 -= n2 % 8;
            pairwise(&v[..n2]) + pairwise(&v[n2..])
        }
    }
    pairwise(v)
}

/// GalSim's `InterpolatedImage.stepk` (rad/arcsec) for a real image with the Lanczos-15
/// x-interpolant: `R` = [`size_containing_flux`] of `(1 − folding_threshold)·Σ image`,
/// `R ← hypot(R, 15)`, `stepk = π/(R·min_scale)` with `min_scale` the smaller singular value
/// of the Jacobian (arcsec/pixel).
pub fn interpolated_stepk(img: &[f64], nrow: usize, ncol: usize, min_scale: f64) -> f64 {
    let total = numpy_sum(img);
    let r = size_containing_flux(img, nrow, ncol, (1.0 - FOLDING_THRESHOLD) * total);
    PI / (r.hypot(LANCZOS15_XRANGE) * min_scale)
}

/// GalSim's `SBInterpolatedImage::calculateMaxK` in pixel units (rad/pixel): scans the square
/// rings `max(|a_col|, |a_row|) = ix`, `ix = 0, 1, …, n/2`, of the raw DFT of the image
/// zero-padded to `n` (no interpolant factor; only `|F|²` is used, so the DFT origin does not
/// matter), remembers the last ring with any `|F|² > (maxk_threshold·flux)²`, and stops once
/// the ring counter, which is set to 0 on a ring above threshold and then incremented after
/// every ring, reaches 5 (four clear rings after the last one above). Returns
/// `(last + 1)·π/(n/2)`. `dft` is column-major (`dft[a_col·n + a_row]`, indices mod `n`), as
/// [`super::kgrid::padded_dft`] returns it. By Hermitian symmetry GalSim scans only the half
/// plane `a_col ≥ 0`; the full ring gives the same answer and is what is scanned here.
pub fn interpolated_maxk_pixel(dft: &[C64], n: usize, flux: f64) -> f64 {
    let thr2 = (MAXK_THRESHOLD * flux).powi(2);
    let no2 = (n / 2) as i64;
    let val = |ac: i64, ar: i64| -> f64 {
        let wc = ac.rem_euclid(n as i64) as usize;
        let wr = ar.rem_euclid(n as i64) as usize;
        dft[wc * n + wr].norm_sqr()
    };
    let mut last = 0i64;
    let mut count = 0;
    for ix in 0..=no2 {
        let mut above = false;
        'ring: for a in -ix..=ix {
            for &(c, r) in &[(a, -ix), (a, ix), (-ix, a), (ix, a)] {
                if val(c, r) > thr2 {
                    above = true;
                    break 'ring;
                }
            }
        }
        if above {
            last = ix;
            count = 0;
        }
        count += 1;
        if count == 5 {
            break;
        }
    }
    (last + 1) as f64 * PI / no2 as f64
}
