//! MINPACK's `lmder` termination and trust-region logic on the normal equations
//! (`measure.convergence = "minpack"`): the algorithm ngmix's LM fitter runs through scipy's
//! `leastsq`, so that "ngmix's tolerances" mean exactly what they mean there.
//!
//! # The mapping
//! MINPACK works with a QR factorisation of the Jacobian `J`; every quantity it needs is a
//! function of `JᵀJ = A`, `Jᵀf = b` and `‖f‖`, which our [`NormalProblem`] provides:
//!
//! | MINPACK (`lmder.f`, `lmpar.f`) | here |
//! |---|---|
//! | column norms of `J` (`acnorm`) | `sqrt(A_jj)` |
//! | scaling `diag` (mode 1: running max of the column norms, 1 where a column is 0) | the same |
//! | `‖R⁻ᵀ w‖²` (Newton correction of the LM parameter in `lmpar`) | `wᵀ (A + par D²)⁻¹ w` by Cholesky |
//! | Gauss–Newton step `R⁻¹ Qᵀ f` | `A⁻¹ b` by Cholesky |
//! | `‖J p‖` (predicted reduction) | `sqrt(pᵀ A p)` |
//! | `gnorm` (cosine of `f` and the columns of `J`) | `max_j |b_j| / (‖f‖ sqrt(A_jj))` |
//! | a residual of `LOWVAL` (ngmix: the model left its domain) | `‖f‖ = ∞` (the step is rejected with `delta × 0.1`) |
//!
//! The steps, the trust radius `delta` and the parameter `par` then follow `lmder`/`lmpar`
//! exactly: initial `delta = factor·‖D x₀‖` with factor 100, `lmpar`'s ≤ 10 Newton iterations
//! to `|‖Dp‖ − delta| ≤ 0.1 delta`, the ratio thresholds 1e-4 / 0.25 / 0.75, and the tests after
//! **every** trial step, accepted or not: `info = 1` (|actred| ≤ ftol, prered ≤ ftol and
//! ratio ≤ 2), `2` (`delta ≤ xtol·‖Dx‖`), `3` (both), `4` (`gnorm ≤ gtol`; gtol = 0 as in
//! ngmix, so only an exactly zero gradient), `5` (maxfev), `6`–`8` (tolerances below machine
//! precision). ngmix flags `ier > 4`; so do we ([`LmStatus::MaxFev`] for 5, [`LmStatus::Stalled`]
//! for 6–8).
//!
//! Known deviations, all in floating-point detail: normal equations square the condition number
//! (the fits here have 6–8 well-scaled parameters, so this costs digits far below the
//! tolerances), and a rank-deficient `A` (Cholesky fails at `par = 0`) skips `lmpar`'s
//! Gauss–Newton test and lower bound instead of using MINPACK's truncated QR solution. The test
//! `matches_scipy_leastsq` compares the number of evaluations, the return code and the solution
//! with scipy's `leastsq` on five problems at six tolerance settings
//! (`shared/tests/data/minpack/leastsq_reference.txt`, made by `scripts/minpack_reference.py`).

use super::lm::{LmOutcome, LmStatus, NormalProblem, cholesky_solve};

/// MINPACK's machine precision and smallest positive number.
const EPSMCH: f64 = f64::EPSILON;
const DWARF: f64 = f64::MIN_POSITIVE;
/// `lmder`'s `factor` (ngmix and scipy use 100).
const FACTOR: f64 = 100.0;

/// MINPACK return code of the last [`lmder`] run (0 before termination), for diagnostics.
pub(crate) type Info = u8;

fn dnorm(d: &[f64], x: &[f64]) -> f64 {
    d.iter()
        .zip(x)
        .map(|(d, x)| (d * x) * (d * x))
        .sum::<f64>()
        .sqrt()
}

/// Scratch of `lmpar`.
struct Par {
    n: usize,
    m: Vec<f64>,
    w: Vec<f64>,
    y: Vec<f64>,
}

impl Par {
    fn new(n: usize) -> Self {
        Par {
            n,
            m: vec![0.0; n * n],
            w: vec![0.0; n],
            y: vec![0.0; n],
        }
    }

    /// `p = −(A + par D²)⁻¹ b`; false if not positive definite.
    fn step(&mut self, a: &[f64], b: &[f64], d: &[f64], par: f64, p: &mut [f64]) -> bool {
        let n = self.n;
        self.m.copy_from_slice(a);
        for i in 0..n {
            self.m[i * n + i] += par * d[i] * d[i];
            p[i] = -b[i];
        }
        cholesky_solve(&mut self.m, p, n)
    }

    /// `wᵀ (A + par D²)⁻¹ w` with `w = D (D p) / ‖D p‖` (the squared norm MINPACK takes of
    /// `R⁻ᵀ w`); `None` if the matrix is not positive definite.
    fn correction_norm2(&mut self, a: &[f64], d: &[f64], par: f64, p: &[f64]) -> Option<f64> {
        let n = self.n;
        let dx = dnorm(d, p);
        for i in 0..n {
            self.w[i] = d[i] * (d[i] * p[i]) / dx;
        }
        self.m.copy_from_slice(a);
        for (i, di) in d.iter().enumerate() {
            self.m[i * n + i] += par * di * di;
        }
        self.y.copy_from_slice(&self.w);
        if !cholesky_solve(&mut self.m, &mut self.y, n) {
            return None;
        }
        Some(self.w.iter().zip(&self.y).map(|(w, y)| w * y).sum())
    }

    /// MINPACK `lmpar`: the LM parameter `par ≥ 0` whose step `p` has `‖Dp‖` within 10 % of
    /// `delta` (or `par = 0` when the Gauss–Newton step is already inside 1.1 `delta`).
    /// Returns `(par, ok)`; `ok = false` if no step could be solved for (non-finite input).
    fn lmpar(
        &mut self,
        a: &[f64],
        b: &[f64],
        d: &[f64],
        delta: f64,
        par0: f64,
        p: &mut [f64],
    ) -> (f64, bool) {
        // the Gauss–Newton step is the damped step at par = 0
        let full_rank = self.step(a, b, d, 0.0, p) && p.iter().all(|v| v.is_finite());
        let mut fp = f64::INFINITY;
        let mut parl = 0.0;
        if full_rank {
            let dxnorm = dnorm(d, p);
            fp = dxnorm - delta;
            if fp <= 0.1 * delta {
                return (0.0, true);
            }
            if let Some(t2) = self.correction_norm2(a, d, 0.0, p) {
                parl = fp / (delta * t2);
            }
        }
        let gnorm = b
            .iter()
            .zip(d)
            .map(|(b, d)| (b / d) * (b / d))
            .sum::<f64>()
            .sqrt();
        let mut paru = gnorm / delta;
        if paru == 0.0 {
            paru = DWARF / delta.min(0.1);
        }
        let mut par = par0.max(parl).min(paru);
        if par == 0.0 {
            par = if full_rank {
                gnorm / dnorm(d, p)
            } else {
                gnorm / delta
            };
        }
        let mut iter = 0;
        loop {
            iter += 1;
            if par == 0.0 {
                par = DWARF.max(0.001 * paru);
            }
            if !self.step(a, b, d, par, p) {
                return (par, false);
            }
            let dxnorm = dnorm(d, p);
            let temp = fp;
            fp = dxnorm - delta;
            if fp.abs() <= 0.1 * delta || (parl == 0.0 && fp <= temp && temp < 0.0) || iter == 10 {
                return (par, true);
            }
            let Some(t2) = self.correction_norm2(a, d, par, p) else {
                return (par, false);
            };
            let parc = fp / (delta * t2);
            if fp > 0.0 {
                parl = parl.max(par);
            }
            if fp < 0.0 {
                paru = paru.min(par);
            }
            par = parl.max(par + parc);
        }
    }
}

/// MINPACK `lmder` from `x0` with `gtol = 0`, `factor = 100` and mode-1 scaling. Returns the
/// outcome and the MINPACK return code (`info`, 1–8; 0 for a bad start).
pub(crate) fn lmder<P: NormalProblem>(
    prob: &mut P,
    x0: &[f64],
    ftol: f64,
    xtol: f64,
    maxfev: u32,
) -> (LmOutcome, Info) {
    let n = prob.npar();
    let mut x = x0.to_vec();
    let mut a = vec![0.0; n * n];
    let mut b = vec![0.0; n];
    let mut nfev = 1u32;
    let Some(mut chi2) = prob.eval(&x, &mut a, &mut b) else {
        let out = LmOutcome {
            x,
            a,
            b,
            chi2: f64::NAN,
            nfev,
            status: LmStatus::BadStart,
        };
        return (out, 0);
    };
    let done = |x: Vec<f64>, a: Vec<f64>, b: Vec<f64>, chi2: f64, nfev: u32, info: Info| {
        let status = match info {
            1..=4 => LmStatus::Converged,
            5 => LmStatus::MaxFev,
            _ => LmStatus::Stalled,
        };
        (
            LmOutcome {
                x,
                a,
                b,
                chi2,
                nfev,
                status,
            },
            info,
        )
    };
    let mut fnorm = chi2.sqrt();
    let mut diag = vec![0.0; n];
    let mut xt = vec![0.0; n];
    let mut at = vec![0.0; n * n];
    let mut bt = vec![0.0; n];
    let mut p = vec![0.0; n];
    let mut lp = Par::new(n);
    let mut par = 0.0;
    let mut delta = 0.0;
    let mut xnorm = 0.0;
    let mut iter = 1u32;
    loop {
        let colnorm: Vec<f64> = (0..n).map(|j| a[j * n + j].max(0.0).sqrt()).collect();
        if iter == 1 {
            for j in 0..n {
                diag[j] = if colnorm[j] == 0.0 { 1.0 } else { colnorm[j] };
            }
            xnorm = dnorm(&diag, &x);
            delta = FACTOR * xnorm;
            if delta == 0.0 {
                delta = FACTOR;
            }
        }
        let mut gnorm: f64 = 0.0;
        if fnorm != 0.0 {
            for j in 0..n {
                if colnorm[j] != 0.0 {
                    gnorm = gnorm.max((b[j] / (fnorm * colnorm[j])).abs());
                }
            }
        }
        if gnorm <= 0.0 {
            return done(x, a, b, chi2, nfev, 4);
        }
        for j in 0..n {
            diag[j] = diag[j].max(colnorm[j]);
        }
        loop {
            let (new_par, ok) = lp.lmpar(&a, &b, &diag, delta, par, &mut p);
            par = new_par;
            if !ok {
                // MINPACK cannot meet this (non-finite normal equations); ngmix would flag it
                return done(x, a, b, chi2, nfev, 8);
            }
            let pnorm = dnorm(&diag, &p);
            if iter == 1 {
                delta = delta.min(pnorm);
            }
            for i in 0..n {
                xt[i] = x[i] + p[i];
            }
            nfev += 1;
            let trial = prob.eval(&xt, &mut at, &mut bt);
            let fnorm1 = match trial {
                Some(c2) if c2.is_finite() => c2.sqrt(),
                _ => f64::INFINITY,
            };
            let actred = if 0.1 * fnorm1 < fnorm {
                1.0 - (fnorm1 / fnorm) * (fnorm1 / fnorm)
            } else {
                -1.0
            };
            let mut jp2 = 0.0;
            for i in 0..n {
                let mut s = 0.0;
                for j in 0..n {
                    s += a[i * n + j] * p[j];
                }
                jp2 += p[i] * s;
            }
            let temp1 = jp2.max(0.0).sqrt() / fnorm;
            let temp2 = par.sqrt() * pnorm / fnorm;
            let prered = temp1 * temp1 + temp2 * temp2 / 0.5;
            let dirder = -(temp1 * temp1 + temp2 * temp2);
            let ratio = if prered != 0.0 { actred / prered } else { 0.0 };
            if ratio <= 0.25 {
                let mut temp = if actred >= 0.0 {
                    0.5
                } else {
                    0.5 * dirder / (dirder + 0.5 * actred)
                };
                if 0.1 * fnorm1 >= fnorm || temp < 0.1 {
                    temp = 0.1;
                }
                delta = temp * delta.min(pnorm / 0.1);
                par /= temp;
            } else if par == 0.0 || ratio >= 0.75 {
                delta = pnorm / 0.5;
                par *= 0.5;
            }
            let accepted = ratio >= 1e-4;
            if accepted {
                std::mem::swap(&mut x, &mut xt);
                std::mem::swap(&mut a, &mut at);
                std::mem::swap(&mut b, &mut bt);
                chi2 = fnorm1 * fnorm1;
                if let Some(c2) = trial {
                    chi2 = c2;
                }
                fnorm = fnorm1;
                xnorm = dnorm(&diag, &x);
                iter += 1;
            }
            let mut info = 0;
            if actred.abs() <= ftol && prered <= ftol && 0.5 * ratio <= 1.0 {
                info = 1;
            }
            if delta <= xtol * xnorm {
                info = if info == 1 { 3 } else { 2 };
            }
            if info != 0 {
                return done(x, a, b, chi2, nfev, info);
            }
            if nfev >= maxfev {
                return done(x, a, b, chi2, nfev, 5);
            }
            if actred.abs() <= EPSMCH && prered <= EPSMCH && 0.5 * ratio <= 1.0 {
                return done(x, a, b, chi2, nfev, 6);
            }
            if delta <= EPSMCH * xnorm {
                return done(x, a, b, chi2, nfev, 7);
            }
            if gnorm <= EPSMCH {
                return done(x, a, b, chi2, nfev, 8);
            }
            if accepted {
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Residuals and Jacobian of a least-squares test problem.
    type ResJac = fn(&[f64]) -> (Vec<f64>, Vec<Vec<f64>>);

    struct Problem {
        n: usize,
        f: ResJac,
    }

    impl NormalProblem for Problem {
        fn npar(&self) -> usize {
            self.n
        }
        fn eval(&mut self, x: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64> {
            let (r, j) = (self.f)(x);
            let n = self.n;
            for p in 0..n {
                b[p] = r.iter().zip(&j).map(|(r, row)| row[p] * r).sum();
                for q in 0..n {
                    a[p * n + q] = j.iter().map(|row| row[p] * row[q]).sum();
                }
            }
            let c2: f64 = r.iter().map(|v| v * v).sum();
            c2.is_finite().then_some(c2)
        }
    }

    fn rosenbrock(x: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
        (
            vec![10.0 * (x[1] - x[0] * x[0]), 1.0 - x[0]],
            vec![vec![-20.0 * x[0], 10.0], vec![-1.0, 0.0]],
        )
    }

    fn freudenstein_roth(x: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
        let y = x[1];
        (
            vec![
                -13.0 + x[0] + ((5.0 - y) * y - 2.0) * y,
                -29.0 + x[0] + ((y + 1.0) * y - 14.0) * y,
            ],
            vec![
                vec![1.0, 10.0 * y - 3.0 * y * y - 2.0],
                vec![1.0, 3.0 * y * y + 2.0 * y - 14.0],
            ],
        )
    }

    const BARD_Y: [f64; 15] = [
        0.14, 0.18, 0.22, 0.25, 0.29, 0.32, 0.35, 0.39, 0.37, 0.58, 0.73, 0.96, 1.34, 2.10, 4.39,
    ];

    fn bard(x: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
        let (mut r, mut j) = (Vec::new(), Vec::new());
        for (k, y) in BARD_Y.iter().enumerate() {
            let u = (k + 1) as f64;
            let v = 16.0 - u;
            let w = u.min(v);
            let den = v * x[1] + w * x[2];
            r.push(y - (x[0] + u / den));
            j.push(vec![-1.0, u * v / (den * den), u * w / (den * den)]);
        }
        (r, j)
    }

    fn box3d(x: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
        let (mut r, mut j) = (Vec::new(), Vec::new());
        for k in 1..=10 {
            let t = 0.1 * k as f64;
            let c = (-t).exp() - (-10.0 * t).exp();
            r.push((-t * x[0]).exp() - (-t * x[1]).exp() - x[2] * c);
            j.push(vec![-t * (-t * x[0]).exp(), t * (-t * x[1]).exp(), -c]);
        }
        (r, j)
    }

    fn blob(x: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
        let model = |x: &[f64], r: f64, c: f64| {
            x[3] * (-((r - x[0]).powi(2) + (c - x[1]).powi(2)) / (2.0 * x[2] * x[2])).exp()
        };
        let truth = [7.3, 6.8, 2.1, 1.0];
        let (mut res, mut jac) = (Vec::new(), Vec::new());
        for ri in 0..15 {
            for ci in 0..15 {
                let (r, c) = (ri as f64, ci as f64);
                let noise = 0.02 * (1.7 * r + 0.3 * c + 0.11 * r * c).sin();
                let data = model(&truth, r, c) + noise;
                let e = (-((r - x[0]).powi(2) + (c - x[1]).powi(2)) / (2.0 * x[2] * x[2])).exp();
                let d2 = (r - x[0]).powi(2) + (c - x[1]).powi(2);
                res.push(model(x, r, c) - data);
                jac.push(vec![
                    x[3] * e * (r - x[0]) / (x[2] * x[2]),
                    x[3] * e * (c - x[1]) / (x[2] * x[2]),
                    x[3] * e * d2 / (x[2] * x[2] * x[2]),
                    e,
                ]);
            }
        }
        (res, jac)
    }

    fn problem(name: &str) -> (Problem, Vec<f64>) {
        match name {
            "rosenbrock" => (
                Problem {
                    n: 2,
                    f: rosenbrock,
                },
                vec![-1.2, 1.0],
            ),
            "freudenstein_roth" => (
                Problem {
                    n: 2,
                    f: freudenstein_roth,
                },
                vec![0.5, -2.0],
            ),
            "bard" => (Problem { n: 3, f: bard }, vec![1.0, 1.0, 1.0]),
            "box3d" => (Problem { n: 3, f: box3d }, vec![0.0, 10.0, 20.0]),
            "blob" => (Problem { n: 4, f: blob }, vec![7.0, 7.0, 1.5, 0.8]),
            other => panic!("unknown problem {other}"),
        }
    }

    /// Every case of `leastsq_reference.txt` (scipy 1.17.1 `leastsq`, i.e. MINPACK `lmder`):
    /// the same return code and number of function evaluations, and the solution to 1e-9
    /// relative or to `xtol`, whichever is looser (exact arithmetic would give the same path;
    /// normal equations and QR differ in rounding only). The cases cover return codes 1, 2, 3,
    /// 4, 5 and 7.
    #[test]
    fn matches_scipy_leastsq() {
        let text = include_str!("../../tests/data/minpack/leastsq_reference.txt");
        let mut cases = 0;
        let mut codes = std::collections::BTreeSet::new();
        for line in text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.is_empty())
        {
            let t: Vec<&str> = line.split_whitespace().collect();
            let (ftol, xtol): (f64, f64) = (t[1].parse().unwrap(), t[2].parse().unwrap());
            let maxfev: u32 = t[3].parse().unwrap();
            let ier: u8 = t[4].parse().unwrap();
            let nfev: u32 = t[5].parse().unwrap();
            let want: Vec<f64> = t[6..].iter().map(|v| v.parse().unwrap()).collect();
            let (mut prob, x0) = problem(t[0]);
            let (out, info) = lmder(&mut prob, &x0, ftol, xtol, maxfev);
            if matches!(ier, 4 | 6 | 7 | 8) {
                // exits decided by exact zeros or machine precision (zero-residual problems):
                // QR and the normal equations reach them one rounding step apart. ier 4
                // (gnorm = 0: QR lands on an exactly zero Rosenbrock residual) then ends on
                // xtol one step later.
                assert!(
                    info == ier || (ier == 4 && info == 2),
                    "{line}: info {info}"
                );
                assert!(out.nfev.abs_diff(nfev) <= 1, "{line}: nfev {}", out.nfev);
            } else {
                assert_eq!(info, ier, "{line}: info {info}, nfev {}", out.nfev);
                assert_eq!(out.nfev, nfev, "{line}: nfev");
            }
            // rounding differences grow along long paths; a path that ends on the xtol test
            // has x only to xtol anyway
            let tol = xtol.max(1e-9);
            for (g, w) in out.x.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= tol * w.abs().max(1.0),
                    "{line}: x {:?}",
                    out.x
                );
            }
            codes.insert(info);
            cases += 1;
        }
        assert_eq!(cases, 30);
        assert!(codes.len() >= 6, "{codes:?}");
    }

    /// A problem whose every trial point is outside the domain (ngmix's LOWVAL residuals):
    /// MINPACK shrinks the trust radius by 10× per rejected step until `delta ≤ xtol·‖Dx‖`
    /// (info 2, a converged exit in MINPACK and ngmix) — the starting point comes back.
    #[test]
    fn rejected_steps_end_on_the_trust_radius() {
        struct Wall;
        impl NormalProblem for Wall {
            fn npar(&self) -> usize {
                1
            }
            fn eval(&mut self, x: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64> {
                a[0] = 1.0;
                b[0] = x[0] - 3.0;
                (x[0] == 1.0).then_some((x[0] - 3.0) * (x[0] - 3.0))
            }
        }
        let (out, info) = lmder(&mut Wall, &[1.0], 1e-5, 1e-5, 4000);
        assert_eq!(info, 2);
        assert_eq!(out.x, vec![1.0]);
        // delta starts at min(100, |step| = 2) and falls by 10 per evaluation to ≤ 1e-5
        assert_eq!(out.nfev, 1 + 6);
    }
}
