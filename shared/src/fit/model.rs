//! The PSF-convolved `gauss` model over a list of observations, with its analytic Jacobian
//! accumulated straight into the normal equations (`metacal-ngmix.md` §4.2–4.5).
//!
//! Parameters `[v, u, g1, g2, T, F_0, …, F_{nband−1}]`: centre (arcsec, relative to each
//! Jacobian's reference pixel), reduced shear, pre-PSF `T` (arcsec²) and one flux per band.
//! Residuals are the prior rows, then `(model − data)·sqrt(w)` for every kept pixel. The model
//! uses the fast exp and is zero where `χ² ≥ 25` (ngmix v2.4.1 hard cut).

use super::fastexp::FastExp;
use super::gmix::{GMix, Gauss2D};
use super::lm::NormalProblem;
use super::prior::{Priors, ba_row, in_flat};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::row::flags;

/// χ² beyond which a Gaussian's contribution is dropped in the fast model.
pub(crate) const CHI2_MAX: f64 = 25.0;

/// Kept pixels of one observation: sky position, value and `sqrt(weight)`.
#[derive(Clone, Debug, Default)]
pub(crate) struct Pixels {
    pub v: Vec<f64>,
    pub u: Vec<f64>,
    pub d: Vec<f64>,
    pub ierr: Vec<f64>,
    /// Pixel area in arcsec².
    pub area: f64,
}

impl Pixels {
    /// Keeps the pixels with weight > 0. Errors with flags: `NONFINITE_INPUT` if a kept pixel
    /// (value or weight) is not finite or the Jacobian is degenerate, `ZERO_WEIGHT` if none is kept.
    pub fn new(image: &Image, weight: &Image, jac: &Jacobian) -> Result<Pixels, u32> {
        if image.shape() != weight.shape() {
            return Err(flags::BAD_INPUT);
        }
        let area = jac.area();
        if !(area > 0.0) || !area.is_finite() {
            return Err(flags::NONFINITE_INPUT);
        }
        let (nr, nc) = image.shape();
        let mut p = Pixels {
            area,
            ..Default::default()
        };
        let (id, wd) = (image.data(), weight.data());
        for r in 0..nr {
            for c in 0..nc {
                let k = r * nc + c;
                let w = wd[k];
                if w.is_nan() || w == f64::INFINITY {
                    return Err(flags::NONFINITE_INPUT);
                }
                if w <= 0.0 {
                    continue;
                }
                if !id[k].is_finite() {
                    return Err(flags::NONFINITE_INPUT);
                }
                let (v, u) = jac.vu(r as f64, c as f64);
                p.v.push(v);
                p.u.push(u);
                p.d.push(id[k]);
                p.ierr.push(w.sqrt());
            }
        }
        if p.d.is_empty() {
            return Err(flags::ZERO_WEIGHT);
        }
        Ok(p)
    }

    pub fn len(&self) -> usize {
        self.d.len()
    }

    pub fn sum(&self) -> f64 {
        self.d.iter().sum()
    }
}

/// One epoch: its pixels, its PSF (unit flux, centroid removed) and its band.
#[derive(Clone, Debug)]
pub(crate) struct Epoch {
    pub pix: Pixels,
    pub psf: Vec<Gauss2D>,
    pub band: usize,
}

impl Epoch {
    /// `psf = None` means no convolution (a delta function).
    pub fn new(pix: Pixels, psf: Option<&GMix>, band: usize) -> Result<Epoch, u32> {
        let psf = match psf {
            None => vec![Gauss2D {
                p: 1.0,
                v: 0.0,
                u: 0.0,
                irr: 0.0,
                irc: 0.0,
                icc: 0.0,
            }],
            Some(g) => {
                let f = g.flux();
                if !(f.is_finite() && f != 0.0) || g.gauss.is_empty() {
                    return Err(flags::PSF_FAILURE);
                }
                let (cv, cu) = g.centroid();
                g.gauss
                    .iter()
                    .map(|c| Gauss2D {
                        p: c.p / f,
                        v: c.v - cv,
                        u: c.u - cu,
                        ..*c
                    })
                    .collect()
            }
        };
        if psf.iter().any(|c| {
            ![c.p, c.v, c.u, c.irr, c.irc, c.icc]
                .iter()
                .all(|x| x.is_finite())
        }) {
            return Err(flags::PSF_FAILURE);
        }
        Ok(Epoch { pix, psf, band })
    }
}

/// One convolved component prepared for the pixel loop.
#[derive(Clone, Copy, Debug, Default)]
struct Comp {
    cv: f64,
    cu: f64,
    /// Σ⁻¹ entries: ivv = icc/det, ivu = −irc/det, iuu = irr/det.
    ivv: f64,
    ivu: f64,
    iuu: f64,
    /// Unit-flux normalisation × pixel area.
    norm: f64,
    /// tr(Σ⁻¹ ∂Σ/∂θ) for θ = g1, g2, T.
    tr: [f64; 3],
}

/// The joint fit problem.
pub(crate) struct GaussModel<'a> {
    pub epochs: Vec<Epoch>,
    pub nband: usize,
    pub priors: Option<&'a Priors>,
    fe: FastExp,
    comps: Vec<Comp>,
}

/// Object covariance and its derivatives for parameters (g1, g2, T): `(Σ, [∂Σ/∂θ])` as
/// `(irr, irc, icc)` triples; `None` if |g| ≥ 1 or non-finite.
fn object_cov(g1: f64, g2: f64, t: f64) -> Option<([f64; 3], [[f64; 3]; 3])> {
    let gsq = g1 * g1 + g2 * g2;
    if !(gsq < 1.0) || !t.is_finite() {
        return None;
    }
    let f = 2.0 / (1.0 + gsq);
    let fp = -2.0 / ((1.0 + gsq) * (1.0 + gsq)); // df/d(g²)
    let (e1, e2) = (g1 * f, g2 * f);
    let de1 = [f + 2.0 * g1 * g1 * fp, 2.0 * g1 * g2 * fp];
    let de2 = [2.0 * g1 * g2 * fp, f + 2.0 * g2 * g2 * fp];
    let h = 0.5 * t;
    let cov = [h * (1.0 - e1), h * e2, h * (1.0 + e1)];
    let mut d = [[0.0; 3]; 3];
    for k in 0..2 {
        d[k] = [-h * de1[k], h * de2[k], h * de1[k]];
    }
    d[2] = [0.5 * (1.0 - e1), 0.5 * e2, 0.5 * (1.0 + e1)];
    Some((cov, d))
}

impl<'a> GaussModel<'a> {
    pub fn new(epochs: Vec<Epoch>, nband: usize, priors: Option<&'a Priors>) -> Self {
        Self {
            epochs,
            nband,
            priors,
            fe: FastExp::new(),
            comps: Vec::new(),
        }
    }

    pub fn npix(&self) -> usize {
        self.epochs.iter().map(|e| e.pix.len()).sum()
    }

    /// Prepares the convolved components of epoch `ie`; false if one is degenerate.
    fn prepare(&mut self, ie: usize, x: &[f64], cov: &[f64; 3], dcov: &[[f64; 3]; 3]) -> bool {
        self.comps.clear();
        let ep = &self.epochs[ie];
        for p in &ep.psf {
            let irr = cov[0] + p.irr;
            let irc = cov[1] + p.irc;
            let icc = cov[2] + p.icc;
            let det = irr * icc - irc * irc;
            if !(det > 1e-200) || !(irr + icc > 0.0) {
                return false;
            }
            let idet = 1.0 / det;
            let mut tr = [0.0; 3];
            for (k, d) in dcov.iter().enumerate() {
                tr[k] = (icc * d[0] - 2.0 * irc * d[1] + irr * d[2]) * idet;
            }
            self.comps.push(Comp {
                cv: x[0] + p.v,
                cu: x[1] + p.u,
                ivv: icc * idet,
                ivu: -irc * idet,
                iuu: irr * idet,
                norm: p.p * ep.pix.area / (2.0 * std::f64::consts::PI * det.sqrt()),
                tr,
            });
        }
        true
    }

    /// Unit-flux model value of pixel (v, u) of the prepared epoch (fast exp, truncated).
    #[inline(always)]
    fn model1(&self, v: f64, u: f64) -> f64 {
        let mut m = 0.0;
        for c in &self.comps {
            let (dv, du) = (v - c.cv, u - c.cu);
            let chi2 = dv * (c.ivv * dv + c.ivu * du) + du * (c.ivu * dv + c.iuu * du);
            if chi2 < CHI2_MAX {
                m += c.norm * self.fe.exp_neg(0.5 * chi2);
            }
        }
        m
    }

    /// Prior rows' χ² (added into `a`, `b` when given); `None` if a flat prior is violated.
    fn priors_eval(&self, x: &[f64], ab: Option<(&mut [f64], &mut [f64])>) -> Option<f64> {
        let Some(p) = self.priors else {
            return Some(0.0);
        };
        let n = x.len();
        if !in_flat(x[4], p.t_range) {
            return None;
        }
        if !x[5..].iter().all(|&f| in_flat(f, p.flux_range)) {
            return None;
        }
        let s = p.cen_sigma;
        let (rv, ru) = (x[0] / s, x[1] / s);
        let (r, d1, d2) = ba_row(x[2], x[3], p.g_sigma)?;
        if let Some((a, b)) = ab {
            a[0] += 1.0 / (s * s);
            a[n + 1] += 1.0 / (s * s);
            b[0] += rv / s;
            b[1] += ru / s;
            a[2 * n + 2] += d1 * d1;
            a[2 * n + 3] += d1 * d2;
            a[3 * n + 2] += d1 * d2;
            a[3 * n + 3] += d2 * d2;
            b[2] += r * d1;
            b[3] += r * d2;
        }
        Some(rv * rv + ru * ru + r * r)
    }

    /// Pixel sums at `x`: `(Σ pixel r², Σ d m w, Σ m² w)`, with m the fast convolved model.
    pub fn pixel_sums(&mut self, x: &[f64]) -> Option<(f64, f64, f64)> {
        let (cov, dcov) = object_cov(x[2], x[3], x[4])?;
        let (mut chi2, mut dmw, mut mmw) = (0.0, 0.0, 0.0);
        for ie in 0..self.epochs.len() {
            if !self.prepare(ie, x, &cov, &dcov) {
                return None;
            }
            let ep = &self.epochs[ie];
            let flux = x[5 + ep.band];
            let pix = &ep.pix;
            for i in 0..pix.len() {
                let m = flux * self.model1(pix.v[i], pix.u[i]);
                let w = pix.ierr[i] * pix.ierr[i];
                let r = (m - pix.d[i]) * pix.ierr[i];
                chi2 += r * r;
                dmw += pix.d[i] * m * w;
                mmw += m * m * w;
            }
        }
        Some((chi2, dmw, mmw))
    }
}

impl NormalProblem for GaussModel<'_> {
    fn npar(&self) -> usize {
        5 + self.nband
    }

    fn eval(&mut self, x: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64> {
        let n = x.len();
        a.fill(0.0);
        b.fill(0.0);
        if !x.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (cov, dcov) = object_cov(x[2], x[3], x[4])?;
        let mut chi2 = self.priors_eval(x, Some((&mut *a, &mut *b)))?;
        for ie in 0..self.epochs.len() {
            if !self.prepare(ie, x, &cov, &dcov) {
                return None;
            }
            let ep = &self.epochs[ie];
            let flux = x[5 + ep.band];
            let pix = &ep.pix;
            let dc = &dcov;
            // local normal equations over columns [v, u, g1, g2, T, F_band]
            let mut la = [0.0f64; 21];
            let mut lb = [0.0f64; 6];
            for i in 0..pix.len() {
                let (v, u) = (pix.v[i], pix.u[i]);
                let mut jr = [0.0f64; 6];
                for c in &self.comps {
                    let (dv, du) = (v - c.cv, u - c.cu);
                    let av = c.ivv * dv + c.ivu * du;
                    let au = c.ivu * dv + c.iuu * du;
                    let chi2p = dv * av + du * au;
                    if chi2p < CHI2_MAX {
                        let val = c.norm * self.fe.exp_neg(0.5 * chi2p);
                        let (avv, avu, auu) = (av * av, 2.0 * av * au, au * au);
                        jr[0] += val * av;
                        jr[1] += val * au;
                        for k in 0..3 {
                            let q = avv * dc[k][0] + avu * dc[k][1] + auu * dc[k][2];
                            jr[2 + k] += 0.5 * val * (q - c.tr[k]);
                        }
                        jr[5] += val;
                    }
                }
                let ierr = pix.ierr[i];
                let r = (flux * jr[5] - pix.d[i]) * ierr;
                chi2 += r * r;
                if jr[5] == 0.0 {
                    continue;
                }
                let fi = flux * ierr;
                for item in jr.iter_mut().take(5) {
                    *item *= fi;
                }
                jr[5] *= ierr;
                let mut k = 0;
                for p in 0..6 {
                    lb[p] += jr[p] * r;
                    for q in p..6 {
                        la[k] += jr[p] * jr[q];
                        k += 1;
                    }
                }
            }
            let idx = [0, 1, 2, 3, 4, 5 + ep.band];
            let mut k = 0;
            for p in 0..6 {
                b[idx[p]] += lb[p];
                for q in p..6 {
                    a[idx[p] * n + idx[q]] += la[k];
                    if p != q {
                        a[idx[q] * n + idx[p]] += la[k];
                    }
                    k += 1;
                }
            }
        }
        if chi2.is_finite() { Some(chi2) } else { None }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic Jᵀr equals ½∇χ² by central differences (noisy data, 1-Gaussian PSF, prior).
    #[test]
    fn analytic_gradient_matches_numeric() {
        let jac = Jacobian::new(12.0, 12.5, 0.2, 0.02, -0.01, 0.21);
        let psf = GMix::gauss(0.01, -0.02, 0.03, -0.02, 0.12, 1.0).unwrap();
        let truth = GMix::gauss(0.03, -0.05, 0.15, -0.1, 0.3, 100.0)
            .unwrap()
            .convolve(&psf);
        let mut im = truth.render(25, 26, &jac);
        let mut rng = crate::SfRng::from_seed(5);
        im.data_mut()
            .iter_mut()
            .for_each(|x| *x += 0.5 * rng.normal());
        let w = Image::filled(25, 26, 4.0);
        let pix = Pixels::new(&im, &w, &jac).unwrap();
        let priors = Priors::default();
        let ep = Epoch::new(pix, Some(&psf), 0).unwrap();
        let mut m = GaussModel::new(vec![ep], 1, Some(&priors));
        let x = [0.01, -0.03, 0.1, -0.05, 0.35, 90.0];
        let mut a = vec![0.0; 36];
        let mut b = vec![0.0; 6];
        m.eval(&x, &mut a, &mut b).unwrap();
        let (mut a2, mut b2) = (a.clone(), b.clone());
        for p in 0..6 {
            let h = 1e-5 * x[p].abs().max(0.1);
            let mut xp = x;
            xp[p] += h;
            let cp = m.eval(&xp, &mut a2, &mut b2).unwrap();
            xp[p] -= 2.0 * h;
            let cm = m.eval(&xp, &mut a2, &mut b2).unwrap();
            let num = 0.25 * (cp - cm) / h;
            assert!(
                (num - b[p]).abs() < 1e-4 * (1.0 + b[p].abs()),
                "par {p}: {num} vs {}",
                b[p]
            );
        }
    }
}
