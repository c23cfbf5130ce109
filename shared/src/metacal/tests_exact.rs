//! Per-pixel accuracy of the k-interpolation against the exact transform (issue 18): the
//! operator's output images with the stamp's transform interpolated (`metacal.interpolation`
//! `galsim`: Quintic on the 4×-padded grid; `nufft`: ES kernel on the 2×-padded, deapodised
//! grid) against the same operator with the transform summed exactly at every frequency
//! (`operator_exact.rs`).

use super::tests_grid::basic_obs;
use super::*;
use crate::jacobian::Jacobian;

/// Worst |Δ| over the five types' output pixels against the exact transform, for a 64×64
/// `basic-0.02`-like stamp with Jacobian `jac`: with `noise = false` the noiseless Gaussian galaxy
/// (hlr 1″, PSF hlr 0.089″, 0.11″ pixels), as a fraction of the noshear image's peak; with
/// `noise = true` two independent unit-σ noise fields as the real and imaginary parts (fixnoise),
/// in units of σ.
fn worst_against_exact(interp: Interpolation, jac: &Jacobian, noise: bool) -> f64 {
    let obs = basic_obs(0.0, 11);
    let (nr, nc) = obs.image.shape();
    let (pr, pc) = obs.psf.image.shape();
    let rec = super::operator::reconvolver(
        nr,
        nc,
        jac,
        obs.psf.image.data(),
        pr,
        pc,
        &obs.psf.jacobian,
        0.01,
        TargetPsf::Gauss,
        2.0,
        true,
        true,
        1.0,
        interp,
    )
    .unwrap();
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
    let worst = got
        .iter()
        .zip(&want)
        .flat_map(|(g, w)| g.iter().zip(w).map(|(a, b)| (a - b).abs()))
        .fold(0.0f64, f64::max);
    if noise { worst } else { worst / peak }
}

/// Both interpolations against the exact transform. On noise the non-uniform FFT is ~50×
/// closer than GalSim's Quintic (whose 4× grid aliases the noise's high frequencies), on a
/// grid a quarter the size; on the smooth, centred galaxy the Quintic is closer (its error
/// falls as a high power of the grid step for smooth transforms, the ES kernel's stays at its
/// ~1e-6-of-Σ|z| floor). Measured (simple, general Jacobian): galaxy `galsim` 2.5e-6, `nufft`
/// 9.3e-6 of the peak; noise `galsim` 2.0e-3 σ, `nufft` 3.5e-5 σ. Tolerances: `nufft` ≤ 3e-5
/// of the peak and ≤ 2e-4 σ; on noise ≥ 10× closer than `galsim`.
#[test]
fn nufft_interpolation_is_closer_to_the_exact_transform() {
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
        let run = |i, noise| worst_against_exact(i, &jac, noise);
        let (g0, n0) = (
            run(Interpolation::Galsim, false),
            run(Interpolation::Nufft, false),
        );
        let (g1, n1) = (
            run(Interpolation::Galsim, true),
            run(Interpolation::Nufft, true),
        );
        println!(
            "{label} Jacobian: galaxy galsim {g0:.2e}, nufft {n0:.2e} of the peak; noise galsim \
             {g1:.2e}, nufft {n1:.2e} sigma"
        );
        assert!(n0 < 3e-5 && n1 < 2e-4, "{label}: nufft {n0:.2e}, {n1:.2e}");
        assert!(g1 > 10.0 * n1, "{label}: galsim {g1:.2e}, nufft {n1:.2e}");
    }
}
