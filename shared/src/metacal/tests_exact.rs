//! Per-pixel accuracy of metacal's k-interpolation against the exact transform (issue 18): the
//! operator's five output images with the stamp's transform read from the 4×-padded grid with
//! the Quintic kernel (GalSim's method), against the same operator with the transform summed
//! exactly at every frequency (`operator_exact.rs`). Any faster interpolation is to be held to
//! the same reference.

use super::tests_grid::{basic_obs, basic_reconvolver};
use super::*;
use crate::jacobian::Jacobian;

/// Worst |Δ| of each type's output pixels against the exact transform, for a 64×64
/// `basic-0.02`-like stamp with Jacobian `jac`: with `noise = false` the noiseless Gaussian
/// galaxy (hlr 1″, PSF hlr 0.089″, 0.11″ pixels), as a fraction of the noshear image's peak;
/// with `noise = true` two independent unit-σ noise fields as the real and imaginary parts
/// (fixnoise), in units of σ.
fn worst_against_exact(jac: &Jacobian, noise: bool) -> [f64; 5] {
    let obs = basic_obs(0.0, 11);
    let rec = basic_reconvolver(&obs, jac, obs.psf.image.data());
    let mut rng = SfRng::from_seed(5);
    let z: Vec<C64> = obs
        .image
        .data()
        .iter()
        .map(|&v| match noise {
            false => C64::new(v, 0.0),
            true => C64::new(rng.normal(), rng.normal()),
        })
        .collect();
    let got = rec.apply(&z, noise);
    let want = rec.apply_exact(&z, noise);
    let peak = want[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let norm = if noise { 1.0 } else { peak };
    std::array::from_fn(|t| {
        got[t]
            .iter()
            .zip(&want[t])
            .map(|(a, b)| (a - b).abs() / norm)
            .fold(0.0, f64::max)
    })
}

/// GalSim's method against the exact transform. Measured (simple Jacobian; a sheared, rotated
/// one within 8 % of these): noiseless galaxy ≤ 2.5e-6 of the peak; noise ≤ 2.0e-3 σ (the
/// Quintic on the 4× grid aliases the noise's high frequencies; in 1-D it misses the
/// trigonometric sum by 2.2e-4 of Σ|z|); noshear, which reads grid points, to rounding.
/// Tolerances: 5e-6 of the peak, 4e-3 σ, 1e-10 σ for noshear. An evaluated alternative, a 6-tap
/// exponential-of-semicircle kernel on the 2×-padded deapodised grid (a non-uniform FFT, git
/// history of this file), came to 9.3e-6 of the peak and 3.5e-5 σ at the same cost.
#[test]
fn quintic_interpolation_against_the_exact_transform() {
    let simple = Jacobian::from_scale(31.5, 31.5, 0.11);
    let general = Jacobian {
        row0: 31.5,
        col0: 31.5,
        dudrow: 0.012,
        dudcol: 0.108,
        dvdrow: 0.113,
        dvdcol: -0.018,
    };
    for (label, jac) in [("simple", simple), ("general", general)] {
        let galaxy = worst_against_exact(&jac, false);
        let noise = worst_against_exact(&jac, true);
        let f = |v: &[f64; 5]| v.map(|e| format!("{e:.2e}")).join(" ");
        println!(
            "{label} Jacobian, noshear 1p 1m 2p 2m: galaxy {} of the peak; noise {} sigma",
            f(&galaxy),
            f(&noise)
        );
        assert!(galaxy.iter().all(|&e| e < 5e-6), "{label}: {galaxy:?}");
        assert!(noise.iter().all(|&e| e < 4e-3), "{label}: {noise:?}");
        assert!(
            noise[0] < 1e-10,
            "noshear reads grid points: {:e}",
            noise[0]
        );
    }
}
