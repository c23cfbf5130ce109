//! The PSF-convolved `gauss` model over a list of observations, with its analytic Jacobian
//! accumulated straight into the normal equations (`metacal-ngmix.md` §4.2–4.5).
//!
//! Parameters `[v, u, g1, g2, T, F_0, …, F_{nband−1}]`: centre (arcsec, relative to each
//! Jacobian's reference pixel), reduced shear, pre-PSF `T` (arcsec²) and one flux per band.
//! Residuals are the prior rows, then `(model − data)·sqrt(w)` for every kept pixel. The model
//! uses the fast exp and is zero where `χ² ≥ 25` (ngmix v2.4.1 hard cut).

use super::fastexp::FastExp;
use super::fastgrad;
use super::gmix::{GMix, Gauss2D};
use super::lm::NormalProblem;
pub(crate) use super::pixels::{PixBox, Pixels};
use super::prior::{Priors, ba_row, in_flat};
use crate::row::flags;

/// χ² beyond which a Gaussian's contribution is dropped in the fast model.
pub(crate) const CHI2_MAX: f64 = 25.0;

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
        // the component list from the thread's pool (given back when the model is dropped)
        let mut comps = crate::scratch::take(psf.map_or(1, |g| g.gauss.len()));
        match psf {
            None => comps.push(Gauss2D {
                p: 1.0,
                v: 0.0,
                u: 0.0,
                irr: 0.0,
                irc: 0.0,
                icc: 0.0,
            }),
            Some(g) => {
                let f = g.flux();
                if !(f.is_finite() && f != 0.0) || g.gauss.is_empty() {
                    return Err(flags::PSF_FAILURE);
                }
                let (cv, cu) = g.centroid();
                comps.extend(g.gauss.iter().map(|c| Gauss2D {
                    p: c.p / f,
                    v: c.v - cv,
                    u: c.u - cu,
                    ..*c
                }));
            }
        };
        let psf = comps;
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
pub(crate) struct Comp {
    pub cv: f64,
    pub cu: f64,
    /// Σ⁻¹ entries: ivv = icc/det, ivu = −irc/det, iuu = irr/det.
    pub ivv: f64,
    pub ivu: f64,
    pub iuu: f64,
    /// Unit-flux normalisation × pixel area.
    pub norm: f64,
    /// tr(Σ⁻¹ ∂Σ/∂θ) for θ = g1, g2, T.
    pub tr: [f64; 3],
}

/// `(χ², (pixel χ², Σ d m w, Σ m² w))` of one evaluation.
type BestEval = (f64, (f64, f64, f64));

/// The joint fit problem.
pub(crate) struct GaussModel<'a> {
    pub epochs: Vec<Epoch>,
    pub nband: usize,
    pub priors: Option<&'a Priors>,
    fe: FastExp,
    comps: Vec<Comp>,
    pbox: PixBox,
    /// `(χ², pixel_sums(x))` of the lowest-χ² successful `eval` (at `x = best_x`) since the last
    /// [`GaussModel::clear_sums`]: LM only accepts improvements, so that is its final point
    /// and [`GaussModel::pixel_sums`] need not run again there.
    best: Option<BestEval>,
    /// The `x` of `best` (kept apart so that its capacity survives [`GaussModel::clear_sums`]:
    /// no allocation per improvement).
    best_x: Vec<f64>,
    /// Use the cheap pass and closed-form `JᵀJ` of [`super::fastgrad`] where they apply (the
    /// galaxy fit; also for its covariance, to ~1e-8 relative there).
    pub fast: bool,
    /// With `fast`: take `JᵀJ` from the exact moment pass ([`fastgrad::exact_normal`]) instead
    /// of the closed form, at any distance from the stamp edges (for a covariance).
    pub exact_normal: bool,
    /// Epoch evaluations that used the cheap pass (diagnostics and tests).
    pub fast_evals: u32,
}

thread_local! {
    /// A spare epoch list: the last dropped model's, emptied (one model per thread at a time
    /// on the per-object path; a second one simply allocates its own).
    static SPARE_EPOCHS: std::cell::Cell<Vec<Epoch>> = const { std::cell::Cell::new(Vec::new()) };
}

/// An empty epoch list for a [`GaussModel`], reusing the last dropped model's.
pub(crate) fn take_epochs() -> Vec<Epoch> {
    SPARE_EPOCHS.take()
}

impl Drop for GaussModel<'_> {
    /// Gives the model's buffers back to the thread's pools (no allocation per fit).
    fn drop(&mut self) {
        let mut epochs = std::mem::take(&mut self.epochs);
        for ep in epochs.drain(..) {
            crate::scratch::recycle(ep.psf);
            crate::scratch::recycle(ep.pix.d);
        }
        SPARE_EPOCHS.set(epochs);
        crate::scratch::recycle(std::mem::take(&mut self.comps));
        crate::scratch::recycle(std::mem::take(&mut self.best_x));
    }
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
            comps: crate::scratch::take(0),
            pbox: PixBox {
                r0: 0,
                r1: 0,
                c0: 0,
                c1: 0,
            },
            best: None,
            best_x: crate::scratch::take(0),
            fast: false,
            exact_normal: false,
            fast_evals: 0,
        }
    }

    /// Forgets the sums kept by `eval` (call before each LM run).
    pub fn clear_sums(&mut self) {
        self.best = None;
    }

    /// [`GaussModel::pixel_sums`] at `x`, taken from the `eval` there when it was the best
    /// one (bit-identical: the same per-pixel terms in the same order), else computed.
    pub fn pixel_sums_at(&mut self, x: &[f64]) -> Option<(f64, f64, f64)> {
        let bx = &self.best_x;
        if let Some((_, sums)) = &self.best
            && bx.len() == x.len()
            && bx.iter().zip(x).all(|(a, b)| a.to_bits() == b.to_bits())
        {
            return Some(*sums);
        }
        self.pixel_sums(x)
    }

    /// Whether an `eval` at `x` gives a `JᵀJ` fit for the covariance: the full pixel sum in
    /// every epoch, or the closed form far enough from the stamp edges
    /// ([`fastgrad::EDGE_MIN_COV`]) where it was used.
    pub fn normal_is_cov_grade(&mut self, x: &[f64]) -> bool {
        if !self.fast {
            return true;
        }
        let Some((cov, dcov)) = object_cov(x[2], x[3], x[4]) else {
            return false;
        };
        (0..self.epochs.len()).all(|ie| {
            self.prepare(ie, x, &cov, &dcov)
                && (self.fast_epoch(ie, &cov).is_none()
                    || self
                        .fast_epoch_at(ie, &cov, fastgrad::EDGE_MIN_COV)
                        .is_some())
        })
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

    /// The prepared component and uniform weight of epoch `ie` when `fast` is on and the
    /// closed form applies there (see [`fastgrad::fast_ok`]); call after `prepare`.
    fn fast_epoch(&self, ie: usize, cov: &[f64; 3]) -> Option<(Comp, f64)> {
        self.fast_epoch_at(ie, cov, fastgrad::EDGE_MIN_STEP)
    }

    fn fast_epoch_at(&self, ie: usize, cov: &[f64; 3], edge: f64) -> Option<(Comp, f64)> {
        let ep = &self.epochs[ie];
        let ([c], [p]) = (&self.comps[..], &ep.psf[..]) else {
            return None;
        };
        if !self.fast {
            return None;
        }
        let conv = [cov[0] + p.irr, cov[1] + p.irc, cov[2] + p.icc];
        fastgrad::fast_ok(&ep.pix, conv, c.cv, c.cu, edge).map(|w| (*c, w))
    }

    /// Unit-flux model value of pixel (v, u) of the prepared epoch (fast exp, truncated).
    #[inline(always)]
    fn model1(&self, v: f64, u: f64) -> f64 {
        let mut m = 0.0;
        for c in &self.comps[..] {
            let (dv, du) = (v - c.cv, u - c.cu);
            let chi2 = dv * (c.ivv * dv + c.ivu * du) + du * (c.ivu * dv + c.iuu * du);
            if chi2 < CHI2_MAX {
                m += c.norm * self.fe.exp_neg(0.5 * chi2);
            }
        }
        m
    }

    /// Whether `x` is inside the parameter domain's bounds: |g| < 1, finite, and (with priors)
    /// T and every flux inside their flat priors. Cheap; no pixel is visited.
    pub fn within_bounds(&self, x: &[f64]) -> bool {
        if x.len() < 5 || !x.iter().all(|v| v.is_finite()) {
            return false;
        }
        if !(x[2] * x[2] + x[3] * x[3] < 1.0) {
            return false;
        }
        match self.priors {
            Some(p) => in_flat(x[4], p.t_range) && x[5..].iter().all(|&f| in_flat(f, p.flux_range)),
            None => true,
        }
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
            if let Some((c, w)) = self.fast_epoch(ie, &cov) {
                let s = fastgrad::grad_sums(pix, self.pbox, &c, self.fe, flux, w);
                let (d, mm) = s.dmw_mmw(flux);
                chi2 += pix.dsq + s.dchi2;
                dmw += d;
                mmw += mm;
                self.fast_evals += 1;
                continue;
            }
            // outside the box the model is 0 and the residual is −d·sqrt(w)
            chi2 += pix.dsq;
            pix.for_each_value_in(self.pbox, |v, u, d, ierr| {
                let m = flux * self.model1(v, u);
                let w = ierr * ierr;
                let r = (m - d) * ierr;
                let r0 = d * ierr;
                chi2 += r * r - r0 * r0;
                dmw += d * m * w;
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
        // pixel-only sums, accumulated exactly as `pixel_sums` does
        let (mut pchi2, mut dmw, mut mmw) = (0.0, 0.0, 0.0);
        for ie in 0..self.epochs.len() {
            if !self.prepare(ie, x, &cov, &dcov) {
                return None;
            }
            let ep = &self.epochs[ie];
            let flux = x[5 + ep.band];
            let pix = &ep.pix;
            let dc = &dcov;
            let fast = if self.exact_normal {
                self.fast_epoch_at(ie, &cov, 0.0)
            } else {
                self.fast_epoch(ie, &cov)
            };
            if let Some((c, w)) = fast {
                let c = &c;
                let s = fastgrad::grad_sums(pix, self.pbox, c, self.fe, flux, w);
                chi2 += pix.dsq + s.dchi2;
                let (d, mm) = s.dmw_mmw(flux);
                pchi2 += pix.dsq + s.dchi2;
                dmw += d;
                mmw += mm;
                let s = s.s;
                let mut bl = [0.0; 6];
                bl[0] = flux * s[1];
                bl[1] = flux * s[2];
                for k in 0..3 {
                    bl[2 + k] = 0.5
                        * flux
                        * (dc[k][0] * s[3] + 2.0 * dc[k][1] * s[4] + dc[k][2] * s[5]
                            - c.tr[k] * s[0]);
                }
                bl[5] = s[0];
                let al = if self.exact_normal {
                    fastgrad::exact_normal(pix, self.pbox, c, dc, self.fe, w, flux)
                } else {
                    fastgrad::closed_form_normal(c, dc, w, flux, pix.area)
                };
                let idx = [0, 1, 2, 3, 4, 5 + ep.band];
                for p in 0..6 {
                    b[idx[p]] += bl[p];
                    for q in 0..6 {
                        a[idx[p] * n + idx[q]] += al[p][q];
                    }
                }
                self.fast_evals += 1;
                continue;
            }
            // local normal equations over columns [v, u, g1, g2, T, F_band]
            // outside the box the model is 0 and the residual is −d·sqrt(w)
            chi2 += pix.dsq;
            pchi2 += pix.dsq;
            let fe = self.fe;
            let mut acc = NormalAcc {
                full: [[0.0; 8]; 6],
                chi2,
                pchi2,
                dmw,
                mmw,
                rows: [[0.0; 8]; BLOCK],
                nrows: 0,
            };
            acc.run(pix, self.pbox, &self.comps[..], dc, fe, flux);
            chi2 = acc.chi2;
            (pchi2, dmw, mmw) = (acc.pchi2, acc.dmw, acc.mmw);
            let full = acc.full;
            let idx = [0, 1, 2, 3, 4, 5 + ep.band];
            for p in 0..6 {
                b[idx[p]] += full[p][6];
                for q in p..6 {
                    a[idx[p] * n + idx[q]] += full[p][q];
                    if p != q {
                        a[idx[q] * n + idx[p]] += full[p][q];
                    }
                }
            }
        }
        if !chi2.is_finite() {
            return None;
        }
        if self.best.as_ref().is_none_or(|b| chi2 < b.0) {
            self.best_x.clear();
            self.best_x.extend_from_slice(x);
            self.best = Some((chi2, (pchi2, dmw, mmw)));
        }
        Some(chi2)
    }
}

/// Running sums of one epoch's pixel loop in [`GaussModel`]'s `eval`: the local normal
/// equations over columns `[v, u, g1, g2, T, F_band]` (upper triangle of `JᵀJ`, `Jᵀr`) and χ².
struct NormalAcc {
    /// `full[p][q] = Σ J_p J_q` for `q < 6` (only `q ≥ p` is used), `full[p][6] = Σ J_p r`;
    /// column 7 is padding so that every row has a fixed, vector-friendly length.
    full: [[f64; 8]; 6],
    chi2: f64,
    /// The sums of [`GaussModel::pixel_sums`]: pixel χ², `Σ d m w`, `Σ m² w`.
    pchi2: f64,
    dmw: f64,
    mmw: f64,
    /// Buffered scaled Jacobian rows `[J_v, J_u, J_g1, J_g2, J_T, J_F, r, 0]` not yet in `full`.
    rows: [[f64; 8]; BLOCK],
    nrows: usize,
}

/// The component list of the pixel kernel: a fixed-size array (the common one-Gaussian PSF,
/// so the component loop is unrolled) or a slice.
trait Comps {
    fn comps(&self) -> &[Comp];
}
impl<const N: usize> Comps for [Comp; N] {
    #[inline(always)]
    fn comps(&self) -> &[Comp] {
        self
    }
}
impl Comps for [Comp] {
    #[inline(always)]
    fn comps(&self) -> &[Comp] {
        self
    }
}

impl NormalAcc {
    /// All pixels of one epoch, then the final flush. On x86-64 with AVX (detected at run
    /// time) the same code is compiled with 256-bit vectors; there is no FMA and no
    /// reassociation in either build, so the sums are bit-identical on every machine.
    fn run(
        &mut self,
        pix: &Pixels,
        b: PixBox,
        comps: &[Comp],
        dc: &[[f64; 3]; 3],
        fe: FastExp,
        flux: f64,
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX (checked just above).
            unsafe { self.run_avx(pix, b, comps, dc, fe, flux) };
            return;
        }
        self.run_generic(pix, b, comps, dc, fe, flux);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn run_avx(
        &mut self,
        pix: &Pixels,
        b: PixBox,
        comps: &[Comp],
        dc: &[[f64; 3]; 3],
        fe: FastExp,
        flux: f64,
    ) {
        self.run_generic(pix, b, comps, dc, fe, flux);
    }

    #[inline(always)]
    fn run_generic(
        &mut self,
        pix: &Pixels,
        b: PixBox,
        comps: &[Comp],
        dc: &[[f64; 3]; 3],
        fe: FastExp,
        flux: f64,
    ) {
        if let [c] = comps {
            self.pixels(pix, b, &[*c], dc, fe, flux);
        } else {
            self.pixels(pix, b, comps, dc, fe, flux);
        }
        self.flush();
    }

    /// Adds every kept pixel of `pix` inside `b`, in row-major order (full rows as contiguous
    /// slices, so the loop carries no bounds checks). The arithmetic per pixel and the order
    /// of the sums are those of the plain per-index loop. (The same walk as
    /// [`Pixels::for_each_value_in`], written out: through that closure this loop costs about
    /// twice the instructions under callgrind.)
    #[inline(always)]
    fn pixels<C: Comps + ?Sized>(
        &mut self,
        pix: &Pixels,
        b: PixBox,
        comps: &C,
        dc: &[[f64; 3]; 3],
        fe: FastExp,
        flux: f64,
    ) {
        for r in b.r0..b.r1 {
            let (s, e) = (pix.row_start[r], pix.row_start[r + 1]);
            if e - s == pix.ncol {
                let (i0, i1) = (s + b.c0, s + b.c1);
                let v = &pix.v[i0..i1];
                let u = &pix.u[i0..i1];
                let d = &pix.d[i0..i1];
                let ie = &pix.ierr[i0..i1];
                for (((&v, &u), &d), &ie) in v.iter().zip(u).zip(d).zip(ie) {
                    self.pixel(v, u, d, ie, comps.comps(), dc, fe, flux);
                }
            } else {
                for i in s..e {
                    let c = pix.col[i] as usize;
                    if c >= b.c0 && c < b.c1 {
                        self.pixel(
                            pix.v[i],
                            pix.u[i],
                            pix.d[i],
                            pix.ierr[i],
                            comps.comps(),
                            dc,
                            fe,
                            flux,
                        );
                    }
                }
            }
        }
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn pixel(
        &mut self,
        v: f64,
        u: f64,
        d: f64,
        ierr: f64,
        comps: &[Comp],
        dc: &[[f64; 3]; 3],
        fe: FastExp,
        flux: f64,
    ) {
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
        let m = flux * jr[5];
        let r = (m - d) * ierr;
        let r0 = d * ierr;
        let dchi2 = r * r - r0 * r0;
        self.chi2 += dchi2;
        self.pchi2 += dchi2;
        let w = ierr * ierr;
        self.dmw += d * m * w;
        self.mmw += m * m * w;
        if jr[5] == 0.0 {
            return;
        }
        let fi = flux * ierr;
        for item in jr.iter_mut().take(5) {
            *item *= fi;
        }
        jr[5] *= ierr;
        self.rows[self.nrows] = [jr[0], jr[1], jr[2], jr[3], jr[4], jr[5], r, 0.0];
        self.nrows += 1;
        if self.nrows == BLOCK {
            self.flush();
        }
    }

    /// Adds the buffered Jacobian rows into `full`. Every accumulator receives its terms in
    /// pixel order (the loops only interleave different accumulators), so the sums are
    /// bit-identical to a per-pixel update; the fixed 8-wide rows vectorise.
    #[inline(always)]
    fn flush(&mut self) {
        let rows = &self.rows[..self.nrows];
        for p in 0..6 {
            let mut acc = self.full[p];
            for row in rows {
                let jp = row[p];
                for q in 0..8 {
                    acc[q] += jp * row[q];
                }
            }
            self.full[p] = acc;
        }
        self.nrows = 0;
    }
}

/// Jacobian rows buffered by [`NormalAcc`] before they are summed.
const BLOCK: usize = 64;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Image;
    use crate::jacobian::Jacobian;

    /// A sheared Jacobian, a two-Gaussian PSF (the second component offset and wider, for the
    /// multi-component path) and a galaxy convolved with it.
    pub(super) fn fixture() -> (Jacobian, GMix, GMix) {
        let jac = Jacobian::new(12.0, 12.5, 0.2, 0.02, -0.01, 0.21);
        let mut psf = GMix::gauss(0.01, -0.02, 0.03, -0.02, 0.12, 1.0).unwrap();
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
        (jac, psf, truth)
    }

    /// The analytic Jᵀr equals ½∇χ² by central differences (noisy data, 2-Gaussian PSF, prior).
    #[test]
    fn analytic_gradient_matches_numeric() {
        let (jac, psf, truth) = fixture();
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
mod sums_tests {
    use super::*;
    use crate::image::Image;

    /// The sums `eval` keeps at its best point are bit-identical to a fresh `pixel_sums`
    /// (two epochs, a two-Gaussian PSF, noisy data), and another point is recomputed.
    #[test]
    fn kept_sums_equal_pixel_sums() {
        let (jac, psf, truth) = super::tests::fixture();
        let mut rng = crate::SfRng::from_seed(8);
        let mut eps = Vec::new();
        for _ in 0..2 {
            let mut im = truth.render(25, 26, &jac);
            im.data_mut()
                .iter_mut()
                .for_each(|x| *x += 0.5 * rng.normal());
            let pix = Pixels::new(&im, &Image::filled(25, 26, 4.0), &jac).unwrap();
            eps.push(Epoch::new(pix, Some(&psf), 0).unwrap());
        }
        let priors = Priors::default();
        let mut m = GaussModel::new(eps, 1, Some(&priors));
        let (mut a, mut b) = (vec![0.0; 36], vec![0.0; 6]);
        let x = [0.01, -0.03, 0.1, -0.05, 0.35, 90.0];
        let y = [0.0, -0.02, 0.1, -0.04, 0.3, 95.0];
        m.clear_sums();
        m.eval(&x, &mut a, &mut b).unwrap();
        let kept = m.pixel_sums_at(&x).unwrap();
        let fresh = m.pixel_sums(&x).unwrap();
        for (k, f) in [(kept.0, fresh.0), (kept.1, fresh.1), (kept.2, fresh.2)] {
            assert_eq!(k.to_bits(), f.to_bits(), "{k} vs {f}");
        }
        assert_eq!(m.pixel_sums_at(&y), m.pixel_sums(&y));
        assert_ne!(m.pixel_sums(&y), Some(kept));
    }
}

#[cfg(test)]
mod box_tests {
    use super::*;
    use crate::image::Image;
    use crate::jacobian::Jacobian;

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
