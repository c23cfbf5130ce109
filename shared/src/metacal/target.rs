//! The round Gaussian reconvolution targets of ngmix: `'gauss'` (pixelwise k threshold) and
//! `'azgauss'` (annular-profile threshold), `metacal-ngmix.md` §1.4.
//!
//! Both read `Re K` of the Lanczos-interpolated, pixel-convolved PSF image on GalSim's
//! `drawKImage(scale = stepk/4)` grid: an odd `(N+1)×(N+1)` image with `N = 2·ceil(4·maxk/stepk)`,
//! true frequency `k = (i, j)·dk` for `i, j ∈ [−N/2, N/2]`. ngmix builds its |k| grid with
//! `meshgrid(arange(-nk/2, nk/2))`, which on an odd grid offsets every value by `−dk/2`; we
//! reproduce that offset (set `offset_grid = false` to get the unbiased grid, used in tests).

use crate::error::{Error, Result};

/// `'gauss'` thresholds (ngmix `metacal.py`).
pub const GAUSS_SMALL_KVAL: f64 = 1.0e-2;
/// `'gauss'`: value of the target at the threshold frequency.
pub const GAUSS_SMALLER_KVAL: f64 = 3.0e-3;
/// `'azgauss'` thresholds (ngmix `azgauss_target_psf.py`).
pub const AZ_SMALL_KVAL: f64 = 3.0e-2;
/// `'azgauss'`: value of the target at the crossing frequency.
pub const AZ_SMALLER_KVAL: f64 = 9.0e-3;

/// The sampled `Re K` of the PSF interpolant.
pub(crate) struct KImage {
    /// Row-major `(n+1)×(n+1)` real parts, row = k_v index, col = k_u index, index `i + n/2`.
    pub re: Vec<f64>,
    /// Even `N`.
    pub n: usize,
    /// Spacing (rad/arcsec).
    pub dk: f64,
}

impl KImage {
    #[inline]
    fn side(&self) -> usize {
        self.n + 1
    }

    /// Grid coordinate along one axis as ngmix builds it.
    #[inline]
    fn coord(&self, idx: usize, offset_grid: bool) -> f64 {
        let c = idx as f64 - (self.n / 2) as f64;
        if offset_grid { c - 0.5 } else { c }
    }
}

/// `σ_t` (arcsec) of the `'gauss'` target before the metacal dilation:
/// `k²_max = min |k|²` over pixels with `Re K < 1e-2·flux`, `σ² = −2 ln(3e-3)/k²_max`.
pub(crate) fn gauss_sigma(k: &KImage, flux: f64, offset_grid: bool) -> Result<f64> {
    let side = k.side();
    let thr = GAUSS_SMALL_KVAL * flux;
    let mut ksq_min = f64::INFINITY;
    for r in 0..side {
        let y = k.coord(r, offset_grid);
        for c in 0..side {
            if k.re[r * side + c] < thr {
                let x = k.coord(c, offset_grid);
                ksq_min = ksq_min.min(x * x + y * y);
            }
        }
    }
    let ksq = ksq_min * k.dk * k.dk;
    if !ksq.is_finite() || ksq <= 0.0 {
        return Err(Error::Metacal(
            "gauss target: the PSF k-image never drops below 1e-2 of its flux (PSF too small or image too noisy)"
                .into(),
        ));
    }
    Ok((-2.0 * GAUSS_SMALLER_KVAL.ln() / ksq).sqrt())
}

/// `σ_t` (arcsec) of the `'azgauss'` target before the metacal dilation: average `Re K` in
/// annuli `rint(|k|/dk)`, find the first annulus below `3e-2·flux`, interpolate the crossing
/// (linearly in log when both neighbours are positive, else linearly) and set
/// `σ² = −2 ln(9e-3)/k²_cross`.
pub(crate) fn azgauss_sigma(k: &KImage, flux: f64, offset_grid: bool) -> Result<f64> {
    let side = k.side();
    let nbin = side + 2;
    let mut sum = vec![0.0; nbin];
    let mut cnt = vec![0usize; nbin];
    for r in 0..side {
        let y = k.coord(r, offset_grid);
        for c in 0..side {
            let x = k.coord(c, offset_grid);
            let b = (x * x + y * y).sqrt().round_ties_even() as usize;
            if b < nbin {
                sum[b] += k.re[r * side + c];
                cnt[b] += 1;
            }
        }
    }
    let prof: Vec<f64> = sum
        .iter()
        .zip(&cnt)
        .map(|(s, &n)| if n > 0 { s / n as f64 } else { f64::INFINITY })
        .collect();
    let thr = AZ_SMALL_KVAL * flux;
    let Some(i) = prof.iter().position(|&p| p < thr) else {
        return Err(Error::Metacal(
            "azgauss target: the PSF annular k-profile never drops below 3e-2 of its flux".into(),
        ));
    };
    if i == 0 {
        return Err(Error::Metacal("azgauss target: crossing at k = 0".into()));
    }
    let (p0, p1) = (prof[i - 1], prof[i]);
    let frac = if !p0.is_finite() {
        1.0
    } else if p0 > 0.0 && p1 > 0.0 {
        (thr.ln() - p0.ln()) / (p1.ln() - p0.ln())
    } else {
        (thr - p0) / (p1 - p0)
    };
    let kc = ((i - 1) as f64 + frac) * k.dk;
    if kc.is_nan() || kc <= 0.0 {
        return Err(Error::Metacal(
            "azgauss target: non-positive crossing frequency".into(),
        ));
    }
    Ok((-2.0 * AZ_SMALLER_KVAL.ln() / (kc * kc)).sqrt())
}
