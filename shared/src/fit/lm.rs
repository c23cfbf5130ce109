//! A small dense Levenberg–Marquardt solver in the MINPACK spirit, working on the normal
//! equations.
//!
//! The problem supplies, at a parameter vector `x`, the sum of squared residuals `χ² = Σ r²`
//! together with `A = JᵀJ` and `b = Jᵀr` (accumulated pixel by pixel, so the Jacobian is never
//! stored). Each iteration solves `(A + λ·diag(D)) δ = −b` by Cholesky, where `D` holds the
//! running maximum of `diag(A)` (MINPACK's column-norm scaling). A step is accepted when it
//! lowers χ²; λ follows Nielsen's rule (`λ·max(1/3, 1 − (2ρ − 1)³)` on success, `λ·ν`, `ν·2` on
//! failure), where ρ is the ratio of actual to predicted reduction. A point where the problem
//! reports a range error (a flat prior violated, |g| ≥ 1, a singular Gaussian) is a rejected
//! step, as ngmix's `LOWVAL` residuals are for MINPACK.
//!
//! Convergence, two modes:
//! * [`LmConfig::ngmix`] (MINPACK `ftol`/`xtol` semantics): either both the actual and predicted
//!   relative reductions of χ² are ≤ `ftol`, or the scaled step `‖Dδ‖` is ≤ `xtol·‖Dx‖`, or
//!   `χ² = 0` / the gradient vanishes. With noise these tests stop far from the minimum in units
//!   of the parameter errors (a relative χ² change of 1e-5 of χ² ≈ npix is a Δχ² of ~0.04), so
//!   where the fit starts matters at the 1e-2 level in g.
//! * [`LmConfig::tight`] (galaxy fits with `measure.convergence = "tight"`): converged when the
//!   Newton decrement `bᵀA⁻¹b` (the χ² reduction the undamped Gauss–Newton step predicts, i.e.
//!   the squared distance to the minimum in units of the parameter errors) is ≤ `dtol`. With
//!   `dtol = 1e-14` the point is within 1e-7 σ of a minimum. Where χ² is smooth that is the
//!   minimum whatever the start; the galaxy model's χ² < 25 cut makes it non-smooth, and on
//!   1e5 noisy objects 17 % of the shapes differ by more than 1e-4 σ between two step rules
//!   with this test (`campaigns/exp-secant.toml`). When a step
//!   is rejected at a point whose decrement is already below `1e4·dtol` (χ² cannot resolve the
//!   remaining reduction), that point (within 1e-5 σ) is returned as converged.
//!
//! The number of function evaluations is capped at `maxfev`.

/// A least-squares problem evaluated through its normal equations.
pub(crate) trait NormalProblem {
    /// Number of parameters.
    fn npar(&self) -> usize;
    /// At `x`, fill `a` (row-major `npar²`, symmetric) with `JᵀJ` and `b` with `Jᵀr` and return
    /// `Σ r²`; `None` if `x` is outside the model's domain.
    fn eval(&mut self, x: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64>;
}

/// LM settings.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LmConfig {
    /// Relative χ² reduction tolerance.
    pub ftol: f64,
    /// Relative step tolerance.
    pub xtol: f64,
    /// Maximum number of function evaluations.
    pub maxfev: u32,
    /// Newton-decrement tolerance (χ² units); 0 disables the test.
    pub dtol: f64,
    /// Tight mode only: once the Newton decrement is ≤ [`SECANT_FROM`], add to `JᵀJ` a
    /// structured-secant estimate `S` of the residual curvature `Σ r ∇²r` (Dennis, Gay &
    /// Welsch's update, as in NL2SOL, from the accepted steps), so that the steps become quasi-Newton
    /// and converge superlinearly where Gauss–Newton converges linearly (noisy data). The
    /// stopping test is unchanged (the Gauss–Newton decrement).
    pub secant: bool,
}

/// The Newton decrement below which [`LmConfig::secant`] starts: within 0.1 σ of the minimum,
/// where the quadratic model holds for a smooth χ² (for the galaxy model, whose χ² < 25 cut
/// makes χ² non-smooth, a small fraction of fits still ends elsewhere: `fit::Convergence`).
pub(crate) const SECANT_FROM: f64 = 1e-2;

impl Default for LmConfig {
    /// [`LmConfig::ngmix`].
    fn default() -> Self {
        Self::ngmix()
    }
}

impl LmConfig {
    /// ngmix `DEFAULT_LM_PARS`: maxfev 4000, ftol = xtol = 1e-5.
    pub fn ngmix() -> Self {
        Self {
            ftol: 1e-5,
            xtol: 1e-5,
            maxfev: 4000,
            dtol: 0.0,
            secant: false,
        }
    }

    /// Converged at a Newton decrement ≤ 1e-14 (see the module docs); `ftol`/`xtol` only act as
    /// the floating-point floor.
    pub fn tight() -> Self {
        Self {
            ftol: 0.0,
            xtol: 1e-13,
            maxfev: 4000,
            dtol: 1e-14,
            secant: false,
        }
    }

    /// [`LmConfig::tight`] with the structured-secant steps ([`LmConfig::secant`]).
    pub fn tight_secant() -> Self {
        Self {
            secant: true,
            ..Self::tight()
        }
    }
}

/// How the LM run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum LmStatus {
    /// A convergence test was met.
    Converged,
    /// `maxfev` evaluations without convergence.
    MaxFev,
    /// No further progress possible short of convergence: the damped normal equations could
    /// not be solved (λ → ∞), λ exceeded 1e300 after rejected steps, a step became negligible
    /// only because rejections inflated λ, or (MINPACK) a tolerance fell below machine
    /// precision (`info` 6–8, flagged by ngmix).
    Stalled,
    /// Stalled (as [`LmStatus::Stalled`]) because the steps that would make progress leave
    /// the model's domain: the fit is held against a bound (a flat prior, |g| → 1).
    AtBound,
    /// The starting point was outside the model's domain.
    BadStart,
}

/// Result of [`levmar`].
#[derive(Clone, Debug)]
pub(crate) struct LmOutcome {
    /// Best parameters.
    pub x: Vec<f64>,
    /// `JᵀJ` at `x`.
    pub a: Vec<f64>,
    /// `Jᵀr` at `x` (for the Newton-step bound check of the caller).
    pub b: Vec<f64>,
    /// `Σ r²` at `x`.
    pub chi2: f64,
    /// Function evaluations.
    pub nfev: u32,
    /// Termination.
    pub status: LmStatus,
}

/// Runs LM from `x0`.
///
/// Exits: [`LmStatus::Converged`] when a test of the module docs is met (or χ² = 0, or the
/// gradient vanishes); [`LmStatus::MaxFev`] at `maxfev`; [`LmStatus::Stalled`] when the damped
/// normal equations cannot be solved for any λ, when λ passes 1e300, or when a step is
/// rejected and the next one would be negligible only because λ grew — in tolerance mode when
/// the undamped Gauss–Newton step is not negligible too, in tight mode when the tiny trial
/// point is outside the model's domain (a tiny step whose χ² is evaluable but not lower is the
/// floating-point floor, and converged).
pub(crate) fn levmar<P: NormalProblem>(prob: &mut P, x0: &[f64], cfg: &LmConfig) -> LmOutcome {
    let n = prob.npar();
    // the secant state only where it is used
    let (ns, nsu) = if cfg.secant { (n * n, 2 * n) } else { (0, 0) };
    // every vector of the run, lent from the thread's scratch (no allocation per fit but the
    // outcome's three); all start at zero, as fresh vectors did
    crate::scratch::zeroed_parts([n, n * n, n, n, n * n, n, n * n, n, n, ns, nsu], |w| {
        levmar_in(prob, x0, cfg, w)
    })
}

/// [`levmar`] on its lent vectors: the point, its `JᵀJ` and `Jᵀr`, the trial point's, and the
/// solver's scratch (all zero).
fn levmar_in<P: NormalProblem>(
    prob: &mut P,
    x0: &[f64],
    cfg: &LmConfig,
    [
        mut x,
        mut a,
        mut b,
        mut xt,
        mut at,
        mut bt,
        m,
        delta,
        diag,
        sec,
        su,
    ]: [&mut [f64]; 11],
) -> LmOutcome {
    x.copy_from_slice(x0);
    let n = x.len();
    let mut nfev = 1u32;
    // the outcome's vectors come from the thread's pool (the caller gives them back)
    let copy = crate::scratch::copy_of;
    let end = |x: &[f64], a: &[f64], b: &[f64], chi2: f64, nfev: u32, status: LmStatus| LmOutcome {
        x: copy(x),
        a: copy(a),
        b: copy(b),
        chi2,
        nfev,
        status,
    };
    let Some(mut chi2) = prob.eval(x, a, b) else {
        return end(x, a, b, f64::NAN, nfev, LmStatus::BadStart);
    };
    for i in 0..n {
        diag[i] = a[i * n + i].max(1e-300);
    }
    let mut lambda = 1e-3;
    let mut nu = 2.0;
    // Newton decrement at x (tight mode)
    let mut dec = f64::INFINITY;
    // the structured-secant residual curvature (LmConfig::secant), and whether it is in use
    let mut sec_on = false;
    loop {
        if chi2 == 0.0 || b.iter().all(|&v| v == 0.0) {
            return end(x, a, b, chi2, nfev, LmStatus::Converged);
        }
        if cfg.dtol > 0.0 {
            // undamped Gauss–Newton step: A δ = −b, decrement −bᵀδ
            if gauss_newton_step(a, b, m, delta) {
                dec = -(0..n).map(|i| b[i] * delta[i]).sum::<f64>();
                if dec <= cfg.dtol {
                    return end(x, a, b, chi2, nfev, LmStatus::Converged);
                }
            } else {
                dec = f64::INFINITY;
            }
        }
        for i in 0..n {
            diag[i] = diag[i].max(a[i * n + i]);
        }
        m.copy_from_slice(a);
        if sec_on {
            for (mi, si) in m.iter_mut().zip(sec.iter()) {
                *mi += si;
            }
        }
        for i in 0..n {
            m[i * n + i] += lambda * diag[i];
            delta[i] = -b[i];
        }
        if !cholesky_solve(m, delta, n) {
            if sec_on {
                // A + S is not positive definite here: back to Gauss–Newton, S forgotten.
                sec_on = false;
                sec.fill(0.0);
                continue;
            }
            lambda *= nu;
            nu *= 2.0;
            if !lambda.is_finite() || lambda > 1e300 {
                return end(x, a, b, chi2, nfev, LmStatus::Stalled);
            }
            continue;
        }
        let dxnorm: f64 = (0..n)
            .map(|i| diag[i] * delta[i] * delta[i])
            .sum::<f64>()
            .sqrt();
        let xnorm: f64 = (0..n).map(|i| diag[i] * x[i] * x[i]).sum::<f64>().sqrt();
        for i in 0..n {
            xt[i] = x[i] + delta[i];
        }
        if nfev >= cfg.maxfev {
            return end(x, a, b, chi2, nfev, LmStatus::MaxFev);
        }
        nfev += 1;
        let trial = prob.eval(xt, at, bt);
        // predicted reduction of χ² for the linearised model: δᵀAδ + 2λ δᵀDδ (A + S with the
        // secant term)
        let mut pred = 0.0;
        for i in 0..n {
            let mut s = 0.0;
            for j in 0..n {
                let sij = if sec_on { sec[i * n + j] } else { 0.0 };
                s += (a[i * n + j] + sij) * delta[j];
            }
            pred += delta[i] * (s + 2.0 * lambda * diag[i] * delta[i]);
        }
        let small_step = dxnorm <= cfg.xtol * xnorm;
        match trial {
            Some(c2) if c2 < chi2 => {
                let actred = chi2 - c2;
                let rho = if pred > 0.0 { actred / pred } else { 1.0 };
                let fconv = actred <= cfg.ftol * chi2 && pred <= cfg.ftol * chi2;
                if cfg.secant && dec <= SECANT_FROM {
                    // the step δ = xt − x from a point inside the basin
                    secant_update(sec, su, delta, b, bt, at);
                    sec_on = true;
                }
                std::mem::swap(&mut x, &mut xt);
                std::mem::swap(&mut a, &mut at);
                std::mem::swap(&mut b, &mut bt);
                chi2 = c2;
                lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                nu = 2.0;
                if fconv || small_step {
                    return end(x, a, b, chi2, nfev, LmStatus::Converged);
                }
            }
            _ => {
                if dec <= 1e4 * cfg.dtol {
                    return end(x, a, b, chi2, nfev, LmStatus::Converged);
                }
                if small_step {
                    // Negligible because λ grew. Tight mode: a step of 1e-13 relative whose χ²
                    // can be evaluated but does not fall is the floating-point floor (χ² is a
                    // sum of large terms; it cannot resolve the remaining decrement), a step
                    // out of the domain is a stall against a bound. Tolerance mode: converged
                    // only if the undamped step would also pass the xtol test.
                    let floor = if cfg.dtol > 0.0 {
                        trial.is_some()
                    } else {
                        gauss_newton_step(a, b, m, delta)
                            && (0..n)
                                .map(|i| diag[i] * delta[i] * delta[i])
                                .sum::<f64>()
                                .sqrt()
                                <= cfg.xtol * xnorm
                    };
                    let status = if floor {
                        LmStatus::Converged
                    } else if trial.is_none() {
                        LmStatus::AtBound
                    } else {
                        LmStatus::Stalled
                    };
                    return end(x, a, b, chi2, nfev, status);
                }
                lambda *= nu;
                nu *= 2.0;
                if !lambda.is_finite() || lambda > 1e300 {
                    let status = if trial.is_none() {
                        LmStatus::AtBound
                    } else {
                        LmStatus::Stalled
                    };
                    return end(x, a, b, chi2, nfev, status);
                }
            }
        }
    }
}

/// The structured-secant (NL2SOL) update of the residual-curvature estimate `S` (row-major,
/// symmetric) after the accepted step `s` from a point with gradient `b0` to one with gradient
/// `b1` and `JᵀJ = a1`: with `y = b1 − b0` and `y♯ = y − a1·s` (the change of the gradient not
/// explained by `JᵀJ`), `S ← S + (w yᵀ + y wᵀ)/(yᵀs) − (wᵀs) y yᵀ/(yᵀs)²`, `w = y♯ − S s`, so
/// that `(a1 + S) s = y` (Dennis, Gay & Welsch's update as NL2SOL makes it, without its sizing
/// factor). Skipped when `yᵀs ≤ 0` (no positive curvature along the step). `scratch` holds
/// `2n` values.
fn secant_update(
    sec: &mut [f64],
    scratch: &mut [f64],
    s: &[f64],
    b0: &[f64],
    b1: &[f64],
    a1: &[f64],
) {
    let n = s.len();
    let (y, w) = scratch.split_at_mut(n);
    for i in 0..n {
        y[i] = b1[i] - b0[i];
    }
    let ys: f64 = (0..n).map(|i| y[i] * s[i]).sum();
    if !(ys > 0.0) || !ys.is_finite() {
        return;
    }
    for i in 0..n {
        let (mut as_, mut ss) = (0.0, 0.0);
        for j in 0..n {
            as_ += a1[i * n + j] * s[j];
            ss += sec[i * n + j] * s[j];
        }
        w[i] = y[i] - as_ - ss;
    }
    let ws: f64 = (0..n).map(|i| w[i] * s[i]).sum();
    for i in 0..n {
        for j in 0..n {
            sec[i * n + j] += (w[i] * y[j] + y[i] * w[j]) / ys - ws * y[i] * y[j] / (ys * ys);
        }
    }
}

/// The undamped Gauss–Newton step `A δ = −b` into `delta` (`m` is scratch); false if `A` is
/// not positive definite.
fn gauss_newton_step(a: &[f64], b: &[f64], m: &mut [f64], delta: &mut [f64]) -> bool {
    m.copy_from_slice(a);
    for (d, b) in delta.iter_mut().zip(b) {
        *d = -b;
    }
    cholesky_solve(m, delta, b.len())
}

/// In-place Cholesky factorisation `m = L Lᵀ` (lower triangle) and solve `m y = rhs`, leaving
/// `y` in `rhs`. Returns false if `m` is not positive definite.
pub(crate) fn cholesky_solve(m: &mut [f64], rhs: &mut [f64], n: usize) -> bool {
    if !cholesky(m, n) {
        return false;
    }
    substitute(m, rhs, n);
    true
}

/// Solves `L Lᵀ y = rhs` for the Cholesky factor `l` (lower triangle), leaving `y` in `rhs`.
fn substitute(l: &[f64], rhs: &mut [f64], n: usize) {
    // forward L z = rhs
    for i in 0..n {
        let mut s = rhs[i];
        for k in 0..i {
            s -= l[i * n + k] * rhs[k];
        }
        rhs[i] = s / l[i * n + i];
    }
    // back Lᵀ y = z
    for i in (0..n).rev() {
        let mut s = rhs[i];
        for k in i + 1..n {
            s -= l[k * n + i] * rhs[k];
        }
        rhs[i] = s / l[i * n + i];
    }
}

fn cholesky(m: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = m[j * n + j];
        for k in 0..j {
            d -= m[j * n + k] * m[j * n + k];
        }
        if !(d > 0.0) || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        m[j * n + j] = d;
        for i in j + 1..n {
            let mut s = m[i * n + j];
            for k in 0..j {
                s -= m[i * n + k] * m[j * n + k];
            }
            m[i * n + j] = s / d;
        }
    }
    true
}

/// Inverts a symmetric positive-definite matrix (row-major) in place; false (and `a` left
/// as it was) if it is not SPD. The factor and the column are lent scratch.
pub(crate) fn spd_invert(a: &mut [f64], n: usize) -> bool {
    crate::scratch::zeroed_parts([n * n, n], |[l, col]| {
        l.copy_from_slice(a);
        if !cholesky(l, n) {
            return false;
        }
        for j in 0..n {
            col.iter_mut().for_each(|c| *c = 0.0);
            col[j] = 1.0;
            substitute(l, col, n);
            for i in 0..n {
                a[i * n + j] = col[i];
            }
        }
        true
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as residuals r = (10(y − x²), 1 − x): known minimum (1, 1).
    struct Rosen;
    impl NormalProblem for Rosen {
        fn npar(&self) -> usize {
            2
        }
        fn eval(&mut self, x: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64> {
            let r = [10.0 * (x[1] - x[0] * x[0]), 1.0 - x[0]];
            let j = [[-20.0 * x[0], 10.0], [-1.0, 0.0]];
            for p in 0..2 {
                b[p] = j[0][p] * r[0] + j[1][p] * r[1];
                for q in 0..2 {
                    a[p * 2 + q] = j[0][p] * j[0][q] + j[1][p] * j[1][q];
                }
            }
            Some(r[0] * r[0] + r[1] * r[1])
        }
    }

    /// A large-residual fit, `y = p0·exp(−p1·t) + p2` to 40 points with ±1.5 of deterministic
    /// "noise", where Gauss–Newton converges only linearly.
    struct Decay;
    impl NormalProblem for Decay {
        fn npar(&self) -> usize {
            3
        }
        fn eval(&mut self, x: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64> {
            a.fill(0.0);
            b.fill(0.0);
            let mut chi2 = 0.0;
            for i in 0..40 {
                let t = i as f64 * 0.1;
                let noise = 1.5 * (((i * 7919) % 17) as f64 / 8.0 - 1.0);
                let y = 2.0 * (-0.7 * t).exp() + 0.5 + noise;
                let e = (-x[1] * t).exp();
                let r = y - (x[0] * e + x[2]);
                let j = [-e, x[0] * t * e, -1.0];
                for p in 0..3 {
                    b[p] += j[p] * r;
                    for q in 0..3 {
                        a[p * 3 + q] += j[p] * j[q];
                    }
                }
                chi2 += r * r;
            }
            Some(chi2)
        }
    }

    /// The structured-secant steps find the same minimum as plain tight mode (both stop at a
    /// decrement ≤ 1e-14, so within ~1e-7 of the parameter errors) in fewer evaluations on a
    /// problem with large residuals. Measured: tight 9 evaluations, secant 8; parameters equal
    /// to 3e-8 (the galaxy-fit test in `fit/tests.rs` shows the larger saving on noisy data).
    #[test]
    fn secant_steps_reach_the_same_minimum_in_fewer_evaluations() {
        let x0 = [1.0, 0.3, 0.0];
        let t = levmar(&mut Decay, &x0, &LmConfig::tight());
        let s = levmar(&mut Decay, &x0, &LmConfig::tight_secant());
        println!(
            "tight {} evaluations, secant {}: {:?} {:?}",
            t.nfev, s.nfev, t.x, s.x
        );
        assert_eq!(
            (t.status, s.status),
            (LmStatus::Converged, LmStatus::Converged)
        );
        for (a, b) in t.x.iter().zip(&s.x) {
            assert!((a - b).abs() < 1e-6, "{:?} against {:?}", t.x, s.x);
        }
        assert!(
            s.nfev < t.nfev,
            "secant {} against tight {}",
            s.nfev,
            t.nfev
        );
    }

    #[test]
    fn lm_solves_rosenbrock() {
        let out = levmar(&mut Rosen, &[-1.2, 1.0], &LmConfig::default());
        assert_eq!(out.status, LmStatus::Converged);
        assert!(
            (out.x[0] - 1.0).abs() < 1e-6 && (out.x[1] - 1.0).abs() < 1e-6,
            "{:?}",
            out.x
        );
    }

    /// The tight mode lands on the known minimum: a decrement ≤ 1e-14 with the smallest
    /// eigenvalue of JᵀJ at (1, 1) ≈ 0.2 bounds the distance by sqrt(1e-14 / 0.2) ≈ 2.2e-7.
    #[test]
    fn tight_mode_solves_rosenbrock() {
        let out = levmar(&mut Rosen, &[-1.2, 1.0], &LmConfig::tight());
        assert_eq!(out.status, LmStatus::Converged);
        assert!(
            (out.x[0] - 1.0).abs() < 3e-7 && (out.x[1] - 1.0).abs() < 3e-7,
            "{:?}",
            out.x
        );
    }

    /// Each exit of [`levmar`] provoked on a problem built for it.
    #[test]
    fn every_exit_is_reported() {
        // maxfev: Rosenbrock needs ~20 evaluations
        let cfg = LmConfig {
            maxfev: 5,
            ..LmConfig::ngmix()
        };
        let out = levmar(&mut Rosen, &[-1.2, 1.0], &cfg);
        assert_eq!((out.status, out.nfev), (LmStatus::MaxFev, 5));
        // a start outside the domain
        struct Nowhere;
        impl NormalProblem for Nowhere {
            fn npar(&self) -> usize {
                1
            }
            fn eval(&mut self, _: &[f64], _: &mut [f64], _: &mut [f64]) -> Option<f64> {
                None
            }
        }
        assert_eq!(
            levmar(&mut Nowhere, &[0.0], &LmConfig::ngmix()).status,
            LmStatus::BadStart
        );
        // normal equations that no λ makes solvable (NaN curvature): was "Converged"
        struct NanCurvature;
        impl NormalProblem for NanCurvature {
            fn npar(&self) -> usize {
                1
            }
            fn eval(&mut self, _: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64> {
                a[0] = f64::NAN;
                b[0] = 1.0;
                Some(1.0)
            }
        }
        for cfg in [LmConfig::ngmix(), LmConfig::tight()] {
            let out = levmar(&mut NanCurvature, &[0.0], &cfg);
            assert_eq!(out.status, LmStatus::Stalled, "{cfg:?}");
        }
        // every trial point outside the domain (a wall at the start): λ grows until the step is
        // negligible while the undamped step is not — held at a bound, not converged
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
        for cfg in [LmConfig::ngmix(), LmConfig::tight()] {
            let out = levmar(&mut Wall, &[1.0], &cfg);
            assert_eq!(out.status, LmStatus::AtBound, "{cfg:?}");
            assert_eq!(out.x, vec![1.0]);
        }
        // with xtol = 0 the same wall runs λ past 1e300 (by then the step has underflowed to
        // x itself, whose χ² is evaluable: a plain stall)
        let cfg = LmConfig {
            xtol: 0.0,
            ..LmConfig::ngmix()
        };
        let out = levmar(&mut Wall, &[1.0], &cfg);
        assert_eq!(out.status, LmStatus::Stalled);
        assert!(out.nfev > 30, "{}", out.nfev);
        // a rough χ² (rejects every step although the domain allows it): stalled
        struct Rough;
        impl NormalProblem for Rough {
            fn npar(&self) -> usize {
                1
            }
            fn eval(&mut self, x: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64> {
                a[0] = 1.0;
                b[0] = -2.0;
                Some(if x[0] == 0.0 { 1.0 } else { 2.0 })
            }
        }
        let out = levmar(&mut Rough, &[0.0], &LmConfig::ngmix());
        assert_eq!(out.status, LmStatus::Stalled);
        // a quadratic solved exactly converges (χ² = 0), also from a far start
        struct Quad;
        impl NormalProblem for Quad {
            fn npar(&self) -> usize {
                1
            }
            fn eval(&mut self, x: &[f64], a: &mut [f64], b: &mut [f64]) -> Option<f64> {
                a[0] = 4.0;
                b[0] = 2.0 * (2.0 * x[0] - 6.0);
                Some((2.0 * x[0] - 6.0).powi(2))
            }
        }
        for cfg in [LmConfig::ngmix(), LmConfig::tight()] {
            let out = levmar(&mut Quad, &[-50.0], &cfg);
            assert_eq!(out.status, LmStatus::Converged, "{cfg:?}");
            assert!((out.x[0] - 3.0).abs() < 1e-6, "{:?}", out.x);
        }
    }

    #[test]
    fn spd_invert_known_answer() {
        // [[4, 2], [2, 3]]⁻¹ = [[3, −2], [−2, 4]] / 8
        let mut inv = [4.0, 2.0, 2.0, 3.0];
        assert!(spd_invert(&mut inv, 2));
        let want = [0.375, -0.25, -0.25, 0.5];
        for (a, b) in inv.iter().zip(want) {
            assert!((a - b).abs() < 1e-15);
        }
        let mut not_spd = [1.0, 2.0, 2.0, 1.0];
        assert!(!spd_invert(&mut not_spd, 2));
        assert_eq!(not_spd, [1.0, 2.0, 2.0, 1.0]);
    }
}
