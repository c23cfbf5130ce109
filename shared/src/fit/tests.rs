//! Known-answer tests of the fits (tolerances from `metacal-ngmix.md` §7).

use super::*;
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::observation::{MultiBandObsList, Observation, PsfObs};
use crate::rng::SfRng;
use crate::row::flags;
use crate::shape::{FWHM_PER_SIGMA, shear_matrix};

fn fwhm_to_t(fwhm: f64) -> f64 {
    let s = fwhm / FWHM_PER_SIGMA;
    2.0 * s * s
}

/// A GalSim-`ShearWCS`-like Jacobian: `(u, v) = scale · S(g) · (col, row)` about `(row0, col0)`.
fn sheared_jac(row0: f64, col0: f64, scale: f64, g1: f64, g2: f64) -> Jacobian {
    let s = shear_matrix(g1, g2);
    Jacobian::new(
        row0,
        col0,
        scale * s[1][1],
        scale * s[1][0],
        scale * s[0][1],
        scale * s[0][0],
    )
}

fn delta_psf() -> GMix {
    GMix {
        gauss: vec![Gauss2D {
            p: 1.0,
            v: 0.0,
            u: 0.0,
            irr: 0.0,
            irc: 0.0,
            icc: 0.0,
        }],
    }
}

fn dummy_psf(jac: &Jacobian) -> PsfObs {
    PsfObs::new(Image::zeros(5, 5), 1.0, jac.with_center(2.0, 2.0))
}

fn obs_of(im: Image, w: f64, jac: Jacobian) -> Observation {
    let psf = dummy_psf(&jac);
    Observation::simple(im, w, jac, psf)
}

fn rel(a: f64, b: f64) -> f64 {
    (a / b - 1.0).abs()
}

/// ngmix `test_ml_max_fitting_gauss_smoke`: noiseless Gaussian FWHM 0.9″, flux 400, 33×33,
/// sheared WCS (scale 0.25, g_wcs = (0.3, −0.2)), drawn without pixel, no PSF.
#[test]
fn lm_recovers_noiseless_gaussian_no_psf() {
    let jac = sheared_jac(16.0, 16.0, 0.25, 0.3, -0.2);
    let (g1, g2, t, f) = (0.12, -0.07, fwhm_to_t(0.9), 400.0);
    let truth = GMix::gauss(0.02, -0.03, g1, g2, t, f).unwrap();
    let obs = MultiBandObsList::single(obs_of(truth.render(33, 33, &jac), 1.0, jac));
    let mut rng = SfRng::from_seed(1);
    let fit = fit_gauss(&obs, &[vec![delta_psf()]], None, t, &[f], &mut rng, 2);
    assert_eq!(fit.flags, 0);
    assert!(
        (fit.g[0] - g1).abs() < 1e-5 && (fit.g[1] - g2).abs() < 1e-5,
        "{:?}",
        fit.g
    );
    assert!(
        rel(fit.t, t) < 1e-5 && rel(fit.flux[0], f) < 1e-5,
        "{} {}",
        fit.t,
        fit.flux[0]
    );
    assert!((fit.pars[0] - 0.02).abs() < 1e-5 && (fit.pars[1] + 0.03).abs() < 1e-5);
}

/// The same with a Gaussian PSF (FWHM 0.9″, slightly elliptical): pre-PSF parameters recovered.
#[test]
fn lm_recovers_noiseless_gaussian_with_psf() {
    let jac = sheared_jac(24.0, 24.0, 0.2, -0.1, 0.15);
    let psf = GMix::gauss(0.0, 0.0, 0.03, -0.02, fwhm_to_t(0.9), 1.0).unwrap();
    let (g1, g2, t, f) = (-0.2, 0.1, fwhm_to_t(0.7), 1000.0);
    let truth = GMix::gauss(-0.01, 0.015, g1, g2, t, f).unwrap();
    let im = truth.convolve(&psf).render(48, 48, &jac);
    let obs = MultiBandObsList::single(obs_of(im, 1.0, jac));
    let mut rng = SfRng::from_seed(2);
    let fit = fit_gauss(&obs, &[vec![psf]], None, t, &[f], &mut rng, 2);
    assert_eq!(fit.flags, 0);
    assert!(
        (fit.g[0] - g1).abs() < 1e-5 && (fit.g[1] - g2).abs() < 1e-5,
        "{:?}",
        fit.g
    );
    assert!(
        rel(fit.t, t) < 1e-5 && rel(fit.flux[0], f) < 1e-5,
        "{} {}",
        fit.t,
        fit.flux[0]
    );
}

/// Joint fit: band 0 has two epochs with different Jacobians and PSFs, band 1 one epoch with a
/// third; shape, size and centre are shared, each band gets its flux.
#[test]
fn multi_epoch_multi_band_joint_fit() {
    let (g1, g2, t) = (0.15, 0.05, 0.3);
    let fluxes = [500.0, 800.0];
    let jacs = [
        sheared_jac(20.3, 19.6, 0.11, 0.05, 0.02),
        Jacobian::new(21.1, 20.2, 0.0, 0.11, -0.11, 0.0), // rotated 90°
        sheared_jac(20.0, 20.0, 0.12, -0.03, 0.04),
    ];
    let psfs = [
        GMix::gauss(0.0, 0.0, 0.02, 0.0, 0.04, 1.0).unwrap(),
        GMix::gauss(0.01, 0.0, -0.03, 0.05, 0.06, 2.0).unwrap(),
        GMix::gauss(0.0, -0.01, 0.0, 0.02, 0.05, 1.0).unwrap(),
    ];
    let bands = [0usize, 0, 1];
    let mut mb = MultiBandObsList {
        bands: vec![vec![], vec![]],
    };
    let mut psf_lists = vec![vec![], vec![]];
    for k in 0..3 {
        let obj = GMix::gauss(0.01, -0.02, g1, g2, t, fluxes[bands[k]]).unwrap();
        let im = obj.convolve(&psfs[k]).render(41, 41, &jacs[k]);
        mb.bands[bands[k]].push(obs_of(im, 1.0, jacs[k]));
        psf_lists[bands[k]].push(psfs[k].clone());
    }
    let mut rng = SfRng::from_seed(3);
    let fit = fit_gauss(&mb, &psf_lists, None, 0.25, &[400.0, 900.0], &mut rng, 2);
    assert_eq!(fit.flags, 0);
    assert_eq!(fit.pars.len(), 7);
    assert!(
        (fit.g[0] - g1).abs() < 1e-5 && (fit.g[1] - g2).abs() < 1e-5,
        "{:?}",
        fit.g
    );
    assert!(rel(fit.t, t) < 1e-5);
    assert!(
        rel(fit.flux[0], 500.0) < 1e-5 && rel(fit.flux[1], 800.0) < 1e-5,
        "{:?}",
        fit.flux
    );
    assert!((fit.pars[0] - 0.01).abs() < 1e-6 && (fit.pars[1] + 0.02).abs() < 1e-6);
}

/// PSF fit of a point-sampled Gaussian is exact to 1e-6.
#[test]
fn psf_fit_exact_on_gaussian() {
    let jac = sheared_jac(15.5, 15.5, 0.11, 0.02, -0.01);
    let (g1, g2, t) = (0.04, -0.03, fwhm_to_t(0.178 * 1.3));
    let truth = GMix::gauss(0.003, -0.002, g1, g2, t, 1.0).unwrap();
    let psf = PsfObs::new(truth.render(32, 32, &jac), 1e6, jac);
    let mut rng = SfRng::from_seed(4);
    let fit = fit_psf(&psf, &mut rng, 2);
    assert_eq!(fit.flags, 0);
    assert!(
        (fit.g[0] - g1).abs() < 1e-6 && (fit.g[1] - g2).abs() < 1e-6,
        "{:?}",
        fit.g
    );
    assert!(
        rel(fit.t, t) < 1e-6 && rel(fit.flux, 1.0) < 1e-6,
        "{} {}",
        fit.t,
        fit.flux
    );
    assert!(rel(fit.gmix.t(), t) < 1e-6);
}

/// ngmix `test_admom`: Gaussian FWHM 0.9″, 107×107, 0.125″ pixels, sheared WCS.
#[test]
fn admom_recovers_gaussian() {
    let jac = sheared_jac(53.0, 53.0, 0.125, -0.15, 0.1);
    let (g1, g2, t) = (0.1, -0.2, fwhm_to_t(0.9));
    let truth = GMix::gauss(0.01, 0.02, g1, g2, t, 100.0).unwrap();
    let obs = obs_of(truth.render(107, 107, &jac), 1e4, jac);
    let mut rng = SfRng::from_seed(6);
    let res = admom(&obs, 0.5, &mut rng);
    assert_eq!(res.flags, 0);
    assert!(
        (res.g[0] - g1).abs() < 1.5e-6 && (res.g[1] - g2).abs() < 1.5e-6,
        "{:?}",
        res.g
    );
    assert!(rel(res.t, t) < 1e-6, "{} {}", res.t, t);
    assert!((res.rho4 - 2.0).abs() < 1e-5, "rho4 {}", res.rho4);
    assert!(rel(res.flux, 100.0) < 1e-5, "flux {}", res.flux);
    assert!((res.v - 0.01).abs() < 1e-5 && (res.u - 0.02).abs() < 1e-5);
    // PSF variant on the same image
    let psf = PsfObs::new(obs.image.clone(), 1e4, jac);
    let rp = admom_psf(&psf, 0.3, &mut rng);
    assert_eq!(rp.flags, 0);
    assert!(rel(rp.t, t) < 1e-6);
}

/// s2n of a noiseless fit equals sqrt(Σ m² w); for a round well-sampled Gaussian that is
/// F·sqrt(w·area/(2πT)) (∫N² = 1/(4πσ²) = 1/(2πT)).
#[test]
fn s2n_matches_analytic() {
    let scale = 0.1;
    let jac = Jacobian::from_scale(32.0, 32.0, scale);
    let (t, f, w) = (0.4, 50.0, 4.0);
    let truth = GMix::gauss(0.0, 0.0, 0.0, 0.0, t, f).unwrap();
    let obs = MultiBandObsList::single(obs_of(truth.render(65, 65, &jac), w, jac));
    let mut rng = SfRng::from_seed(7);
    let fit = fit_gauss(&obs, &[vec![delta_psf()]], None, t, &[f], &mut rng, 2);
    assert_eq!(fit.flags, 0);
    let expect = f * (w * scale * scale / (2.0 * std::f64::consts::PI * t)).sqrt();
    assert!(rel(fit.s2n, expect) < 1e-5, "{} vs {expect}", fit.s2n);
}

/// Covariance against the analytic Fisher matrix of a round centred Gaussian with uniform
/// weight w (no PSF), in the continuum limit: with I = w·area/(2πT) = w·area·∫N², the (F, T)
/// block decouples and gives var F = 2/I, var T = 4T²/(F²I), corr(F, T) = +1/√2, and
/// var v = T/(F²I). The fit's covariance is scaled by s² = Σr²/dof, which we recompute from the
/// exactly rendered best-fit model. Tolerance 3e-3 relative (fast-exp model, finite sampling,
/// g ≠ 0 exactly at the noisy best fit).
#[test]
fn covariance_matches_fisher() {
    let scale = 0.1;
    let jac = Jacobian::from_scale(40.0, 40.0, scale);
    let (t, f, sigma_pix) = (0.3, 2000.0, 0.05);
    let w = 1.0 / (sigma_pix * sigma_pix);
    let truth = GMix::gauss(0.0, 0.0, 0.0, 0.0, t, f).unwrap();
    let mut im = truth.render(81, 81, &jac);
    let mut rng = SfRng::from_seed(8);
    im.data_mut()
        .iter_mut()
        .for_each(|x| *x += sigma_pix * rng.normal());
    let obs = MultiBandObsList::single(obs_of(im.clone(), w, jac));
    let fit = fit_gauss(&obs, &[vec![delta_psf()]], None, t, &[f], &mut rng, 2);
    assert_eq!(fit.flags, 0);
    let best = fit.gmix(0).unwrap().render(81, 81, &jac);
    let chi2: f64 = best
        .data()
        .iter()
        .zip(im.data())
        .map(|(m, d)| (m - d) * (m - d) * w)
        .sum();
    let s2 = chi2 / (81.0 * 81.0 - 6.0);
    // Fisher at the best fit (the covariance is evaluated there)
    let (t, f) = (fit.t, fit.flux[0]);
    let i_ff = w * scale * scale / (2.0 * std::f64::consts::PI * t);
    let var_f = 2.0 / i_ff * s2;
    let var_t = 4.0 * t * t / (f * f * i_ff) * s2;
    // centroid: I_vv = w·area·F² ∫N² (v/σ²)² = F² I_FF / (2σ²) = F² I_FF / T
    let var_v = t / (f * f * i_ff) * s2;
    assert!(
        rel(fit.flux_err[0].powi(2), var_f) < 3e-3,
        "{} vs {var_f}",
        fit.flux_err[0].powi(2)
    );
    assert!(
        rel(fit.t_err.powi(2), var_t) < 3e-3,
        "{} vs {var_t}",
        fit.t_err.powi(2)
    );
    assert!(rel(fit.cov[0], var_v) < 3e-3, "{} vs {var_v}", fit.cov[0]);
    // pure-flux check at the truth: with T fixed the error would be sqrt(1/I); the joint fit
    // inflates it by sqrt(2) (I_FT < 0, so the F–T correlation is +1/√2)
    let corr = fit.cov[4 * 6 + 5] / (fit.cov[4 * 6 + 4] * fit.cov[5 * 6 + 5]).sqrt();
    assert!((corr - 0.5f64.sqrt()).abs() < 3e-3, "corr {corr}");
}

/// A 48×48 stamp at 0.11″ of the Gaussian (g = (0.1, 0.05), T = 0.05, flux `flux`) convolved
/// with a round PSF of T = 0.012, plus seeded white noise of σ `noise` (weight 1/σ²).
fn noisy_galaxy(flux: f64, noise: f64, seed: u64) -> (MultiBandObsList, GMix) {
    let jac = Jacobian::from_scale(24.0, 24.0, 0.11);
    let psf = GMix::gauss(0.0, 0.0, 0.0, 0.0, 0.012, 1.0).unwrap();
    let truth = GMix::gauss(0.0, 0.0, 0.1, 0.05, 0.05, flux).unwrap();
    let mut im = truth.convolve(&psf).render(48, 48, &jac);
    let mut rng = SfRng::from_seed(seed);
    im.data_mut()
        .iter_mut()
        .for_each(|x| *x += noise * rng.normal());
    let obs = MultiBandObsList::single(obs_of(im, 1.0 / (noise * noise), jac));
    (obs, psf)
}

/// With the paper's priors the noiseless fit still converges near the truth (the prior pulls g
/// toward 0 by a negligible amount at this S/N).
#[test]
fn fit_with_default_priors() {
    let (obs, psf) = noisy_galaxy(300.0, 0.01, 9);
    let mut rng = SfRng::from_seed(9);
    for _ in 0..48 * 48 {
        rng.normal(); // the draws of the noise: the fit's guesses follow them, as before
    }
    let pri = Priors::default();
    let fit = fit_gauss(&obs, &[vec![psf]], Some(&pri), 0.04, &[250.0], &mut rng, 2);
    assert_eq!(fit.flags, 0);
    assert!(
        (fit.g[0] - 0.1).abs() < 1e-3 && (fit.g[1] - 0.05).abs() < 1e-3,
        "{:?}",
        fit.g
    );
    assert!(
        fit.s2n > 1000.0 && fit.chi2per > 0.8 && fit.chi2per < 1.2,
        "{} {}",
        fit.s2n,
        fit.chi2per
    );
}

/// Bad input gives flags, not panics.
#[test]
fn bad_input_flags() {
    let jac = Jacobian::from_scale(10.0, 10.0, 0.11);
    let gm = GMix::gauss(0.0, 0.0, 0.0, 0.0, 0.05, 10.0).unwrap();
    let im = gm.render(21, 21, &jac);
    let mut rng = SfRng::from_seed(10);
    // all-zero weight
    let obs0 = obs_of(im.clone(), 0.0, jac);
    let f0 = fit_gauss(
        &MultiBandObsList::single(obs0.clone()),
        &[vec![gm.clone()]],
        None,
        0.05,
        &[10.0],
        &mut rng,
        2,
    );
    assert_ne!(f0.flags & flags::ZERO_WEIGHT, 0);
    assert_ne!(f0.flags & flags::GAL_FAILURE, 0);
    assert_ne!(admom(&obs0, 0.05, &mut rng).flags & flags::ZERO_WEIGHT, 0);
    let p0 = fit_psf(&PsfObs::new(im.clone(), 0.0, jac), &mut rng, 2);
    assert_ne!(p0.flags & flags::ZERO_WEIGHT, 0);
    assert_ne!(p0.flags & flags::PSF_FAILURE, 0);
    // NaN pixel
    let mut bad = im.clone();
    bad.set(3, 4, f64::NAN);
    let obsn = obs_of(bad.clone(), 1.0, jac);
    let fnan = fit_gauss(
        &MultiBandObsList::single(obsn.clone()),
        &[vec![gm.clone()]],
        None,
        0.05,
        &[10.0],
        &mut rng,
        2,
    );
    assert_ne!(fnan.flags & flags::NONFINITE_INPUT, 0);
    assert_ne!(
        admom(&obsn, 0.05, &mut rng).flags & flags::NONFINITE_INPUT,
        0
    );
    assert_ne!(
        fit_psf(&PsfObs::new(bad.clone(), 1.0, jac), &mut rng, 1).flags & flags::NONFINITE_INPUT,
        0
    );
    // a NaN pixel with zero weight is simply dropped
    let mut w = Image::filled(21, 21, 1.0);
    w.set(3, 4, 0.0);
    let obsz = Observation::try_new(bad, w, None, None, jac, dummy_psf(&jac)).unwrap();
    assert_eq!(admom(&obsz, 0.05, &mut rng).flags, 0);
    // an all-zero PSF image cannot be fitted: flagged, no panic
    let pz = fit_psf(&PsfObs::new(Image::zeros(21, 21), 1.0, jac), &mut rng, 2);
    assert_ne!(pz.flags & flags::PSF_FAILURE, 0);
    assert!(admom_psf(&PsfObs::new(Image::zeros(21, 21), 1.0, jac), 0.05, &mut rng).flags != 0);
    // missing PSF list, empty observation list
    let f1 = fit_gauss(
        &MultiBandObsList::single(obs_of(im.clone(), 1.0, jac)),
        &[],
        None,
        0.05,
        &[10.0],
        &mut rng,
        1,
    );
    assert_ne!(f1.flags & flags::PSF_FAILURE, 0);
    let f2 = fit_gauss(
        &MultiBandObsList::default(),
        &[],
        None,
        0.05,
        &[],
        &mut rng,
        1,
    );
    assert_ne!(f2.flags, 0);
    // pure-noise image: whatever happens, no panic and finite or flagged output
    let noise = Image::from_fn(21, 21, |_, _| rng.normal());
    let fz = fit_gauss(
        &MultiBandObsList::single(obs_of(noise.clone(), 1.0, jac)),
        &[vec![gm.clone()]],
        None,
        0.05,
        &[10.0],
        &mut rng,
        2,
    );
    assert!(fz.flags != 0 || fz.pars.iter().all(|p| p.is_finite()));
    let _ = admom(&obs_of(noise, 1.0, jac), 0.05, &mut rng);
}

/// On-CPU time of this thread in seconds (Linux `/proc/thread-self/schedstat`), so the figure
/// is not inflated by other processes on a loaded machine; NaN elsewhere.
fn thread_cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| {
            s.split_whitespace()
                .next()
                .and_then(|t| t.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |ns| ns * 1e-9)
}

/// Timing of the galaxy and PSF fits on a 64×64 stamp with a 1-Gaussian PSF.
/// Run: `cargo test -p shearfarm --release --lib fit::tests::timing -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing() {
    let jac = Jacobian::from_scale(31.5, 31.5, 0.11);
    let psf_g = GMix::gauss(0.0, 0.0, 0.0, 0.0, fwhm_to_t(0.2), 1.0).unwrap();
    let truth = GMix::gauss(0.02, -0.01, 0.1, -0.05, 0.08, 300.0).unwrap();
    let mut rng = SfRng::from_seed(11);
    let mut im = truth.convolve(&psf_g).render(64, 64, &jac);
    im.data_mut()
        .iter_mut()
        .for_each(|x| *x += 0.05 * rng.normal());
    let obs = MultiBandObsList::single(obs_of(im, 400.0, jac));
    let psfobs = PsfObs::new(psf_g.render(64, 64, &jac), 1e6, jac);
    let n = 2000;
    let (t0, c0) = (std::time::Instant::now(), thread_cpu_seconds());
    let mut nfev = 0;
    for _ in 0..n {
        let f = fit_gauss(
            &obs,
            &[vec![psf_g.clone()]],
            Some(&Priors::default()),
            0.07,
            &[280.0],
            &mut rng,
            2,
        );
        nfev += f.nfev;
    }
    let dt = t0.elapsed().as_secs_f64() / n as f64;
    let dc = (thread_cpu_seconds() - c0) / n as f64;
    println!(
        "gauss fit 64x64: {:.1} us/fit wall, {:.1} us cpu, mean nfev {:.1}",
        dt * 1e6,
        dc * 1e6,
        nfev as f64 / n as f64
    );
    let (t0, c0) = (std::time::Instant::now(), thread_cpu_seconds());
    let mut nfev = 0;
    for _ in 0..n {
        nfev += fit_psf(&psfobs, &mut rng, 2).nfev;
    }
    let dt = t0.elapsed().as_secs_f64() / n as f64;
    let dc = (thread_cpu_seconds() - c0) / n as f64;
    println!(
        "psf fit 64x64: {:.1} us/fit wall, {:.1} us cpu, mean nfev {:.1}",
        dt * 1e6,
        dc * 1e6,
        nfev as f64 / n as f64
    );
    let o = &obs.bands[0][0];
    let (t0, c0) = (std::time::Instant::now(), thread_cpu_seconds());
    let mut np = 0;
    for _ in 0..n {
        np += super::model::Pixels::new(&o.image, &o.weight, &o.jacobian)
            .unwrap()
            .len();
    }
    let dt = t0.elapsed().as_secs_f64() / n as f64;
    let dc = (thread_cpu_seconds() - c0) / n as f64;
    println!(
        "pixel setup 64x64: {:.1} us wall, {:.1} us cpu ({np} px)",
        dt * 1e6,
        dc * 1e6
    );
    let (t0, c0) = (std::time::Instant::now(), thread_cpu_seconds());
    let mut it = 0;
    for _ in 0..n {
        it += admom(o, 0.1, &mut rng).niter;
    }
    let dt = t0.elapsed().as_secs_f64() / n as f64;
    let dc = (thread_cpu_seconds() - c0) / n as f64;
    println!(
        "admom 64x64: {:.1} us wall, {:.1} us cpu, mean niter {:.1}",
        dt * 1e6,
        dc * 1e6,
        it as f64 / n as f64
    );
}

/// Statistical check of the errors: 400 noise realisations of a PSF-convolved Gaussian at
/// S/N ≈ 40 with the paper's priors off; the scatter of g1, T and flux must match the mean
/// reported errors within 10% (≈ 3σ for 400 samples), and the mean g1 the truth within 3σ of
/// the mean. Run: `cargo test -p shearfarm --lib fit::tests::error_calibration -- --ignored --nocapture`.
#[test]
#[ignore]
fn error_calibration() {
    let jac = Jacobian::from_scale(23.5, 23.5, 0.11);
    let psf = GMix::gauss(0.0, 0.0, 0.0, 0.0, 0.0114, 1.0).unwrap();
    let (g1, g2, t, f) = (0.1, -0.05, 0.06, 100.0);
    let clean = GMix::gauss(0.0, 0.0, g1, g2, t, f)
        .unwrap()
        .convolve(&psf)
        .render(48, 48, &jac);
    let sigma = 0.4;
    let mut rng = SfRng::from_seed(12);
    let (mut s, mut s2, mut e2) = ([0.0; 3], [0.0; 3], [0.0; 3]);
    let (mut n, mut nfail, mut s2n) = (0.0, 0, 0.0);
    for _ in 0..400 {
        let mut im = clean.clone();
        im.data_mut()
            .iter_mut()
            .for_each(|x| *x += sigma * rng.normal());
        let obs = MultiBandObsList::single(obs_of(im, 1.0 / (sigma * sigma), jac));
        let fit = fit_gauss(&obs, &[vec![psf.clone()]], None, t, &[f], &mut rng, 2);
        if fit.flags != 0 {
            nfail += 1;
            continue;
        }
        let vals = [fit.g[0], fit.t, fit.flux[0]];
        let errs = [fit.g_cov[0].sqrt(), fit.t_err, fit.flux_err[0]];
        for k in 0..3 {
            s[k] += vals[k];
            s2[k] += vals[k] * vals[k];
            e2[k] += errs[k] * errs[k];
        }
        s2n += fit.s2n;
        n += 1.0;
    }
    println!("failures {nfail}/400, mean s2n {:.1}", s2n / n);
    for (k, name) in ["g1", "T", "flux"].iter().enumerate() {
        let mean = s[k] / n;
        let sd = (s2[k] / n - mean * mean).sqrt();
        let rms_err = (e2[k] / n).sqrt();
        println!(
            "{name}: mean {mean:.5} scatter {sd:.5} mean error {rms_err:.5} ratio {:.3}",
            sd / rms_err
        );
        assert!(
            (sd / rms_err - 1.0).abs() < 0.1,
            "{name}: scatter/error = {}",
            sd / rms_err
        );
    }
    let m1 = s[0] / n;
    let sd1 = (s2[0] / n - m1 * m1).sqrt();
    assert!(
        (m1 - g1).abs() < 3.0 * sd1 / n.sqrt() + 1e-3,
        "mean g1 {m1}"
    );
    assert!(nfail < 4, "{nfail} failures");
}

/// A two-component, off-centre PSF mixture: its centroid is removed and fluxes normalised, so the
/// pre-PSF parameters (centre included) are still recovered exactly.
#[test]
fn lm_recovers_gaussian_with_two_component_psf() {
    let jac = sheared_jac(20.0, 20.0, 0.11, 0.05, 0.05);
    let mut psf = GMix::gauss(0.02, 0.01, 0.0, 0.03, 0.015, 0.7).unwrap();
    psf.gauss.push(Gauss2D {
        p: 0.3,
        v: 0.05,
        u: -0.02,
        irr: 0.05,
        irc: 0.005,
        icc: 0.06,
    });
    let (g1, g2, t, f) = (0.05, 0.2, 0.05, 200.0);
    let truth = GMix::gauss(0.01, 0.0, g1, g2, t, f).unwrap();
    let im = truth.convolve(&psf).render(41, 41, &jac);
    let obs = MultiBandObsList::single(obs_of(im, 1.0, jac));
    let mut rng = SfRng::from_seed(13);
    let fit = fit_gauss(&obs, &[vec![psf]], None, 0.04, &[150.0], &mut rng, 2);
    assert_eq!(fit.flags, 0);
    assert!(
        (fit.g[0] - g1).abs() < 1e-5 && (fit.g[1] - g2).abs() < 1e-5,
        "{:?}",
        fit.g
    );
    assert!(rel(fit.t, t) < 1e-5 && rel(fit.flux[0], f) < 1e-5);
    assert!((fit.pars[0] - 0.01).abs() < 1e-6 && fit.pars[1].abs() < 1e-6);
}

/// A Gaussian fit of one [`noisy_galaxy`] under the paper's priors (T guess 0.04, flux guess
/// `guess_flux`, two tries, guesses from `seed`) with the stopping rule `stop`.
fn fit_noisy(
    (obs, psf): &(MultiBandObsList, GMix),
    guess_flux: f64,
    seed: u64,
    stop: super::Stopping,
) -> super::GaussFit {
    super::fit_gauss_from(
        obs,
        &[vec![psf.clone()]],
        Some(&Priors::default()),
        None,
        0.04,
        &[guess_flux],
        &mut SfRng::from_seed(seed),
        2,
        stop,
    )
}

/// A galaxy whose data have negative flux, fitted with the paper's flat flux prior (F > 0):
/// the fit is held at the bound, and every stopping rule reports `AT_BOUND` (before, the
/// tolerance rules returned it as converged).
#[test]
fn fit_pinned_at_a_flat_prior_bound_is_flagged() {
    let galaxy = noisy_galaxy(-300.0, 0.01, 19);
    for conv in [
        super::Convergence::Tight,
        super::Convergence::Minpack,
        super::Convergence::Ngmix,
    ] {
        let fit = fit_noisy(&galaxy, 250.0, 5, conv.into());
        assert!(
            fit.flags & flags::AT_BOUND != 0 && fit.flags & flags::GAL_FAILURE != 0,
            "{conv:?}: {}",
            flags::describe(fit.flags)
        );
        assert!(fit.nfev > 2, "{conv:?}: nfev summed over tries");
    }
}

/// The three stopping rules on one noisy galaxy: all converge unflagged; `tight` sits at the
/// minimum (its χ² is the lowest, to rounding); the tolerance rules stop within a small
/// fraction of σ_g of it, and `minpack` at ftol = xtol = 1e-10 lands on it.
#[test]
fn stopping_rules_agree_at_the_minimum() {
    let galaxy = noisy_galaxy(300.0, 1.0, 29);
    let fit = |stop: super::Stopping| fit_noisy(&galaxy, 250.0, 6, stop);
    let tight = fit(super::Convergence::Tight.into());
    assert_eq!(tight.flags, 0, "{}", flags::describe(tight.flags));
    let sigma = tight.g_cov[0].sqrt();
    for (stop, within) in [
        (super::Convergence::Minpack.into(), 0.3),
        (super::Convergence::Ngmix.into(), 0.3),
        (
            super::Stopping {
                convergence: super::Convergence::Minpack,
                tol: 1e-10,
            },
            1e-4,
        ),
    ] {
        let f = fit(stop);
        assert_eq!(f.flags, 0, "{stop:?}: {}", flags::describe(f.flags));
        let d = (f.g[0] - tight.g[0]).abs().max((f.g[1] - tight.g[1]).abs());
        assert!(d < within * sigma, "{stop:?}: |Δg| = {d:e}, σ = {sigma:e}");
        assert!(
            f.chi2per >= tight.chi2per * (1.0 - 1e-12),
            "{stop:?}: χ² below tight's"
        );
    }
}

/// `tight-secant` (issue 18) against `tight` on noisy galaxies of S/N ≈ 10–40: the same minimum
/// (|Δg| ≤ 1e-5 σ_g; measured ≤ 5.7e-7 σ) and fewer LM evaluations in all (measured: 148
/// against 220 over the 16 fits). The secant steps start only within 0.1 σ of the minimum, so
/// the start and the basin are `tight`'s.
#[test]
fn secant_steps_reach_tights_minimum_in_fewer_evaluations() {
    let (mut n_tight, mut n_secant, mut worst) = (0u32, 0u32, 0.0f64);
    for (k, flux) in [60.0, 100.0, 150.0, 250.0].into_iter().enumerate() {
        for seed in 0..4u64 {
            let galaxy = noisy_galaxy(flux, 1.0, 100 + 10 * k as u64 + seed);
            let fit = |conv: super::Convergence| fit_noisy(&galaxy, flux, 6, conv.into());
            let (t, s) = (
                fit(super::Convergence::Tight),
                fit(super::Convergence::TightSecant),
            );
            assert_eq!(t.flags, s.flags, "flux {flux}, seed {seed}");
            if t.flags != 0 {
                continue;
            }
            let sigma = t.g_cov[0].sqrt().min(t.g_cov[2].sqrt());
            let d = (t.g[0] - s.g[0]).abs().max((t.g[1] - s.g[1]).abs()) / sigma;
            worst = worst.max(d);
            n_tight += t.nfev;
            n_secant += s.nfev;
        }
    }
    println!("LM evaluations: tight {n_tight}, tight-secant {n_secant}; worst |Δg| {worst:.1e} σ");
    assert!(worst < 1e-5, "|Δg| = {worst:e} σ");
    assert!(
        n_secant < n_tight,
        "secant {n_secant} against tight {n_tight}"
    );
}
