//! Special functions and numerical tools used by the profiles: log-gamma, the regularized
//! incomplete gamma function, the Bessel function J0, the modified Bessel function K_ν,
//! Gauss–Legendre nodes and a natural cubic spline on a uniform grid.
//!
//! Accuracy targets are stated per function and checked in the tests below.

use std::f64::consts::PI;

/// ln Γ(x) for x > 0 (Lanczos approximation, g = 7, 9 terms; relative error ~1e-15).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1−x) = π / sin(πx).
        return (PI / (PI * x).sin()).abs().ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, &c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Γ(x) for x > 0.
pub fn gamma(x: f64) -> f64 {
    ln_gamma(x).exp()
}

/// Regularized lower incomplete gamma P(a, x) = γ(a, x)/Γ(a) for a > 0, x ≥ 0
/// (series for x < a + 1, Lentz continued fraction otherwise; relative error ~1e-14).
pub fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let lnpre = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        let mut sum = 1.0 / a;
        let mut term = sum;
        let mut ap = a;
        for _ in 0..10_000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (sum.ln() + lnpre).exp()
    } else {
        1.0 - gamma_q_cf(a, x, lnpre)
    }
}

/// Regularized upper incomplete gamma Q(a, x) = 1 − P(a, x), accurate in the far tail.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    if x < a + 1.0 {
        return 1.0 - gamma_p(a, x);
    }
    let lnpre = a * x.ln() - x - ln_gamma(a);
    gamma_q_cf(a, x, lnpre)
}

fn gamma_q_cf(a: f64, x: f64, lnpre: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut b = x + 1.0 - a;
    let mut c = 1.0 / TINY;
    let mut d = 1.0 / b;
    let mut h = d;
    for i in 1..10_000 {
        let an = -(i as f64) * (i as f64 - a);
        b += 2.0;
        d = an * d + b;
        if d.abs() < TINY {
            d = TINY;
        }
        c = b + an / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (lnpre).exp() * h
}

/// Bessel function of the first kind J0(x) (power series below |x| = 8, the trapezoid rule on
/// `J0(x) = (1/π)∫₀^π cos(x sin θ) dθ` up to 20, the Hankel asymptotic expansion above;
/// absolute error below ~1e-13).
pub fn bessel_j0(x: f64) -> f64 {
    let x = x.abs();
    if (8.0..20.0).contains(&x) {
        // Periodic analytic integrand: the trapezoid error is 2 Σ_m J_{2mN}(x), negligible for
        // 2N = 96 ≫ x.
        const N: usize = 48;
        let h = PI / N as f64;
        let mut s = 0.5 * (1.0 + (x * (PI).sin()).cos());
        for i in 1..N {
            s += (x * (i as f64 * h).sin()).cos();
        }
        return s / N as f64;
    }
    if x < 8.0 {
        let y = -0.25 * x * x;
        let mut term = 1.0;
        let mut sum = 1.0;
        let mut k = 1.0;
        loop {
            term *= y / (k * k);
            sum += term;
            if term.abs() < 1e-17 {
                break;
            }
            k += 1.0;
        }
        sum
    } else {
        // J0(x) = sqrt(2/(πx)) [P cos(x − π/4) − Q sin(x − π/4)], with
        // P = Σ (−1)^m a_{2m} / x^{2m}, Q = Σ (−1)^m a_{2m+1} / x^{2m+1},
        // a_k = Π_{j=1..k} (2j − 1)² / (k! 8^k).
        let mut p = 1.0;
        let mut q = 0.0;
        let mut a = 1.0;
        let mut last = f64::INFINITY;
        for k in 1..40 {
            let kf = k as f64;
            a *= (2.0 * kf - 1.0) * (2.0 * kf - 1.0) / (kf * 8.0 * x);
            if a > last {
                break;
            }
            last = a;
            if k % 2 == 0 {
                p += if (k / 2) % 2 == 0 { a } else { -a };
            } else {
                q += if ((k - 1) / 2) % 2 == 0 { -a } else { a };
            }
            if a < 1e-17 {
                break;
            }
        }
        let phase = x - 0.25 * PI;
        (2.0 / (PI * x)).sqrt() * (p * phase.cos() - q * phase.sin())
    }
}

/// `x^ν K_ν(x)` for x > 0, ν ≥ 0, from `K_ν(x) = ∫₀^∞ e^{−x cosh t} cosh(νt) dt`
/// (trapezoid rule, exponentially convergent for this analytic integrand; relative error ~1e-13).
pub fn x_pow_nu_bessel_k(nu: f64, x: f64) -> f64 {
    // Work with ln of the integrand to stay finite: ln[x^ν e^{−x cosh t} cosh(νt)].
    let h = 0.02;
    let lnx = x.ln();
    let ln_f = |t: f64| nu * lnx - x * t.cosh() + (nu * t).cosh().ln();
    // Locate the maximum of the integrand (t* solves x sinh t = ν tanh(νt)), scan coarsely.
    let mut peak = ln_f(0.0);
    let mut t = 0.0;
    loop {
        t += h;
        let v = ln_f(t);
        if v > peak {
            peak = v;
        }
        if v < peak - 45.0 || t > 200.0 {
            break;
        }
    }
    let tmax = t;
    let n = (tmax / h).ceil() as usize;
    let mut s = 0.5 * (ln_f(0.0) - peak).exp();
    for i in 1..=n {
        s += (ln_f(i as f64 * h) - peak).exp();
    }
    s * h * peak.exp()
}

/// Gauss–Legendre nodes and weights on [−1, 1] (Newton iteration on P_n; ~1e-15).
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    let m = n.div_ceil(2);
    for i in 0..m {
        let mut z = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut dp = 0.0;
        for _ in 0..100 {
            let (mut p1, mut p2) = (1.0, 0.0);
            for j in 0..n {
                let p3 = p2;
                p2 = p1;
                p1 = ((2 * j + 1) as f64 * z * p2 - j as f64 * p3) / (j + 1) as f64;
            }
            dp = n as f64 * (z * p1 - p2) / (z * z - 1.0);
            let dz = p1 / dp;
            z -= dz;
            if dz.abs() < 1e-16 {
                break;
            }
        }
        x[i] = -z;
        x[n - 1 - i] = z;
        w[i] = 2.0 / ((1.0 - z * z) * dp * dp);
        w[n - 1 - i] = w[i];
    }
    (x, w)
}

/// A natural cubic spline through values on a uniform grid `x0 + i·h`.
#[derive(Clone, Debug)]
pub struct UniformSpline {
    x0: f64,
    inv_h: f64,
    h: f64,
    y: Vec<f64>,
    /// Second derivatives at the nodes.
    m: Vec<f64>,
}

impl UniformSpline {
    /// Builds the spline (needs at least 3 points).
    pub fn new(x0: f64, h: f64, y: Vec<f64>) -> Self {
        let n = y.len();
        assert!(n >= 3, "spline needs at least 3 nodes");
        // Tridiagonal system for natural spline: m0 = m_{n-1} = 0,
        // m_{i-1} + 4 m_i + m_{i+1} = 6 (y_{i+1} − 2y_i + y_{i−1}) / h².
        let mut m = vec![0.0; n];
        let mut cp = vec![0.0; n];
        let mut dp = vec![0.0; n];
        for i in 1..n - 1 {
            let rhs = 6.0 * (y[i + 1] - 2.0 * y[i] + y[i - 1]) / (h * h);
            let denom = 4.0 - cp[i - 1];
            cp[i] = 1.0 / denom;
            dp[i] = (rhs - dp[i - 1]) / denom;
        }
        for i in (1..n - 1).rev() {
            m[i] = dp[i] - cp[i] * m[i + 1];
        }
        Self {
            x0,
            inv_h: 1.0 / h,
            h,
            y,
            m,
        }
    }

    /// The first grid abscissa.
    pub fn x_min(&self) -> f64 {
        self.x0
    }

    /// The last grid abscissa.
    pub fn x_max(&self) -> f64 {
        self.x0 + self.h * (self.y.len() - 1) as f64
    }

    /// Interpolated value; clamps to the end intervals outside the grid.
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        let t = (x - self.x0) * self.inv_h;
        let n = self.y.len();
        let i = (t.floor().max(0.0) as usize).min(n - 2);
        let a = t - i as f64;
        let b = 1.0 - a;
        let h2 = self.h * self.h / 6.0;
        b * self.y[i]
            + a * self.y[i + 1]
            + h2 * ((b * b * b - b) * self.m[i] + (a * a * a - a) * self.m[i + 1])
    }
}

/// A process-wide table cache keyed by the bits of an `f64` parameter (a Sérsic index, a
/// Moffat β), with a per-thread front so the hot path takes no lock: tables are built once,
/// leaked (they live for the process) and shared by every thread.
pub(crate) fn cached_table<T: Send + Sync + 'static>(
    shared: &std::sync::RwLock<Vec<(u64, &'static T)>>,
    local: &'static std::thread::LocalKey<std::cell::RefCell<Vec<(u64, &'static T)>>>,
    param: f64,
    build: impl FnOnce() -> T,
) -> &'static T {
    let key = param.to_bits();
    let find = |v: &[(u64, &'static T)]| v.iter().find(|(k, _)| *k == key).map(|(_, i)| *i);
    if let Some(i) = local.with(|l| find(&l.borrow())) {
        return i;
    }
    let found = shared.read().ok().and_then(|v| find(&v));
    let i = match found {
        Some(i) => i,
        None => {
            let built: &'static T = Box::leak(Box::new(build()));
            match shared.write() {
                Ok(mut v) => find(&v).unwrap_or_else(|| {
                    v.push((key, built));
                    built
                }),
                Err(_) => built,
            }
        }
    };
    local.with(|l| l.borrow_mut().push((key, i)));
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_known_values() {
        // Γ(5) = 24, Γ(0.5) = √π, Γ(8) = 5040.
        assert!((gamma(5.0) - 24.0).abs() < 1e-12);
        assert!((gamma(0.5) - PI.sqrt()).abs() < 1e-13);
        assert!((gamma(8.0) - 5040.0).abs() < 1e-9);
        assert!((ln_gamma(0.25) - 1.288_022_524_698_077_5).abs() < 1e-13);
    }

    #[test]
    fn incomplete_gamma_known_values() {
        // P(1, x) = 1 − e^{−x}; P(2, x) = 1 − (1 + x) e^{−x}.
        for &x in &[0.1, 1.0, 3.0, 10.0, 30.0] {
            assert!((gamma_p(1.0, x) - (1.0 - (-x).exp())).abs() < 1e-14);
            assert!((gamma_q(2.0, x) - (1.0 + x) * (-x).exp()).abs() < 1e-14 * (1.0 + x));
        }
        // The exponential's half-light radius: P(2, 1.678346990016661) = 1/2.
        assert!((gamma_p(2.0, 1.678_346_990_016_661) - 0.5).abs() < 1e-14);
    }

    #[test]
    fn j0_known_values() {
        // Abramowitz & Stegun Table 9.1 / standard values.
        assert!((bessel_j0(0.0) - 1.0).abs() < 1e-15);
        assert!((bessel_j0(1.0) - 0.765_197_686_557_966_6).abs() < 1e-14);
        assert!((bessel_j0(5.0) + 0.177_596_771_314_338_3).abs() < 1e-14);
        assert!((bessel_j0(2.404_825_557_695_773)).abs() < 1e-14);
        assert!((bessel_j0(20.0) - 0.167_024_664_340_583_1).abs() < 1e-13);
        assert!((bessel_j0(10.0) + 0.245_935_764_451_348_3).abs() < 1e-13);
        assert!((bessel_j0(8.0) - 0.171_650_807_137_553_9).abs() < 1e-13);
        // Continuity across the switches at 8 and 30.
        for x0 in [8.0, 20.0] {
            let a = bessel_j0(x0 - 1e-9);
            let b = bessel_j0(x0 + 1e-9);
            // |J0'| = |J1| < 0.3 there, so the change over 2e-9 is below 6e-10.
            assert!((a - b).abs() < 6e-10 + 1e-13, "{x0}: {a} {b}");
        }
    }

    #[test]
    fn bessel_k_half_integer_is_closed_form() {
        // K_{1/2}(x) = sqrt(π/(2x)) e^{−x}; K_{3/2}(x) = sqrt(π/(2x)) e^{−x} (1 + 1/x).
        for &x in &[1e-3, 0.1, 1.0, 5.0, 30.0] {
            let k12 = (PI / (2.0 * x)).sqrt() * (-x).exp();
            let got = x_pow_nu_bessel_k(0.5, x) / x.sqrt();
            assert!((got / k12 - 1.0).abs() < 1e-12, "x={x}: {got} vs {k12}");
            let k32 = k12 * (1.0 + 1.0 / x);
            let got = x_pow_nu_bessel_k(1.5, x) / x.powf(1.5);
            assert!((got / k32 - 1.0).abs() < 1e-12, "x={x}: {got} vs {k32}");
        }
    }

    #[test]
    fn gauss_legendre_integrates_polynomials() {
        let (x, w) = gauss_legendre(8);
        // Exact for degree 15: ∫_{−1}^{1} x^14 dx = 2/15.
        let s: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(14)).sum();
        assert!((s - 2.0 / 15.0).abs() < 1e-14);
        let s: f64 = w.iter().sum();
        assert!((s - 2.0).abs() < 1e-14);
    }

    #[test]
    fn spline_reproduces_smooth_function() {
        let h = 0.01;
        let y: Vec<f64> = (0..=400).map(|i| (i as f64 * h).sin()).collect();
        let s = UniformSpline::new(0.0, h, y);
        // Away from the natural end conditions the error is O(h^4).
        for &x in &[0.5, 1.2345, 2.0, 3.3] {
            assert!((s.eval(x) - f64::sin(x)).abs() < 1e-9, "x={x}");
        }
    }
}
