//! Fourier transform of the Lanczos-15 interpolant with GalSim's 5-term DC correction
//! (`Lanczos(15, conserve_dc=True)`, GalSim's `'lanczos15'`), and the Quintic k-interpolant.
//!
//! Units: `u` is in cycles per pixel; the FT of the kernel at pixel frequency `q` (rad/pixel)
//! is `uval(q / 2π)`. The raw Lanczos kernel is `L(x) = sinc(x)·sinc(x/n)` for `|x| < n`, with
//! `sinc(x) = sin(πx)/(πx)`; its FT is a combination of sine integrals. The DC correction
//! divides `L` by the response of a constant image, and the matching FT is a 5-term sum of
//! shifted raw FTs (coefficients in `roman-galsim.md` §7.2). Values are tabulated once per
//! process on a grid of step 1/2048 in `u` and read with 4-point Lagrange interpolation
//! (error below 1e-8, checked against direct evaluation in the tests).

use std::f64::consts::PI;
use std::sync::OnceLock;

/// Lanczos order used by ngmix metacal (`'lanczos15'`).
pub const LANCZOS_N: f64 = 15.0;

/// Sine integral `Si(x) = ∫₀ˣ sin t / t dt`.
pub fn sine_integral(x: f64) -> f64 {
    let t = x.abs();
    let s = if t <= 2.0 {
        // Power series Σ (-1)^k t^(2k+1) / ((2k+1)(2k+1)!).
        let mut sum = 0.0;
        let mut term = t; // t^(2k+1)/(2k+1)!
        let t2 = t * t;
        let mut k = 0.0;
        loop {
            let contrib = term / (2.0 * k + 1.0);
            sum += contrib;
            if contrib.abs() < 1e-17 * sum.abs() {
                break;
            }
            term *= -t2 / ((2.0 * k + 2.0) * (2.0 * k + 3.0));
            k += 1.0;
        }
        sum
    } else {
        // Continued fraction for E1(i t) (modified Lentz), Si = π/2 + Im[h·e^{-it}].
        let tiny = 1e-300;
        let (mut br, bi) = (1.0, t);
        let (mut cr, mut ci) = (1.0 / tiny, 0.0);
        let (mut dr, mut di) = cinv(br, bi);
        let (mut hr, mut hi) = (dr, di);
        let mut i = 2.0;
        loop {
            let a = -(i - 1.0) * (i - 1.0);
            br += 2.0;
            // d = 1/(a d + b)
            let (xr, xi) = (a * dr + br, a * di + bi);
            let d = cinv(xr, xi);
            dr = d.0;
            di = d.1;
            // c = b + a / c
            let (ir, ii) = cinv(cr, ci);
            cr = br + a * ir;
            ci = bi + a * ii;
            // del = c d
            let delr = cr * dr - ci * di;
            let deli = cr * di + ci * dr;
            let nhr = hr * delr - hi * deli;
            let nhi = hr * deli + hi * delr;
            hr = nhr;
            hi = nhi;
            if (delr - 1.0).abs() + deli.abs() < 1e-16 || i > 1e5 {
                break;
            }
            i += 1.0;
        }
        let (c, s) = (t.cos(), t.sin());
        // h·(cos t − i sin t)
        let im = hi * c - hr * s;
        PI / 2.0 + im
    };
    if x < 0.0 { -s } else { s }
}

#[inline]
fn cinv(r: f64, i: f64) -> (f64, f64) {
    let d = r * r + i * i;
    (r / d, -i / d)
}

/// FT of the raw (uncorrected) Lanczos-n kernel at `u` cycles/pixel.
pub fn lanczos_raw_uval(n: f64, u: f64) -> f64 {
    let vm = n * (2.0 * u - 1.0);
    let vp = n * (2.0 * u + 1.0);
    let f = |v: f64| v * sine_integral(PI * v);
    (f(vm - 1.0) - f(vm + 1.0) - f(vp - 1.0) + f(vp + 1.0)) / (2.0 * PI)
}

/// FT of the DC-corrected Lanczos-n kernel at `u` cycles/pixel, evaluated directly.
pub fn lanczos_dc_uval_direct(n: f64, u: f64) -> f64 {
    let k: Vec<f64> = (1..=5).map(|j| lanczos_raw_uval(n, j as f64)).collect();
    let (k1, k2, k3, k4, k5) = (k[0], k[1], k[2], k[3], k[4]);
    let c0 = 1.0 + 2.0 * (k1 * (1.0 + 3.0 * k1 + k2 + k3) + k2 + k3 + k4 + k5);
    let c = [
        -k1 * (1.0 + 4.0 * k1 + k2 + 2.0 * k3),
        k1 * (k1 - 2.0 * k2 + k3) - k2,
        k1 * (k1 - 2.0 * k3) - k3,
        k1 * k3 - k4,
        -k5,
    ];
    let mut s = c0 * lanczos_raw_uval(n, u);
    for (j, cj) in c.iter().enumerate() {
        let jf = (j + 1) as f64;
        s += cj * (lanczos_raw_uval(n, u + jf) + lanczos_raw_uval(n, u - jf));
    }
    s
}

const TABLE_STEP: f64 = 1.0 / 2048.0;
const TABLE_UMAX: f64 = 1.5;

struct Table {
    vals: Vec<f64>,
    urange: f64,
}

fn table() -> &'static Table {
    static T: OnceLock<Table> = OnceLock::new();
    T.get_or_init(|| {
        let n = (TABLE_UMAX / TABLE_STEP).round() as usize + 3;
        // index i ↔ u = (i − 1)·step, so that i = 0 is u = −step (even function).
        let vals: Vec<f64> = (0..n)
            .map(|i| lanczos_dc_uval_direct(LANCZOS_N, (i as f64 - 1.0) * TABLE_STEP))
            .collect();
        let mut urange = 0.5;
        for (i, v) in vals.iter().enumerate() {
            let u = (i as f64 - 1.0) * TABLE_STEP;
            if u > 0.5 && v.abs() > 1e-5 {
                urange = u;
            }
        }
        Table { vals, urange }
    })
}

/// FT of GalSim's `'lanczos15'` interpolant (DC-corrected) at `u` cycles per pixel; zero
/// beyond the interpolant's `urange` (the largest `u` where `|FT| > 1e-5`, GalSim's
/// kvalue_accuracy).
pub fn lanczos15_uval(u: f64) -> f64 {
    let t = table();
    let u = u.abs();
    if u > t.urange {
        return 0.0;
    }
    let x = u / TABLE_STEP + 1.0;
    let i = (x.floor() as usize).clamp(1, t.vals.len() - 3);
    let f = x - i as f64;
    let (y0, y1, y2, y3) = (t.vals[i - 1], t.vals[i], t.vals[i + 1], t.vals[i + 2]);
    // 4-point Lagrange on nodes −1, 0, 1, 2.
    let w0 = -f * (f - 1.0) * (f - 2.0) / 6.0;
    let w1 = (f + 1.0) * (f - 1.0) * (f - 2.0) / 2.0;
    let w2 = -(f + 1.0) * f * (f - 2.0) / 2.0;
    let w3 = (f + 1.0) * f * (f - 1.0) / 6.0;
    w0 * y0 + w1 * y1 + w2 * y2 + w3 * y3
}

/// `urange` of the tabulated `'lanczos15'` FT (cycles per pixel).
pub fn lanczos15_urange() -> f64 {
    table().urange
}

/// GalSim's Quintic interpolation kernel (range 3) at offset `x` (grid units).
#[inline]
pub fn quintic(x: f64) -> f64 {
    let a = x.abs();
    if a <= 1.0 {
        1.0 + a * a * a * (-95.0 / 12.0 + a * (23.0 / 2.0 - 55.0 / 12.0 * a))
    } else if a <= 2.0 {
        (a - 1.0)
            * (a - 2.0)
            * (-23.0 / 4.0 + a * (29.0 / 2.0 + a * (-83.0 / 8.0 + 55.0 / 24.0 * a)))
    } else if a <= 3.0 {
        (a - 2.0) * (a - 3.0) * (a - 3.0) * (-9.0 / 4.0 + a * (25.0 / 12.0 - 11.0 / 24.0 * a))
    } else {
        0.0
    }
}

/// FT of the Quintic kernel at `u` cycles per grid step (GalSim's formula):
/// `s⁵·[s(55 − 19π²u²) + 2c(π²u² − 27)]` with `s = sinc(u)`, `c = cos(πu)`.
pub fn quintic_uval(u: f64) -> f64 {
    if u.abs() < 1e-4 {
        return 1.0;
    }
    let pu = PI * u;
    let s = pu.sin() / pu;
    let c = pu.cos();
    let p2 = pu * pu;
    s.powi(5) * (s * (55.0 - 19.0 * p2) + 2.0 * c * (p2 - 27.0))
}

#[inline(always)]
fn q_p1(a: f64) -> f64 {
    1.0 + a * a * a * (-95.0 / 12.0 + a * (23.0 / 2.0 - 55.0 / 12.0 * a))
}
#[inline(always)]
fn q_p2(a: f64) -> f64 {
    (a - 1.0) * (a - 2.0) * (-23.0 / 4.0 + a * (29.0 / 2.0 + a * (-83.0 / 8.0 + 55.0 / 24.0 * a)))
}
#[inline(always)]
fn q_p3(a: f64) -> f64 {
    (a - 2.0) * (a - 3.0) * (a - 3.0) * (-9.0 / 4.0 + a * (25.0 / 12.0 - 11.0 / 24.0 * a))
}

/// The six Quintic weights for interpolating at position `x` (grid units): returns the first
/// tap index `i0 = floor(x) − 2` and weights for taps `i0..i0+6`. Branch-free: for a
/// fractional part `f ∈ [0, 1)` each tap's distance lies in a known piece of the kernel.
#[inline]
pub fn quintic_weights(x: f64) -> (i64, [f64; 6]) {
    // floor without a libm call (the baseline x86-64 target has no roundsd)
    let t = x as i64;
    let fl = if (t as f64) > x { t - 1 } else { t };
    let f = x - fl as f64;
    (fl - 2, quintic_weights_frac(f))
}

/// The six Quintic weights of [`quintic_weights`] for the fractional part `f = x − floor(x)`.
#[inline(always)]
pub fn quintic_weights_frac(f: f64) -> [f64; 6] {
    [
        q_p3(f + 2.0),
        q_p2(f + 1.0),
        q_p1(f),
        q_p1(1.0 - f),
        q_p2(2.0 - f),
        q_p3(3.0 - f),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known values of Si (Abramowitz & Stegun table 5.1 / standard references).
    #[test]
    fn sine_integral_known_values() {
        let cases = [
            (0.5, 0.493_107_418_043_067),
            (1.0, 0.946_083_070_367_183),
            (2.0, 1.605_412_976_802_695),
            (5.0, 1.549_931_244_944_674),
            (10.0, 1.658_347_594_218_874),
            (100.0, 1.562_225_466_889_056),
        ];
        for (x, v) in cases {
            assert!(
                (sine_integral(x) - v).abs() < 1e-9,
                "Si({x}) = {} vs {v}",
                sine_integral(x)
            );
            assert!((sine_integral(-x) + v).abs() < 1e-9);
        }
    }

    /// The raw FT matches a direct numerical integral of sinc(x)sinc(x/n)cos(2πux).
    #[test]
    fn raw_ft_matches_numeric_integral() {
        let n = LANCZOS_N;
        let sinc = |x: f64| {
            if x == 0.0 {
                1.0
            } else {
                (PI * x).sin() / (PI * x)
            }
        };
        for &u in &[0.0, 0.2, 0.45, 0.5, 0.55, 0.8] {
            // Simpson on [-n, n], 60000 intervals.
            let m = 60_000;
            let h = 2.0 * n / m as f64;
            let mut s = 0.0;
            for i in 0..=m {
                let x = -n + i as f64 * h;
                let w = if i == 0 || i == m {
                    1.0
                } else if i % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                s += w * sinc(x) * sinc(x / n) * (2.0 * PI * u * x).cos();
            }
            s *= h / 3.0;
            let f = lanczos_raw_uval(n, u);
            assert!((f - s).abs() < 1e-9, "u={u}: formula {f}, numeric {s}");
        }
    }

    /// DC conservation: the corrected FT is 1 at u = 0 and ~0 at the other integers, so a
    /// constant image interpolates to a constant (GalSim quotes 7e-6 for n = 3; n = 15 is better).
    #[test]
    fn dc_correction_conserves_constant() {
        assert!((lanczos_dc_uval_direct(LANCZOS_N, 0.0) - 1.0).abs() < 2e-6);
        for j in 1..4 {
            assert!(lanczos_dc_uval_direct(LANCZOS_N, j as f64).abs() < 2e-6);
        }
        // At the Nyquist frequency a Lanczos FT is ~1/2.
        assert!((lanczos15_uval(0.5) - 0.5).abs() < 0.02);
    }

    #[test]
    fn table_matches_direct() {
        for &u in &[0.0, 0.1234, 0.3, 0.49, 0.5, 0.5123, 0.53, 0.6] {
            let d = lanczos_dc_uval_direct(LANCZOS_N, u);
            let t = lanczos15_uval(u);
            let d = if u > lanczos15_urange() { 0.0 } else { d };
            assert!((d - t).abs() < 1e-8, "u={u}: {d} vs {t}");
        }
    }

    /// The Quintic FT formula matches a numerical integral of the kernel.
    #[test]
    fn quintic_ft_matches_numeric_integral() {
        for &u in &[0.05, 0.125, 0.3, 0.875] {
            let m = 6000;
            let h = 6.0 / m as f64;
            let mut s = 0.0;
            for i in 0..=m {
                let x = -3.0 + i as f64 * h;
                let w = if i == 0 || i == m {
                    1.0
                } else if i % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                s += w * quintic(x) * (2.0 * PI * u * x).cos();
            }
            s *= h / 3.0;
            assert!(
                (quintic_uval(u) - s).abs() < 1e-10,
                "u={u}: {} vs {s}",
                quintic_uval(u)
            );
        }
    }

    #[test]
    fn quintic_interpolates_and_sums_to_one() {
        assert_eq!(quintic(0.0), 1.0);
        for k in 1..4 {
            assert!(quintic(k as f64).abs() < 1e-15);
        }
        for &x in &[0.0, 0.3, 0.77, -1.4] {
            let (_, w) = quintic_weights(x);
            let s: f64 = w.iter().sum();
            assert!((s - 1.0).abs() < 1e-12);
        }
        for &x in &[0.0, 0.25, 0.999, -2.3, 7.5] {
            let (i0, w) = quintic_weights(x);
            for (j, wj) in w.iter().enumerate() {
                let d = x - (i0 + j as i64) as f64;
                assert!((wj - quintic(d)).abs() < 1e-13, "x={x} tap {j}");
            }
        }
        // exact for quadratics
        let x: f64 = 3.37;
        let (i0, w) = quintic_weights(x);
        let v: f64 = (0..6)
            .map(|j| w[j] * ((i0 + j as i64) as f64).powi(2))
            .sum();
        assert!((v - x * x).abs() < 1e-10);
    }
}
