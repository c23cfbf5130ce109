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

/// Kept pixels of one observation (row-major order): sky position, value and `sqrt(weight)`,
/// with a row index so loops can be restricted to the box where a model is nonzero.
#[derive(Clone, Debug, Default)]
pub(crate) struct Pixels {
    pub v: Vec<f64>,
    pub u: Vec<f64>,
    pub d: Vec<f64>,
    pub ierr: Vec<f64>,
    /// Column of each kept pixel.
    pub col: Vec<u32>,
    /// `row_start[r]..row_start[r + 1]` are the kept pixels of image row r.
    pub row_start: Vec<usize>,
    pub nrow: usize,
    pub ncol: usize,
    /// Pixel area in arcsec².
    pub area: f64,
    /// `Σ (d·sqrt(w))²`: the χ² of a zero model.
    pub dsq: f64,
    /// Inverse Jacobian `[[drow/dv, drow/du], [dcol/dv, dcol/du]]` and the reference pixel.
    jinv: [[f64; 2]; 2],
    row0: f64,
    col0: f64,
}

/// A half-open pixel box `rows r0..r1, cols c0..c1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PixBox {
    pub r0: usize,
    pub r1: usize,
    pub c0: usize,
    pub c1: usize,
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
        let idet = 1.0 / jac.det();
        let jinv = [
            [jac.dudcol * idet, -jac.dvdcol * idet],
            [-jac.dudrow * idet, jac.dvdrow * idet],
        ];
        let mut p = Pixels {
            area,
            nrow: nr,
            ncol: nc,
            jinv,
            row0: jac.row0,
            col0: jac.col0,
            ..Default::default()
        };
        p.row_start.reserve(nr + 1);
        for vec in [&mut p.v, &mut p.u, &mut p.d, &mut p.ierr] {
            vec.reserve(nr * nc);
        }
        p.col.reserve(nr * nc);
        let (id, wd) = (image.data(), weight.data());
        for r in 0..nr {
            p.row_start.push(p.d.len());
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
                p.col.push(c as u32);
                p.dsq += id[k] * id[k] * w;
            }
        }
        p.row_start.push(p.d.len());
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

    /// The pixel box containing `χ² < chi2max` of every Gaussian `(v, u, irr, irc, icc)` (sky
    /// units), with one pixel of margin, clipped to the image.
    pub fn box_of(
        &self,
        gs: impl Iterator<Item = (f64, f64, f64, f64, f64)>,
        chi2max: f64,
    ) -> PixBox {
        let (mut rlo, mut rhi, mut clo, mut chi) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        let k = chi2max.sqrt();
        let j = &self.jinv;
        for (v, u, irr, irc, icc) in gs {
            let rc = self.row0 + j[0][0] * v + j[0][1] * u;
            let cc = self.col0 + j[1][0] * v + j[1][1] * u;
            // pixel-space variances: (J⁻¹ Σ J⁻ᵀ) diagonal
            let crr =
                j[0][0] * j[0][0] * irr + 2.0 * j[0][0] * j[0][1] * irc + j[0][1] * j[0][1] * icc;
            let ccc =
                j[1][0] * j[1][0] * irr + 2.0 * j[1][0] * j[1][1] * irc + j[1][1] * j[1][1] * icc;
            let (er, ec) = (k * crr.max(0.0).sqrt() + 1.0, k * ccc.max(0.0).sqrt() + 1.0);
            rlo = rlo.min(rc - er);
            rhi = rhi.max(rc + er);
            clo = clo.min(cc - ec);
            chi = chi.max(cc + ec);
        }
        let clip = |x: f64, n: usize| -> usize {
            if !(x > 0.0) {
                0
            } else if x >= n as f64 {
                n
            } else {
                x as usize
            }
        };
        let (r0, c0) = (clip(rlo.floor(), self.nrow), clip(clo.floor(), self.ncol));
        let (r1, c1) = (
            clip(rhi.ceil() + 1.0, self.nrow),
            clip(chi.ceil() + 1.0, self.ncol),
        );
        PixBox {
            r0,
            r1: r1.max(r0),
            c0,
            c1: c1.max(c0),
        }
    }

    /// Calls `f(i)` for every kept pixel index inside `b`, in row-major order.
    #[inline(always)]
    pub fn for_each_in(&self, b: PixBox, mut f: impl FnMut(usize)) {
        for r in b.r0..b.r1 {
            let (s, e) = (self.row_start[r], self.row_start[r + 1]);
            if e - s == self.ncol {
                for i in s + b.c0..s + b.c1 {
                    f(i);
                }
            } else {
                for i in s..e {
                    let c = self.col[i] as usize;
                    if c >= b.c0 && c < b.c1 {
                        f(i);
                    }
                }
            }
        }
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
    pbox: PixBox,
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
            pbox: PixBox {
                r0: 0,
                r1: 0,
                c0: 0,
                c1: 0,
            },
        }
    }

    pub fn npix(&self) -> usize {
        self.epochs.iter().map(|e| e.pix.len()).sum()
    }

    /// Prepares the convolved components of epoch `ie` and the pixel box where they are
    /// nonzero; false if one is degenerate.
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
        self.pbox = ep.pix.box_of(
            ep.psf.iter().map(|p| {
                (
                    x[0] + p.v,
                    x[1] + p.u,
                    cov[0] + p.irr,
                    cov[1] + p.irc,
                    cov[2] + p.icc,
                )
            }),
            CHI2_MAX,
        );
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
            // outside the box the model is 0 and the residual is −d·sqrt(w)
            chi2 += pix.dsq;
            pix.for_each_in(self.pbox, |i| {
                let m = flux * self.model1(pix.v[i], pix.u[i]);
                let w = pix.ierr[i] * pix.ierr[i];
                let r = (m - pix.d[i]) * pix.ierr[i];
                let r0 = pix.d[i] * pix.ierr[i];
                chi2 += r * r - r0 * r0;
                dmw += pix.d[i] * m * w;
                mmw += m * m * w;
            });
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
            // outside the box the model is 0 and the residual is −d·sqrt(w)
            chi2 += pix.dsq;
            let comps = &self.comps;
            let fe = self.fe;
            pix.for_each_in(self.pbox, |i| {
                let (v, u) = (pix.v[i], pix.u[i]);
                let mut jr = [0.0f64; 6];
                for c in comps {
                    let (dv, du) = (v - c.cv, u - c.cu);
                    let av = c.ivv * dv + c.ivu * du;
                    let au = c.ivu * dv + c.iuu * du;
                    let chi2p = dv * av + du * au;
                    if chi2p < CHI2_MAX {
                        let val = c.norm * fe.exp_neg(0.5 * chi2p);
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
                let r0 = pix.d[i] * ierr;
                chi2 += r * r - r0 * r0;
                if jr[5] == 0.0 {
                    return;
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
            });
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

    /// The analytic Jᵀr equals ½∇χ² by central differences (noisy data, 2-Gaussian PSF, prior).
    #[test]
    fn analytic_gradient_matches_numeric() {
        let jac = Jacobian::new(12.0, 12.5, 0.2, 0.02, -0.01, 0.21);
        let mut psf = GMix::gauss(0.01, -0.02, 0.03, -0.02, 0.12, 1.0).unwrap();
        // a second, offset and wider PSF component exercises the multi-component path
        psf.gauss.push(Gauss2D {
            p: 0.4,
            v: -0.03,
            u: 0.02,
            irr: 0.2,
            irc: 0.01,
            icc: 0.25,
        });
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

#[cfg(test)]
mod box_tests {
    use super::*;

    /// The box holds every pixel where a Gaussian has χ² < 25 and is much smaller than the stamp.
    #[test]
    fn box_covers_support() {
        let jac = Jacobian::new(16.0, 15.0, 0.25 * 1.2, 0.05, -0.04, 0.25 * 0.9);
        let im = Image::zeros(33, 31);
        let w = Image::filled(33, 31, 1.0);
        let pix = Pixels::new(&im, &w, &jac).unwrap();
        let g = (0.3, -0.2, 0.05, 0.01, 0.03);
        let b = pix.box_of(std::iter::once(g), CHI2_MAX);
        let det = g.2 * g.4 - g.3 * g.3;
        let mut inside = 0;
        for r in 0..33 {
            for c in 0..31 {
                let (v, u) = jac.vu(r as f64, c as f64);
                let (dv, du) = (v - g.0, u - g.1);
                let chi2 = (g.4 * dv * dv - 2.0 * g.3 * dv * du + g.2 * du * du) / det;
                if chi2 < CHI2_MAX {
                    inside += 1;
                    assert!(
                        r >= b.r0 && r < b.r1 && c >= b.c0 && c < b.c1,
                        "({r},{c}) outside {b:?}"
                    );
                }
            }
        }
        assert!(inside > 10);
        assert!((b.r1 - b.r0) * (b.c1 - b.c0) < 33 * 31 / 2, "{b:?}");
        let mut n = 0;
        pix.for_each_in(b, |_| n += 1);
        assert_eq!(n, (b.r1 - b.r0) * (b.c1 - b.c0));
    }
}
