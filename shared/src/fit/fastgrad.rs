//! The cheap evaluation of the one-Gaussian `gauss` model used for the Levenberg–Marquardt
//! steps: exact χ² and exact gradient `Jᵀr` from one pass over the pixels, and the normal matrix
//! `JᵀJ` from its continuum limit (closed form), instead of summing 21 products per pixel.
//!
//! Why this is allowed: the minimum LM converges to is where the gradient vanishes, and the
//! gradient and χ² here are the exact pixel sums of the truncated fast model (the same model as
//! [`super::model`]'s full evaluation); so are `Σ d m w` and `Σ m² w` (the S/N). The pass does
//! not read the pixel positions: along each row it advances the quadratic form `½yᵀΣ⁻¹y` and
//! `Σ⁻¹y` by constant increments (the Jacobian is affine), which changes them by rounding only
//! (~1e-14 relative over a 64-pixel row) and leaves about 38 vector operations per four pixels
//! instead of 47: 2.21 against 2.95 ns per pixel for the previous kernel (64×64 stamp, both
//! kernels alternating in one process, best of 8; a scratch harness, not kept in the tree).
//! The unit model `E = e^{−h}` itself is advanced multiplicatively along rows and from row to
//! row ([`ExpRows`]: fifteen exps per pass, no table lookup per pixel), which took the five
//! galaxy fits of a 64×64 basic-0.02 object from 0.44 to 0.285 ms (the same kind of harness,
//! both kernels alternating, best of 6). `JᵀJ` steers
//! the steps and gives the reported covariance `s²(JᵀJ)⁻¹`; where the closed form is used it
//! agrees with the pixel sum to ~2e-9 relative (test below), far below what a covariance
//! estimate means. One pass costs about 1/15 of the full pixel sum (`cargo bench -p shearfarm
//! --bench object`, perf).
//!
//! ## The closed form
//! For one epoch with a single convolved Gaussian `G = N(μ, Σ)` (unit flux, sky units) the model
//! of a pixel is `m = F·a·G(x)` (a: pixel area) and, with uniform weight `w`,
//! `Σ_pix w ∂_p m ∂_q m ≈ w F² a ∫ ∂_p G ∂_q G d²x`. Writing `y = x − μ`, `G² = c·N(μ, Σ/2)` with
//! `c = 1/(4π√det Σ)`, and Isserlis' theorem for `y ~ N(0, Σ/2)`, with `c₀ = w F² a c`,
//! `t_k = tr(Σ⁻¹Σ_k)`, `τ_kl = tr(Σ⁻¹Σ_kΣ⁻¹Σ_l)` (`Σ_k = ∂Σ/∂θ_k`, θ = g1, g2, T):
//! * centre: `A_μμ = (c₀/2) Σ⁻¹`; centre × (θ, F) = 0 (odd moments);
//! * shape: `A_kl = (c₀/4)(t_k t_l/4 + τ_kl/2)`;
//! * flux: `A_FF = c₀/F²`, `A_Fk = −c₀ t_k/(4F)`.
//!
//! The sum equals the integral up to aliasing terms `~exp(−π²σ²_min)` (σ in pixels) and the
//! part of `G²` beyond the stamp edges, so the closed form is used only when the epoch has
//! uniform weights on every pixel, one Gaussian, `σ_min ≥` [`SIGMA_MIN_PIX`] pixels and every
//! stamp edge at least [`EDGE_MIN_STEP`] σ from the centre (`fast_ok`); otherwise the full pixel
//! sum runs. A covariance needs [`EDGE_MIN_COV`], else `JᵀJ` is summed exactly over the pixels:
//! by the moment pass [`exact_normal`] for these epochs (any distance from the edges), by the
//! full sum otherwise. The test `closed_form_matches_pixel_sum` checks the closed form against
//! the pixel sum.

use super::fastexp::FastExp;
use super::model::{CHI2_MAX, Comp};
use super::pixels::{PixBox, Pixels};

/// Smallest σ (pixels) of the convolved Gaussian for the closed-form `JᵀJ`.
pub(crate) const SIGMA_MIN_PIX: f64 = 1.0;
/// Smallest distance (in σ along the edge normal) from the centre to every stamp edge for the
/// LM steps: the part of `G²` cut off is then ≤ 2e-3 per edge, which only slows a step.
pub(crate) const EDGE_MIN_STEP: f64 = 2.0;
/// The same for a `JᵀJ` that gives the reported covariance: ≤ 1e-5 of `G²` per edge (at a
/// solution nearer an edge the covariance's `JᵀJ` is summed exactly, [`exact_normal`]).
pub(crate) const EDGE_MIN_COV: f64 = 3.0;

/// Lanes of the pixel loop (fixed, so the sums do not depend on the instruction set).
const L: usize = 4;

/// One epoch's sums: the change of pixel χ² over the zero model inside the box, and the
/// moments `[Σρ, Σρ a_v, Σρ a_u, Σρ a_v², Σρ a_v a_u, Σρ a_u²]` of `ρ = w (m − d) E`, where `E`
/// is the unit-flux pixel model and `a = Σ⁻¹ y`.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct GradSums {
    pub dchi2: f64,
    pub s: [f64; 6],
}

impl GradSums {
    /// The exact pixel sums `(Σ d m w, Σ m² w)` at flux `F`, from `F·Σρ = Σ m² w − Σ d m w`
    /// and `Δχ² = Σ m² w − 2 Σ d m w`.
    pub fn dmw_mmw(&self, flux: f64) -> (f64, f64) {
        let fs0 = flux * self.s[0];
        let dmw = fs0 - self.dchi2;
        (dmw, fs0 + dmw)
    }
}

/// Whether the closed form applies to this epoch at this point: `Some(w)` (the uniform weight).
/// `cov` is the convolved covariance `(irr, irc, icc)` and `(cv, cu)` its centre (sky units).
pub(crate) fn fast_ok(pix: &Pixels, cov: [f64; 3], cv: f64, cu: f64, edge_min: f64) -> Option<f64> {
    let ie = pix.uniform_ierr?;
    let [srr, src, scc] = pix.pixel_cov(cov);
    let half_tr = 0.5 * (srr + scc);
    let disc = (0.25 * (srr - scc) * (srr - scc) + src * src).sqrt();
    let lmin = half_tr - disc;
    if !(lmin >= SIGMA_MIN_PIX * SIGMA_MIN_PIX) {
        return None;
    }
    let (rc, cc) = pix.pixel_of(cv, cu);
    // distance to the outer pixel edges along rows and columns, in σ of that axis
    let (sr, sc) = (srr.sqrt(), scc.sqrt());
    let (nr, nc) = (pix.nrow as f64, pix.ncol as f64);
    let dmin = ((rc + 0.5) / sr)
        .min((nr - 0.5 - rc) / sr)
        .min((cc + 0.5) / sc)
        .min((nc - 0.5 - cc) / sc);
    (dmin >= edge_min).then_some(ie * ie)
}

/// The closed-form `JᵀJ` block of one epoch over the local columns `[v, u, g1, g2, T, F]`
/// (row-major 6×6). `dc[k]` are `∂Σ/∂θ_k` as `(irr, irc, icc)`.
pub(crate) fn closed_form_normal(
    c: &Comp,
    dc: &[[f64; 3]; 3],
    w: f64,
    flux: f64,
    area: f64,
) -> [[f64; 6]; 6] {
    let det_inv = c.ivv * c.iuu - c.ivu * c.ivu; // det Σ⁻¹ = 1/det Σ
    let c0 = w * flux * flux * area * det_inv.max(0.0).sqrt() / (4.0 * std::f64::consts::PI);
    let mut a = [[0.0; 6]; 6];
    a[0][0] = 0.5 * c0 * c.ivv;
    a[0][1] = 0.5 * c0 * c.ivu;
    a[1][0] = a[0][1];
    a[1][1] = 0.5 * c0 * c.iuu;
    // P_k = Σ⁻¹ Σ_k (2×2), t_k = tr P_k, τ_kl = tr(P_k P_l)
    let p: [[[f64; 2]; 2]; 3] = std::array::from_fn(|k| {
        let [d0, d1, d2] = dc[k];
        [
            [c.ivv * d0 + c.ivu * d1, c.ivv * d1 + c.ivu * d2],
            [c.ivu * d0 + c.iuu * d1, c.ivu * d1 + c.iuu * d2],
        ]
    });
    let t: [f64; 3] = std::array::from_fn(|k| p[k][0][0] + p[k][1][1]);
    for k in 0..3 {
        for l in 0..3 {
            let tau = p[k][0][0] * p[l][0][0]
                + p[k][0][1] * p[l][1][0]
                + p[k][1][0] * p[l][0][1]
                + p[k][1][1] * p[l][1][1];
            a[2 + k][2 + l] = 0.25 * c0 * (0.25 * t[k] * t[l] + 0.5 * tau);
        }
        a[2 + k][5] = -c0 * t[k] / (4.0 * flux);
        a[5][2 + k] = a[2 + k][5];
    }
    a[5][5] = c0 / (flux * flux);
    a
}

/// The exact pixel-sum `JᵀJ` block of one epoch (columns `[v, u, g1, g2, T, F]`, as
/// [`closed_form_normal`]) for the same one-Gaussian, uniform-weight epochs, at any distance
/// from the stamp edges: every Jacobian column is the unit model `E` times a polynomial of
/// degree ≤ 2 in `a = Σ⁻¹y` (`∂_μ m = F E a`, `∂_θk m = F E (aᵀΣ_k a − t_k)/2`, `∂_F m = E`),
/// so `JᵀJ` is a linear combination of the fifteen moments `M_ij = Σ E² a_vⁱ a_uʲ`
/// (`i + j ≤ 4`), which one pass sums (the quadratic form advanced along rows as in
/// [`grad_sums`]). 296 k instructions per 64×64 pass against 543 k for the full sum of 21
/// products per pixel (callgrind over the object bench); test `exact_normal_matches_full_sum`.
pub(crate) fn exact_normal(
    pix: &Pixels,
    b: PixBox,
    c: &Comp,
    dc: &[[f64; 3]; 3],
    fe: FastExp,
    w: f64,
    flux: f64,
) -> [[f64; 6]; 6] {
    // M[idx(i, j)], lane-wise sums
    let mut mm = [[0.0f64; L]; 15];
    let k = RowStep::new(c, pix.col_step);
    let mut rows = ExpRows::new(pix, b, c, &k);
    let n = b.c1 - b.c0;
    for r in b.r0..b.r1 {
        let i0 = pix.row_start[r] + b.c0;
        let mut st = RowStart::new(c, pix.v[i0], pix.u[i0], &k);
        let mut ex = match &mut rows {
            Some(x) => Exp::Rec(x.next_row(), x.q),
            None => Exp::Table(fe),
        };
        let mut j = 0;
        while j < n {
            for l in 0..L {
                let (e, av, au) = st.take_exp(l, j + l < n, &k, &mut ex);
                let e2 = e * e;
                let (p1, q1) = (e2 * av, e2 * au);
                let (p2, p11, q2) = (p1 * av, p1 * au, q1 * au);
                let (p3, p21, p12, q3) = (p2 * av, p2 * au, p11 * au, q2 * au);
                let terms = [
                    e2,
                    p1,
                    q1,
                    p2,
                    p11,
                    q2,
                    p3,
                    p21,
                    p12,
                    q3,
                    p3 * av,
                    p3 * au,
                    p21 * au,
                    p12 * au,
                    q3 * au,
                ];
                for (acc, t) in mm.iter_mut().zip(terms) {
                    acc[l] += t;
                }
            }
            j += L;
        }
    }
    let m: [f64; 15] = std::array::from_fn(|i| (mm[i][0] + mm[i][1]) + (mm[i][2] + mm[i][3]));
    // order: 00, 10, 01, 20, 11, 02, 30, 21, 12, 03, 40, 31, 22, 13, 04
    let [
        m00,
        m10,
        m01,
        m20,
        m11,
        m02,
        m30,
        m21,
        m12,
        m03,
        m40,
        m31,
        m22,
        m13,
        m04,
    ] = m;
    let kk = w * c.norm * c.norm;
    let kf = kk * flux;
    let kff = kf * flux;
    let mut a = [[0.0; 6]; 6];
    a[0][0] = kff * m20;
    a[0][1] = kff * m11;
    a[1][1] = kff * m02;
    let t = &c.tr;
    // S_k = Σ E² aᵀΣ_k a
    let sk: [f64; 3] =
        std::array::from_fn(|q| dc[q][0] * m20 + 2.0 * dc[q][1] * m11 + dc[q][2] * m02);
    for q in 0..3 {
        let [d0, d1, d2] = dc[q];
        a[0][2 + q] = 0.5 * kff * (d0 * m30 + 2.0 * d1 * m21 + d2 * m12 - t[q] * m10);
        a[1][2 + q] = 0.5 * kff * (d0 * m21 + 2.0 * d1 * m12 + d2 * m03 - t[q] * m01);
        for l in q..3 {
            let [e0, e1, e2] = dc[l];
            let qkl = d0 * e0 * m40
                + 2.0 * (d0 * e1 + d1 * e0) * m31
                + (d0 * e2 + 4.0 * d1 * e1 + d2 * e0) * m22
                + 2.0 * (d1 * e2 + d2 * e1) * m13
                + d2 * e2 * m04;
            a[2 + q][2 + l] = 0.25 * kff * (qkl - t[l] * sk[q] - t[q] * sk[l] + t[q] * t[l] * m00);
        }
        a[2 + q][5] = 0.5 * kf * (sk[q] - t[q] * m00);
    }
    a[0][5] = kf * m10;
    a[1][5] = kf * m01;
    a[5][5] = kk * m00;
    // the lower triangle from the upper one
    std::array::from_fn(|p| std::array::from_fn(|q| if q < p { a[q][p] } else { a[p][q] }))
}

/// The gradient sums of one epoch inside the box (full-row pixel layout and uniform weight `w`,
/// as `fast_ok` requires).
pub(crate) fn grad_sums(
    pix: &Pixels,
    b: PixBox,
    c: &Comp,
    fe: FastExp,
    flux: f64,
    w: f64,
) -> GradSums {
    let rows = ExpRows::new(pix, b, c, &RowStep::new(c, pix.col_step));
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { grad_avx2(pix, b, c, fe, flux, w, rows) };
        }
    }
    grad_generic(pix, b, c, fe, flux, w, rows)
}

/// Largest `h = ½χ²` at a box corner for the multiplicative evaluation of `E = e^{−h}`
/// ([`ExpRows`]): `e^{−650}` is still a normal double, so no row-start value underflows.
const H_MAX_REC: f64 = 650.0;

/// `E = e^{−h}` without an exp per pixel. Along a row `h` is quadratic in the column, so with
/// lanes `L` columns apart `E ← E·R`, `R ← R·Q` (`R = e^{−D}`, `Q = e^{−2c₂}`, D and `2c₂` of
/// [`RowStart`]); from row to row the lanes' first values advance the same way:
/// `E ← E·P`, `P ← P·e^{−G}` (`P = e^{−Δh}`, `Δh = ρᵀa + G/2`, `G = ρᵀΣ⁻¹ρ`, ρ the sky step
/// of one row) and `R ← R·e^{−K}` (`K = ΔyᵀΣ⁻¹ρ`). Fifteen exps per pass instead of one per
/// pixel, and no table lookup; relative rounding ~1e-12 after 64 rows (products only, no
/// cancellation), against ~1e-9 for the table exp. `None` (the table-exp kernels run) when
/// `h` exceeds [`H_MAX_REC`] at a corner of the box (`h` is convex, so that bounds it).
#[derive(Clone, Copy, Debug)]
struct ExpRows {
    e: [f64; L],
    r: [f64; L],
    p: [f64; L],
    eg: f64,
    ek: f64,
    q: f64,
}

impl ExpRows {
    fn new(pix: &Pixels, b: PixBox, c: &Comp, k: &RowStep) -> Option<ExpRows> {
        if b.r1 <= b.r0 || b.c1 <= b.c0 {
            return None;
        }
        let at = |r: usize, col: usize| pix.row_start[r] + col;
        let h_at = |i: usize| RowStart::new(c, pix.v[i], pix.u[i], k).h[0];
        let corners = [
            (b.r0, b.c0),
            (b.r0, b.c1 - 1),
            (b.r1 - 1, b.c0),
            (b.r1 - 1, b.c1 - 1),
        ];
        if !corners
            .iter()
            .all(|&(r, col)| h_at(at(r, col)) <= H_MAX_REC)
        {
            return None;
        }
        let i0 = at(b.r0, b.c0);
        let rs = RowStart::new(c, pix.v[i0], pix.u[i0], k);
        // the sky step of one row (unused for a one-row box)
        let (rv, ru) = if b.r1 - b.r0 > 1 {
            let i1 = at(b.r0 + 1, b.c0);
            (pix.v[i1] - pix.v[i0], pix.u[i1] - pix.u[i0])
        } else {
            (0.0, 0.0)
        };
        let (arv, aru) = (c.ivv * rv + c.ivu * ru, c.ivu * rv + c.iuu * ru);
        let g = rv * arv + ru * aru;
        Some(ExpRows {
            e: std::array::from_fn(|l| (-rs.h[l]).exp()),
            r: std::array::from_fn(|l| (-rs.dd[l]).exp()),
            p: std::array::from_fn(|l| (-((rv * rs.av[l] + ru * rs.au[l]) + 0.5 * g)).exp()),
            eg: (-g).exp(),
            ek: (-(k.sv * arv + k.su * aru)).exp(),
            q: (-k.c2x2).exp(),
        })
    }

    /// The current row's `(E, R)` per lane; then advances to the next row.
    #[inline(always)]
    fn next_row(&mut self) -> ([f64; L], [f64; L]) {
        let out = (self.e, self.r);
        for l in 0..L {
            self.e[l] *= self.p[l];
            self.p[l] *= self.eg;
            self.r[l] *= self.ek;
        }
        out
    }
}

/// The per-row start of the incremental quadratic form, lane `l` at column `c0 + l`:
/// `y = (dv, du)` from the row's first pixel plus `l` column steps, `a = Σ⁻¹y`, `h = ½ yᵀa`;
/// and the per-step (`L` columns) increments `Δa = Σ⁻¹Δy`, `D = Δyᵀa + c₂`, `2c₂` with
/// `c₂ = ½ ΔyᵀΣ⁻¹Δy`, so that `h ← h + D; D ← D + 2c₂; a ← a + Δa` advance a lane by `L`
/// columns exactly in exact arithmetic (`h(y + Δy) − h(y) = Δyᵀa + c₂`).
#[derive(Clone, Copy)]
struct RowStart {
    av: [f64; L],
    au: [f64; L],
    h: [f64; L],
    dd: [f64; L],
}

/// The constants of [`RowStart`]: the sky step of one column and, per step of `L` columns,
/// `Δy = (sv, su)`, `Δa = (dav, dau)` and `2c₂`.
#[derive(Clone, Copy)]
struct RowStep {
    col: (f64, f64),
    sv: f64,
    su: f64,
    dav: f64,
    dau: f64,
    c2x2: f64,
}

impl RowStep {
    #[inline(always)]
    fn new(c: &Comp, col: (f64, f64)) -> RowStep {
        let (sv, su) = (L as f64 * col.0, L as f64 * col.1);
        let dav = c.ivv * sv + c.ivu * su;
        let dau = c.ivu * sv + c.iuu * su;
        let c2 = 0.5 * (sv * dav + su * dau);
        RowStep {
            col,
            sv,
            su,
            dav,
            dau,
            c2x2: c2 + c2,
        }
    }
}

impl RowStart {
    /// The lanes of a row whose first pixel in the box is at sky position `(v0, u0)`.
    #[inline(always)]
    fn new(c: &Comp, v0: f64, u0: f64, k: &RowStep) -> RowStart {
        let (dv0, du0) = (v0 - c.cv, u0 - c.cu);
        let c2 = 0.5 * k.c2x2;
        let mut r = RowStart {
            av: [0.0; L],
            au: [0.0; L],
            h: [0.0; L],
            dd: [0.0; L],
        };
        for l in 0..L {
            let dv = dv0 + l as f64 * k.col.0;
            let du = du0 + l as f64 * k.col.1;
            let av = c.ivv * dv + c.ivu * du;
            let au = c.ivu * dv + c.iuu * du;
            r.av[l] = av;
            r.au[l] = au;
            r.h[l] = 0.5 * (dv * av + du * au);
            r.dd[l] = (k.sv * av + k.su * au) + c2;
        }
        r
    }

    /// Lane `l` of the portable kernels: the unit model `E` at its pixel (the fast exp of `h`;
    /// 0 beyond the χ² cut or for an invalid lane) and `a = Σ⁻¹y` there; then the lane
    /// advances by `L` columns.
    #[inline(always)]
    fn take(&mut self, l: usize, valid: bool, k: &RowStep, fe: &FastExp) -> (f64, f64, f64) {
        let (av, au, h) = (self.av[l], self.au[l], self.h[l]);
        let keep = h < 0.5 * CHI2_MAX && valid;
        let e = fe.exp_neg_in_range(if keep { h } else { 0.0 });
        let e = if keep { e } else { 0.0 };
        self.h[l] = h + self.dd[l];
        self.dd[l] += k.c2x2;
        self.av[l] = av + k.dav;
        self.au[l] = au + k.dau;
        (e, av, au)
    }

    /// [`RowStart::take`] or [`RowStart::take_rec`], as `ex` says.
    #[inline(always)]
    fn take_exp(&mut self, l: usize, valid: bool, k: &RowStep, ex: &mut Exp) -> (f64, f64, f64) {
        match ex {
            Exp::Table(fe) => self.take(l, valid, k, fe),
            Exp::Rec(er, q) => self.take_rec(l, valid, k, er, *q),
        }
    }

    /// [`RowStart::take`] with `E` from the multiplicative lane state `(e, r)` of
    /// [`ExpRows`] (`e ← e·r`, `r ← r·q` per step) instead of the table exp; the same cut.
    #[inline(always)]
    fn take_rec(
        &mut self,
        l: usize,
        valid: bool,
        k: &RowStep,
        er: &mut ([f64; L], [f64; L]),
        q: f64,
    ) -> (f64, f64, f64) {
        let (av, au, h) = (self.av[l], self.au[l], self.h[l]);
        let keep = h < 0.5 * CHI2_MAX && valid;
        let e = if keep { er.0[l] } else { 0.0 };
        er.0[l] *= er.1[l];
        er.1[l] *= q;
        self.h[l] = h + self.dd[l];
        self.dd[l] += k.c2x2;
        self.av[l] = av + k.dav;
        self.au[l] = au + k.dau;
        (e, av, au)
    }
}

/// [`grad_generic`] in AVX2 intrinsics: the same lane layout (lane = column offset mod `L`
/// within each row, the row's tail in lanes `0..rem`, each lane advanced as [`RowStart`]
/// describes) and the same operations in the same order
/// (no FMA; the table exp as [`FastExp::exp_neg_in_range`], indices by truncation), so the
/// sums are bit-identical (test `avx2_sums_equal_portable_sums`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn grad_avx2(
    pix: &Pixels,
    b: PixBox,
    c: &Comp,
    fe: FastExp,
    flux: f64,
    w: f64,
    mut rows: Option<ExpRows>,
) -> GradSums {
    use std::arch::x86_64::*;
    let tab = fe.table();
    let s = _mm256_set1_pd;
    let ld = |a: &[f64; L]| {
        // SAFETY: a has L = 4 entries.
        unsafe { _mm256_loadu_pd(a.as_ptr()) }
    };
    let k = RowStep::new(c, pix.col_step);
    let (dav, dau, c2x2) = (s(k.dav), s(k.dau), s(k.c2x2));
    let (fnorm, hmax) = (s(flux * c.norm), s(0.5 * CHI2_MAX));
    let (eight, eighth, zero) = (s(8.0), s(1.0 / 8.0), _mm256_setzero_pd());
    let (one, c2, c6, c24, c120) = (s(1.0), s(0.5), s(1.0 / 6.0), s(1.0 / 24.0), s(1.0 / 120.0));
    let mut acc = [zero; 7];
    let all = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
    let n = b.c1 - b.c0;
    let full = n / L * L;
    let rem = n - full;
    let tail_valid = {
        let lane = |l: usize| if l < rem { -1i64 } else { 0 };
        _mm256_castsi256_pd(_mm256_set_epi64x(lane(3), lane(2), lane(1), lane(0)))
    };
    // the sums of one step with unit model E (the same operations for both exps)
    let accumulate = |acc: &mut [__m256d; 7], e: __m256d, dv: __m256d, av, au| {
        let m = _mm256_mul_pd(fnorm, e);
        let diff = _mm256_sub_pd(m, dv);
        acc[0] = _mm256_add_pd(acc[0], _mm256_mul_pd(m, _mm256_sub_pd(diff, dv)));
        let rho = _mm256_mul_pd(diff, e);
        let ra = _mm256_mul_pd(rho, av);
        let rau = _mm256_mul_pd(rho, au);
        acc[1] = _mm256_add_pd(acc[1], rho);
        acc[2] = _mm256_add_pd(acc[2], ra);
        acc[3] = _mm256_add_pd(acc[3], rau);
        acc[4] = _mm256_add_pd(acc[4], _mm256_mul_pd(ra, av));
        acc[5] = _mm256_add_pd(acc[5], _mm256_mul_pd(ra, au));
        acc[6] = _mm256_add_pd(acc[6], _mm256_mul_pd(rau, au));
    };
    let advance = |av, au, h, dd| {
        [
            _mm256_add_pd(av, dav),
            _mm256_add_pd(au, dau),
            _mm256_add_pd(h, dd),
            _mm256_add_pd(dd, c2x2),
        ]
    };
    let q = s(rows.map_or(0.0, |x| x.q));
    // one step of four pixels with E from the multiplicative state `er` = (E, R) of ExpRows
    let step_rec = |acc: &mut [__m256d; 7],
                    st: &mut [__m256d; 4],
                    er: &mut [__m256d; 2],
                    dv: __m256d,
                    valid: __m256d| {
        let [av, au, h, dd] = *st;
        let keep = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(h, hmax), valid);
        let e = _mm256_and_pd(er[0], keep);
        *er = [_mm256_mul_pd(er[0], er[1]), _mm256_mul_pd(er[1], q)];
        accumulate(acc, e, dv, av, au);
        *st = advance(av, au, h, dd);
    };
    // one step of four pixels: data `dv`, lanes `valid`, state (a_v, a_u, h, D) advanced
    let step = |acc: &mut [__m256d; 7], st: &mut [__m256d; 4], dv: __m256d, valid: __m256d| {
        let [av, au, h, dd] = *st;
        let keep = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(h, hmax), valid);
        let x = _mm256_and_pd(h, keep);
        // exp(−x) = tab[k]·p(f), k = trunc(8x), f = (8x − k)/8
        let t = _mm256_mul_pd(x, eight);
        let ki = _mm256_cvttpd_epi32(t);
        let f = _mm256_mul_pd(_mm256_sub_pd(t, _mm256_cvtepi32_pd(ki)), eighth);
        let ki = _mm_and_si128(ki, _mm_set1_epi32(255));
        // SAFETY: ki ∈ 0..256 indexes the 256-entry table.
        let tk = unsafe { _mm256_i32gather_pd::<8>(tab.as_ptr(), ki) };
        let p = _mm256_sub_pd(
            one,
            _mm256_mul_pd(
                f,
                _mm256_sub_pd(
                    one,
                    _mm256_mul_pd(
                        f,
                        _mm256_sub_pd(
                            c2,
                            _mm256_mul_pd(
                                f,
                                _mm256_sub_pd(
                                    c6,
                                    _mm256_mul_pd(f, _mm256_sub_pd(c24, _mm256_mul_pd(f, c120))),
                                ),
                            ),
                        ),
                    ),
                ),
            ),
        );
        let e = _mm256_and_pd(_mm256_mul_pd(tk, p), keep);
        accumulate(acc, e, dv, av, au);
        *st = advance(av, au, h, dd);
    };
    for r in b.r0..b.r1 {
        let i0 = pix.row_start[r] + b.c0;
        let rs = RowStart::new(c, pix.v[i0], pix.u[i0], &k);
        let mut st = [ld(&rs.av), ld(&rs.au), ld(&rs.h), ld(&rs.dd)];
        let d = &pix.d[i0..i0 + n];
        if let Some(x) = &mut rows {
            let (e0, r0) = x.next_row();
            let mut er = [ld(&e0), ld(&r0)];
            for j in (0..full).step_by(L) {
                // SAFETY: j + 4 ≤ full ≤ n = d.len(); unaligned load.
                let dv = unsafe { _mm256_loadu_pd(d.as_ptr().add(j)) };
                step_rec(&mut acc, &mut st, &mut er, dv, all);
            }
            if rem > 0 {
                let mut t = [0.0; L];
                t[..rem].copy_from_slice(&d[full..]);
                step_rec(&mut acc, &mut st, &mut er, ld(&t), tail_valid);
            }
            continue;
        }
        for j in (0..full).step_by(L) {
            // SAFETY: j + 4 ≤ full ≤ n = d.len(); unaligned load.
            let dv = unsafe { _mm256_loadu_pd(d.as_ptr().add(j)) };
            step(&mut acc, &mut st, dv, all);
        }
        if rem > 0 {
            let mut t = [0.0; L];
            t[..rem].copy_from_slice(&d[full..]);
            step(&mut acc, &mut st, ld(&t), tail_valid);
        }
    }
    let lanes: [[f64; L]; 7] = std::array::from_fn(|k| {
        let mut o = [0.0; L];
        // SAFETY: o has four f64.
        unsafe { _mm256_storeu_pd(o.as_mut_ptr(), acc[k]) };
        o
    });
    finish_sums(&lanes, w, c.norm)
}

/// `dchi2 = w·Σ acc₀` and `s_k = (w·norm)·Σ acc_{k+1}` (the kernels leave the uniform weight
/// and the unit-flux normalisation out of the per-pixel products).
#[inline(always)]
fn finish_sums(acc: &[[f64; L]; 7], w: f64, norm: f64) -> GradSums {
    let sum = |a: &[f64; L]| (a[0] + a[1]) + (a[2] + a[3]);
    let wn = w * norm;
    GradSums {
        dchi2: w * sum(&acc[0]),
        s: std::array::from_fn(|k| wn * sum(&acc[k + 1])),
    }
}

/// Where the portable kernel takes `E` from: the table exp, or the multiplicative lane state
/// `(E, R)` of [`ExpRows`] with its factor `Q`.
enum Exp {
    Table(FastExp),
    Rec(([f64; L], [f64; L]), f64),
}

/// One step of `L` lanes (lane-wise arithmetic the compiler vectorises; no FMA, so every
/// instruction set gives the same bits). Lanes `≥ n` are masked out.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn lanes(
    acc: &mut [[f64; L]; 7],
    st: &mut RowStart,
    d: &[f64; L],
    n: usize,
    k: &RowStep,
    ex: &mut Exp,
    fnorm: f64,
) {
    for l in 0..L {
        let (e, av, au) = st.take_exp(l, l < n, k, ex);
        let m = fnorm * e;
        let diff = m - d[l];
        acc[0][l] += m * (diff - d[l]);
        let rho = diff * e;
        let ra = rho * av;
        let rau = rho * au;
        acc[1][l] += rho;
        acc[2][l] += ra;
        acc[3][l] += rau;
        acc[4][l] += ra * av;
        acc[5][l] += ra * au;
        acc[6][l] += rau * au;
    }
}

#[inline(always)]
fn grad_generic(
    pix: &Pixels,
    b: PixBox,
    c: &Comp,
    fe: FastExp,
    flux: f64,
    w: f64,
    mut rows: Option<ExpRows>,
) -> GradSums {
    let mut acc = [[0.0f64; L]; 7];
    let k = RowStep::new(c, pix.col_step);
    let fnorm = flux * c.norm;
    let n = b.c1 - b.c0;
    for r in b.r0..b.r1 {
        let i0 = pix.row_start[r] + b.c0;
        let mut st = RowStart::new(c, pix.v[i0], pix.u[i0], &k);
        let mut ex = match &mut rows {
            Some(x) => Exp::Rec(x.next_row(), x.q),
            None => Exp::Table(fe),
        };
        let ex = &mut ex;
        let d = &pix.d[i0..i0 + n];
        let mut dc = d.chunks_exact(L);
        for d in &mut dc {
            lanes(
                &mut acc,
                &mut st,
                d.try_into().expect("L"),
                L,
                &k,
                ex,
                fnorm,
            );
        }
        let rem = dc.remainder().len();
        if rem > 0 {
            let mut t = [0.0; L];
            t[..rem].copy_from_slice(dc.remainder());
            lanes(&mut acc, &mut st, &t, rem, &k, ex, fnorm);
        }
    }
    finish_sums(&acc, w, c.norm)
}

#[cfg(test)]
mod tests {
    use super::super::gmix::GMix;
    use super::super::lm::NormalProblem;
    use super::super::model::{Epoch, GaussModel};
    use super::*;
    use crate::image::Image;
    use crate::jacobian::Jacobian;

    /// The sheared, off-centre component the kernel tests evaluate.
    fn test_comp() -> Comp {
        Comp {
            cv: 0.03,
            cu: -0.02,
            ivv: 5.1,
            ivu: -0.7,
            iuu: 4.3,
            norm: 0.02,
            tr: [0.1, -0.2, 2.0],
        }
    }

    fn pbox(r0: usize, r1: usize, c0: usize, c1: usize) -> PixBox {
        PixBox { r0, r1, c0, c1 }
    }

    /// A well-sampled sheared Gaussian on a 48×50 stamp with a non-square Jacobian and a
    /// Gaussian PSF; data = model + seeded noise; uniform weight.
    fn setup(noise: f64) -> (GaussModel<'static>, [f64; 6]) {
        let jac = Jacobian::new(23.7, 24.2, 0.11 * 1.02, 0.004, -0.003, 0.11 * 0.98);
        let psf = GMix::gauss(0.0, 0.0, 0.02, -0.01, 0.03, 1.0).unwrap();
        let x = [0.02, -0.015, 0.12, -0.2, 0.45, 800.0];
        let truth = GMix::gauss(x[0], x[1], x[2], x[3], x[4], x[5])
            .unwrap()
            .convolve(&psf);
        let mut im = truth.render(48, 50, &jac);
        let mut rng = crate::SfRng::from_seed(21);
        im.data_mut()
            .iter_mut()
            .for_each(|p| *p += noise * rng.normal());
        let wt = Image::filled(48, 50, 1.0 / (noise * noise).max(1e-2));
        let pix = Pixels::new(&im, &wt, &jac).unwrap();
        let ep = Epoch::new(pix, Some(&psf), 0).unwrap();
        (GaussModel::new(vec![ep], 1, None), x)
    }

    /// Known answer: the exact pixel sums of the full evaluation. The closed-form `JᵀJ` agrees
    /// to 1e-6 of the diagonal scale (aliasing ~exp(−π²σ²) with σ ≈ 2.3 px here), and the fast
    /// χ² and S/N sums equal the full ones to 1e-8 relative and the gradient to 1e-7 (a
    /// difference of residual-weighted sums, so it magnifies the model's error): the cheap pass
    /// takes `E` from the multiplicative recurrence (exact to ~1e-12), the full evaluation from
    /// the table exp (relative error ≤ 5e-9 per pixel); measured 1.5e-9 and 4e-8.
    #[test]
    fn closed_form_matches_pixel_sum() {
        let (mut m, x0) = setup(0.5);
        for x in [x0, [0.05, 0.01, 0.1, -0.15, 0.5, 760.0]] {
            let (mut af, mut bf) = (vec![0.0; 36], vec![0.0; 6]);
            let (mut ac, mut bc) = (vec![0.0; 36], vec![0.0; 6]);
            m.fast = false;
            let cf = m.eval(&x, &mut af, &mut bf).unwrap();
            m.fast = true;
            let cc = m.eval(&x, &mut ac, &mut bc).unwrap();
            assert_eq!(m.fast_evals, 1, "the closed form was not used");
            m.fast_evals = 0;
            assert!((cf - cc).abs() < 1e-8 * cf.abs(), "chi2 {cf} vs {cc}");
            // the S/N sums from the cheap pass equal the full ones
            m.fast = false;
            let full = m.pixel_sums(&x).unwrap();
            m.fast = true;
            let fast = m.pixel_sums(&x).unwrap();
            assert_eq!(m.fast_evals, 1, "pixel_sums did not use the cheap pass");
            m.fast_evals = 0;
            for (e, g) in [(full.0, fast.0), (full.1, fast.1), (full.2, fast.2)] {
                assert!(
                    (e - g).abs() < 1e-8 * e.abs(),
                    "pixel sums {full:?} vs {fast:?}"
                );
            }
            for p in 0..6 {
                let scale = (af[p * 6 + p] * af[p * 6 + p]).sqrt().max(1e-300);
                assert!(
                    (bf[p] - bc[p]).abs() < 1e-7 * (bf[p].abs() + scale.sqrt()),
                    "b[{p}] {} vs {}",
                    bf[p],
                    bc[p]
                );
                for q in 0..6 {
                    let s = (af[p * 6 + p] * af[q * 6 + q]).sqrt();
                    let (e, g) = (af[p * 6 + q], ac[p * 6 + q]);
                    assert!((e - g).abs() < 1e-6 * s, "A[{p}][{q}] exact {e} closed {g}");
                }
            }
        }
    }

    /// Known answer: the minimum. With the tight stopping rule, LM from the same start lands on
    /// the same point with the closed-form `JᵀJ` as with the exact one (to 1e-6 of the errors),
    /// and the covariances agree to 1e-6 relative.
    #[test]
    fn same_minimum_and_covariance_as_full_sums() {
        use super::super::gauss::finish;
        use super::super::lm::{LmConfig, levmar};
        let x0 = [0.0, 0.0, 0.0, 0.0, 0.3, 700.0];
        let mut fits = Vec::new();
        for fast in [false, true] {
            let (mut m, _) = setup(2.0);
            m.fast = fast;
            let out = levmar(&mut m, &x0, &LmConfig::tight());
            assert_eq!(fast, m.fast_evals > 0);
            fits.push(finish(&mut m, out, crate::row::flags::GAL_FAILURE));
        }
        let (e, f) = (&fits[0], &fits[1]);
        assert_eq!((e.flags, f.flags), (0, 0));
        for p in 0..6 {
            let sig = e.cov[p * 6 + p].sqrt();
            assert!(
                (e.pars[p] - f.pars[p]).abs() < 1e-6 * sig,
                "par {p}: {} vs {} (σ {sig})",
                e.pars[p],
                f.pars[p]
            );
            for q in 0..6 {
                let s = (e.cov[p * 6 + p] * e.cov[q * 6 + q]).sqrt();
                assert!((e.cov[p * 6 + q] - f.cov[p * 6 + q]).abs() < 1e-6 * s);
            }
        }
        assert!((e.s2n - f.s2n).abs() < 1e-9 * e.s2n, "{} {}", e.s2n, f.s2n);
    }

    /// The AVX2 kernel gives the portable kernel's sums bit for bit (full rows, odd-width boxes
    /// with tails, pixels beyond the χ² cut).
    #[test]
    fn avx2_sums_equal_portable_sums() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::arch::is_x86_feature_detected!("avx2") {
                eprintln!("SKIPPED: no AVX2 on this CPU");
                return;
            }
            let (m, _) = setup(0.5);
            let pix = &m.epochs[0].pix;
            let c = test_comp();
            let fe = FastExp::new();
            for b in [pbox(0, 48, 0, 50), pbox(3, 41, 5, 44), pbox(10, 12, 7, 10)] {
                // table exp, and the multiplicative E
                let rows = ExpRows::new(pix, b, &c, &RowStep::new(&c, pix.col_step));
                assert!(rows.is_some());
                for rows in [None, rows] {
                    let g = grad_generic(pix, b, &c, fe, 800.0, 0.7, rows);
                    // SAFETY: AVX2 checked above.
                    let a = unsafe { grad_avx2(pix, b, &c, fe, 800.0, 0.7, rows) };
                    assert_eq!(g.dchi2.to_bits(), a.dchi2.to_bits(), "{b:?}");
                    for k in 0..6 {
                        assert_eq!(g.s[k].to_bits(), a.s[k].to_bits(), "{b:?} s[{k}]");
                    }
                    assert!(g.s[0] != 0.0);
                }
            }
        }
    }

    /// The multiplicative `E` (ExpRows) gives the sums of a direct pixel loop with the exact
    /// exp and the same χ² cut to 1e-11 relative, and the table-exp sums to 1e-8 (the table's
    /// own accuracy); a box whose corner is beyond `H_MAX_REC` falls back to the table.
    #[test]
    fn multiplicative_exp_matches_direct_sums() {
        let (m, _) = setup(0.5);
        let pix = &m.epochs[0].pix;
        let c = test_comp();
        let fe = FastExp::new();
        let (flux, w) = (800.0, 0.7);
        for b in [pbox(0, 48, 0, 50), pbox(3, 41, 5, 44), pbox(10, 11, 7, 10)] {
            let k = RowStep::new(&c, pix.col_step);
            let rows = ExpRows::new(pix, b, &c, &k).expect("small h");
            let rec = grad_generic(pix, b, &c, fe, flux, w, Some(rows));
            let tab = grad_generic(pix, b, &c, fe, flux, w, None);
            // direct: positions from the pixels, exact exp
            let mut acc = [0.0f64; 7];
            for r in b.r0..b.r1 {
                for col in b.c0..b.c1 {
                    let i = pix.row_start[r] + col;
                    let (dv, du) = (pix.v[i] - c.cv, pix.u[i] - c.cu);
                    let (av, au) = (c.ivv * dv + c.ivu * du, c.ivu * dv + c.iuu * du);
                    let h = 0.5 * (dv * av + du * au);
                    let e = if h < 0.5 * CHI2_MAX { (-h).exp() } else { 0.0 };
                    let mm = flux * c.norm * e;
                    let diff = mm - pix.d[i];
                    acc[0] += mm * (diff - pix.d[i]);
                    let rho = diff * e;
                    let t = [
                        rho,
                        rho * av,
                        rho * au,
                        rho * av * av,
                        rho * av * au,
                        rho * au * au,
                    ];
                    for (a, v) in acc[1..].iter_mut().zip(t) {
                        *a += v;
                    }
                }
            }
            let scale: f64 = acc.iter().map(|v| v.abs()).fold(0.0, f64::max);
            let want_chi = w * acc[0];
            let near = |x: f64, y: f64, tol: f64| (x - y).abs() <= tol * (w * scale).max(1e-300);
            assert!(
                near(rec.dchi2, want_chi, 1e-11),
                "{b:?}: {} vs {want_chi}",
                rec.dchi2
            );
            assert!(near(tab.dchi2, want_chi, 1e-8), "{b:?}");
            for kk in 0..6 {
                let want = w * c.norm * acc[kk + 1];
                let sc = w * c.norm * scale;
                assert!(
                    (rec.s[kk] - want).abs() <= 1e-11 * sc,
                    "{b:?} s[{kk}]: {} vs {want}",
                    rec.s[kk]
                );
                assert!((tab.s[kk] - want).abs() <= 1e-8 * sc, "{b:?} s[{kk}]");
            }
        }
        // a very narrow Gaussian: h at the corners far beyond H_MAX_REC
        let narrow = Comp {
            ivv: 5e4,
            iuu: 5e4,
            ivu: 0.0,
            ..c
        };
        let b = pbox(0, 48, 0, 50);
        assert!(ExpRows::new(pix, b, &narrow, &RowStep::new(&narrow, pix.col_step)).is_none());
    }

    /// Between 2σ and 3σ from an edge the closed form steers steps but is not used for the
    /// covariance; nearer, it is not used at all.
    #[test]
    fn near_edge_covariance_is_exact() {
        let (mut m, x) = setup(0.5);
        m.fast = true;
        assert!(m.normal_is_cov_grade(&x));
        // σ ≈ 4.5 px; a centre 2.5σ from the first row's outer edge
        let pix = &m.epochs[0].pix;
        let (rc, _) = pix.pixel_of(x[0], x[1]);
        let xe = [
            x[0] - (rc + 0.5 - 2.5 * 4.5) * 0.11 * 1.02,
            x[1],
            x[2],
            x[3],
            x[4],
            x[5],
        ];
        let (mut a, mut b) = (vec![0.0; 36], vec![0.0; 6]);
        m.eval(&xe, &mut a, &mut b).unwrap();
        assert_eq!(m.fast_evals, 1);
        assert!(!m.normal_is_cov_grade(&xe));
    }

    /// Known answer: the moment-based exact `JᵀJ` ([`exact_normal`], through `eval` with
    /// `exact_normal` on) equals the full pixel sum (21 products per pixel, positions read from
    /// the pixel arrays) to 1e-8 of each entry's scale (the moment pass takes `E` from the
    /// multiplicative recurrence, the full sum from the table exp, whose relative error is
    /// ≤ 5e-9: measured 1.7e-9), in the interior and 2.5σ and 1.5σ from an edge; at 2.5σ the
    /// closed form that steers the steps there is off by more than 1e-5.
    #[test]
    fn exact_normal_matches_full_sum() {
        let (mut m, x) = setup(0.5);
        let (rc, _) = m.epochs[0].pix.pixel_of(x[0], x[1]);
        let at = |k: f64| {
            let mut xe = x;
            xe[0] = x[0] - (rc + 0.5 - k * 4.5) * 0.11 * 1.02;
            xe
        };
        for (xx, edge) in [(x, None), (at(2.5), Some(2.5)), (at(1.5), Some(1.5))] {
            let eval = |m: &mut GaussModel, fast: bool, exact: bool| {
                let (mut a, mut b) = (vec![0.0; 36], vec![0.0; 6]);
                m.fast = fast;
                m.exact_normal = exact;
                m.fast_evals = 0;
                m.eval(&xx, &mut a, &mut b).unwrap();
                (a, m.fast_evals)
            };
            let (full, _) = eval(&mut m, false, false);
            let (ex, n_ex) = eval(&mut m, true, true);
            let (cf, n_cf) = eval(&mut m, true, false);
            assert_eq!(n_ex, 1, "the moment pass ran");
            let scale = |p: usize, q: usize| (full[p * 6 + p] * full[q * 6 + q]).sqrt();
            let mut worst_cf: f64 = 0.0;
            for p in 0..6 {
                for q in 0..6 {
                    let f = full[p * 6 + q];
                    assert!(
                        (ex[p * 6 + q] - f).abs() < 1e-8 * scale(p, q),
                        "edge {edge:?} [{p}][{q}]: {} vs {f}",
                        ex[p * 6 + q]
                    );
                    worst_cf = worst_cf.max((cf[p * 6 + q] - f).abs() / scale(p, q));
                }
            }
            if edge == Some(2.5) {
                assert_eq!(n_cf, 1);
                assert!(worst_cf > 1e-5, "closed form off by only {worst_cf:e}");
            }
        }
    }

    /// A stamp edge within 2σ or an undersampled Gaussian falls back to the full sum.
    #[test]
    fn fallback_when_not_applicable() {
        let (mut m, x) = setup(0.5);
        let (mut a, mut b) = (vec![0.0; 36], vec![0.0; 6]);
        m.fast = true;
        // centre near the stamp corner
        let xc = [2.2, 2.4, x[2], x[3], x[4], x[5]];
        m.eval(&xc, &mut a, &mut b).unwrap();
        // tiny object: σ below one pixel (T_psf ≈ 0.05 arcsec² gives σ ≈ 1.4 px, so shrink)
        let (mut m2, _) = setup(0.5);
        m2.fast = true;
        m2.epochs[0].psf[0].irr = 1e-4;
        m2.epochs[0].psf[0].icc = 1e-4;
        m2.epochs[0].psf[0].irc = 0.0;
        m2.eval(&[0.0, 0.0, 0.0, 0.0, 0.002, 800.0], &mut a, &mut b)
            .unwrap();
        assert_eq!((m.fast_evals, m2.fast_evals), (0, 0));
        // and a good point does use it
        m.eval(&x, &mut a, &mut b).unwrap();
        assert_eq!(m.fast_evals, 1);
    }
}
