//! Known-answer tests of the metacal operator (analytic Gaussians), noise symmetrisation,
//! masks and bad input. Target-recipe tests are in `tests_target.rs`.

use super::*;
use crate::jacobian::Jacobian;
use crate::row::MetacalType;

/// Point-sampled 2-D Gaussian (density × pixel area) with world covariance
/// `[[cuu, cuv], [cuv, cvv]]` (arcsec²), centred at pixel `(r0, c0)`.
pub(crate) fn gauss_cov_image(
    nr: usize,
    nc: usize,
    jac: &Jacobian,
    cov: [f64; 3],
    flux: f64,
    r0: f64,
    c0: f64,
) -> Image {
    let [cuu, cuv, cvv] = cov;
    let det = cuu * cvv - cuv * cuv;
    let (iuu, iuv, ivv) = (cvv / det, -cuv / det, cuu / det);
    let j = jac.with_center(r0, c0);
    let norm = flux * j.area() / (2.0 * std::f64::consts::PI * det.sqrt());
    Image::from_fn(nr, nc, |r, c| {
        let (v, u) = j.vu(r as f64, c as f64);
        norm * (-0.5 * (iuu * u * u + 2.0 * iuv * u * v + ivv * v * v)).exp()
    })
}

/// Shear a world covariance by the reduced-shear matrix S: C' = S C Sᵀ.
pub(crate) fn shear_cov(cov: [f64; 3], g1: f64, g2: f64) -> [f64; 3] {
    let f = 1.0 / (1.0 - g1 * g1 - g2 * g2).sqrt();
    let s = [[f * (1.0 + g1), f * g2], [f * g2, f * (1.0 - g1)]];
    let c = [[cov[0], cov[1]], [cov[1], cov[2]]];
    let mut o = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            for k in 0..2 {
                for l in 0..2 {
                    o[i][j] += s[i][k] * c[k][l] * s[j][l];
                }
            }
        }
    }
    [o[0][0], o[0][1], o[1][1]]
}

pub(crate) struct Setup {
    pub obs: Observation,
    pub gal_cov: [f64; 3],
    pub flux: f64,
}

/// Gaussian galaxy (σ_g, ellipticity via covariance) ⊗ round Gaussian PSF (σ_p), both
/// point-sampled, noiseless, on an n×n stamp of `scale` arcsec pixels; the galaxy is centred at
/// the stamp centre plus `(dr, dc)` pixels.
pub(crate) fn setup(
    n: usize,
    scale: f64,
    sigma_g: f64,
    sigma_p: f64,
    gal_g: (f64, f64),
    off: (f64, f64),
) -> Setup {
    let c = (n as f64 - 1.0) / 2.0;
    setup_jac(
        n,
        Jacobian::from_scale(c, c, scale),
        sigma_g,
        sigma_p,
        gal_g,
        off,
    )
}

/// As [`setup`] with a general Jacobian (shared by image and PSF).
pub(crate) fn setup_jac(
    n: usize,
    jac: Jacobian,
    sigma_g: f64,
    sigma_p: f64,
    gal_g: (f64, f64),
    off: (f64, f64),
) -> Setup {
    let gal_cov = shear_cov(
        [sigma_g * sigma_g, 0.0, sigma_g * sigma_g],
        gal_g.0,
        gal_g.1,
    );
    let sp2 = sigma_p * sigma_p;
    let obs_cov = [gal_cov[0] + sp2, gal_cov[1], gal_cov[2] + sp2];
    let flux = 1000.0;
    let c = (n as f64 - 1.0) / 2.0;
    let image = gauss_cov_image(n, n, &jac, obs_cov, flux, c + off.0, c + off.1);
    let np = n;
    let pjac = jac.with_center((np as f64 - 1.0) / 2.0, (np as f64 - 1.0) / 2.0);
    let pc = (np as f64 - 1.0) / 2.0;
    let psf_img = gauss_cov_image(np, np, &pjac, [sp2, 0.0, sp2], 1.0, pc, pc);
    let psf = PsfObs::new(psf_img, 1e6, pjac);
    Setup {
        obs: Observation::simple(image, 1e4, jac, psf),
        gal_cov,
        flux,
    }
}

/// Known answer with a general (rotated, sheared, flipped-handedness) WCS: the metacal shear
/// acts in world (u, v) coordinates, so each type must equal the analytic world-sheared galaxy
/// ⊗ target drawn through the same Jacobian, to 5e-6 of the peak (measured ~8e-7).
#[test]
fn gaussian_known_answer_general_wcs() {
    for jac in [
        Jacobian::new(23.5, 23.5, 0.19, -0.03, 0.02, 0.21),
        Jacobian::new(23.5, 23.5, 0.0, 0.2, 0.2, 0.0), // u along rows: a transposed grid
    ] {
        let s = setup_jac(48, jac, 0.297, 0.382, (0.08, 0.03), (0.0, 0.0));
        let res = metacal(&s.obs, &nofix(), &mut SfRng::from_seed(1)).unwrap();
        let sig = res.target_sigma;
        for t in MetacalType::ALL {
            let (g1, g2) = t.shear(0.01);
            let gc = shear_cov(s.gal_cov, g1, g2);
            let cov = [gc[0] + sig * sig, gc[1], gc[2] + sig * sig];
            let expect = gauss_cov_image(48, 48, &jac, cov, s.flux, 23.5, 23.5);
            let err = max_abs_diff(&res.obs[t as usize].image, &expect) / expect.max();
            eprintln!("general wcs {}: {err:.2e}", t.name());
            assert!(err < 5e-6, "{} jac {:?}: {err:.3e}", t.name(), jac);
        }
    }
}

fn max_abs_diff(a: &Image, b: &Image) -> f64 {
    a.data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn nofix() -> MetacalConfig {
    MetacalConfig {
        fixnoise: false,
        ..Default::default()
    }
}

/// Main accuracy test: noiseless Gaussian galaxy ⊗ Gaussian PSF. The metacal noshear image must
/// equal the analytic galaxy ⊗ dilated target (point-sampled), and every sheared type the
/// analytic sheared galaxy (covariance sheared about the stamp centre, including the centroid
/// shift of an off-centre object) ⊗ target, to 5e-6 of the peak (measured ~1.1e-6).
#[test]
fn gaussian_known_answer_all_types() {
    let s = setup(48, 0.2, 0.297, 0.382, (0.1, -0.05), (0.3, -0.6));
    let mut rng = SfRng::from_seed(1);
    let res = metacal(&s.obs, &nofix(), &mut rng).unwrap();
    let sig = res.target_sigma;
    let n = 48;
    let c = (n as f64 - 1.0) / 2.0;
    for t in MetacalType::ALL {
        let (g1, g2) = t.shear(0.01);
        let gc = shear_cov(s.gal_cov, g1, g2);
        let cov = [gc[0] + sig * sig, gc[1], gc[2] + sig * sig];
        // The centroid offset (u, v) moves to S·(u, v).
        let (du, dv) = (-0.6 * 0.2, 0.3 * 0.2);
        let f = 1.0 / (1.0 - g1 * g1 - g2 * g2).sqrt();
        let (su, sv) = (
            f * ((1.0 + g1) * du + g2 * dv),
            f * (g2 * du + (1.0 - g1) * dv),
        );
        let expect = gauss_cov_image(
            n,
            n,
            &s.obs.jacobian,
            cov,
            s.flux,
            c + sv / 0.2,
            c + su / 0.2,
        );
        let got = &res.obs[t as usize].image;
        let peak = expect.max();
        let err = max_abs_diff(got, &expect) / peak;
        eprintln!("known answer {}: max |Δ|/peak = {err:.2e}", t.name());
        assert!(err < 5e-6, "{}: max |Δ| = {err:.3e} of the peak", t.name());
    }
}

fn noisy(s: &Setup, sigma_n: f64, seed: u64) -> (Observation, Image) {
    let mut rng = SfRng::from_seed(seed);
    let (n, _) = s.obs.image.shape();
    let mut obs = s.obs.clone();
    for v in obs.image.data_mut() {
        *v += sigma_n * rng.normal();
    }
    obs.weight = Image::filled(n, n, 1.0 / (sigma_n * sigma_n));
    let noise = Image::from_fn(n, n, |_, _| sigma_n * rng.normal());
    (obs, noise)
}

/// ngmix `test_metacal_noise_image`: with a supplied noise image,
/// `metacal(obs, fixnoise) == metacal(obs, no fixnoise) + rot90(metacal(rot90(noise, 1)), 3)`
/// for every type (here to 1e-12 of the peak: the complex-field trick is the same operator).
#[test]
fn fixnoise_identity_with_noise_image() {
    let s = setup(32, 0.263, 0.3, 0.382, (0.0, 0.0), (0.0, 0.0));
    let (mut obs, noise) = noisy(&s, 0.5, 3);
    obs.noise = Some(noise.clone());
    let mut rng = SfRng::from_seed(9);
    let cfg = MetacalConfig {
        use_noise_image: true,
        ..Default::default()
    };
    let r = metacal(&obs, &cfg, &mut rng).unwrap();
    let a = metacal(&obs, &nofix(), &mut rng).unwrap();
    let mut nobs = obs.clone();
    nobs.image = noise.rot90(1);
    let b = metacal(&nobs, &nofix(), &mut rng).unwrap();
    let peak = a.obs[0].image.max();
    for t in 0..5 {
        let mut expect = a.obs[t].image.clone();
        expect.add_assign(&b.obs[t].image.rot90(3));
        let err = max_abs_diff(&r.obs[t].image, &expect) / peak;
        assert!(err < 1e-12, "type {t}: {err:e}");
        // The output image differs from the input and from the no-fixnoise result.
        assert!(max_abs_diff(&r.obs[t].image, &a.obs[t].image) > 1e-3 * peak);
        // Weight exactly halved; noise image carried over unprocessed.
        assert!(
            r.obs[t]
                .weight
                .data()
                .iter()
                .zip(obs.weight.data())
                .all(|(x, y)| *x == y / 2.0)
        );
        assert_eq!(r.obs[t].noise.as_ref(), Some(&noise));
    }
    assert_eq!(a.obs[0].weight, obs.weight);
}

/// The simulated noise field (no noise image) is `N(0,1)·sqrt(1/w)` drawn row-major from the
/// rng, so the identity holds with the same draws; fixed seeds give identical results.
#[test]
fn fixnoise_identity_simulated_and_deterministic() {
    let s = setup(32, 0.263, 0.3, 0.382, (0.05, 0.0), (0.0, 0.0));
    let (obs, _) = noisy(&s, 0.5, 4);
    let r = metacal(&obs, &MetacalConfig::default(), &mut SfRng::from_seed(77)).unwrap();
    let r2 = metacal(&obs, &MetacalConfig::default(), &mut SfRng::from_seed(77)).unwrap();
    assert_eq!(r, r2);
    let r3 = metacal(&obs, &MetacalConfig::default(), &mut SfRng::from_seed(78)).unwrap();
    assert_ne!(r.obs[1].image, r3.obs[1].image);
    let noise = simulate_noise(&obs.weight, &mut SfRng::from_seed(77));
    let mut rng = SfRng::from_seed(1);
    let a = metacal(&obs, &nofix(), &mut rng).unwrap();
    let mut nobs = obs.clone();
    nobs.image = noise.rot90(1);
    let b = metacal(&nobs, &nofix(), &mut rng).unwrap();
    let peak = a.obs[0].image.max();
    for t in 0..5 {
        let mut expect = a.obs[t].image.clone();
        expect.add_assign(&b.obs[t].image.rot90(3));
        assert!(max_abs_diff(&r.obs[t].image, &expect) / peak < 1e-12);
    }
    // use_noise_image = false ignores obs.noise and draws from the rng.
    let mut with_noise = obs.clone();
    with_noise.noise = Some(Image::filled(32, 32, 123.0));
    let cfg = MetacalConfig {
        use_noise_image: false,
        ..Default::default()
    };
    let r4 = metacal(&with_noise, &cfg, &mut SfRng::from_seed(77)).unwrap();
    assert_eq!(r4.obs[2].image, r.obs[2].image);
}

/// Masked / zero-weight pixels are replaced by their 180°-symmetric partner (or 0 when that
/// is bad too) before the operator: for a centred round galaxy a masked hot pixel leaves the
/// result unchanged; a masked symmetric pair equals the result for an image with both zeroed.
#[test]
fn masked_pixels_are_filled_symmetrically() {
    let s = setup(32, 0.263, 0.3, 0.382, (0.0, 0.0), (0.0, 0.0));
    let clean = metacal(&s.obs, &nofix(), &mut SfRng::from_seed(1)).unwrap();
    let mut bad = s.obs.clone();
    bad.image.set(14, 17, 1e6);
    bad.weight.set(14, 17, 0.0);
    let mut m = vec![0u32; 32 * 32];
    bad.image.set(3, 5, f64::MAX / 1e10);
    m[3 * 32 + 5] = 1;
    bad.bmask = Some(m);
    let r = metacal(&bad, &nofix(), &mut SfRng::from_seed(1)).unwrap();
    let peak = clean.obs[0].image.max();
    for t in 0..5 {
        assert!(max_abs_diff(&r.obs[t].image, &clean.obs[t].image) / peak < 1e-13);
    }
    // Both pixels of a symmetric pair bad: filled with 0.
    let mut pair = s.obs.clone();
    pair.weight.set(10, 12, 0.0);
    pair.weight.set(21, 19, 0.0);
    pair.image.set(10, 12, 5.0);
    let mut zeroed = s.obs.clone();
    zeroed.image.set(10, 12, 0.0);
    zeroed.image.set(21, 19, 0.0);
    let a = metacal(&pair, &nofix(), &mut SfRng::from_seed(1)).unwrap();
    let b = metacal(&zeroed, &nofix(), &mut SfRng::from_seed(1)).unwrap();
    assert!(max_abs_diff(&a.obs[1].image, &b.obs[1].image) / peak < 1e-13);
}

/// Bad input gives typed errors naming the problem, never a panic.
#[test]
fn bad_input_errors() {
    let s = setup(32, 0.263, 0.3, 0.382, (0.0, 0.0), (0.0, 0.0));
    let cfg = MetacalConfig::default();
    let mut rng = SfRng::from_seed(1);
    let err = |o: &Observation, c: &MetacalConfig| {
        metacal(o, c, &mut SfRng::from_seed(1))
            .unwrap_err()
            .to_string()
    };

    let mut o = s.obs.clone();
    o.image.set(3, 3, f64::NAN);
    assert!(err(&o, &cfg).contains("non-finite"), "{}", err(&o, &cfg));

    let mut o = s.obs.clone();
    o.psf.image.scale(-1.0);
    assert!(
        err(&o, &cfg).contains("PSF image sums to"),
        "{}",
        err(&o, &cfg)
    );
    let mut o = s.obs.clone();
    o.psf.image = Image::zeros(32, 32);
    assert!(err(&o, &cfg).contains("PSF image sums to"));

    let mut o = s.obs.clone();
    o.weight = Image::zeros(32, 32);
    assert!(err(&o, &cfg).contains("all weights"));

    let jac = s.obs.jacobian;
    let rect = Observation::simple(Image::filled(32, 30, 1.0), 1.0, jac, s.obs.psf.clone());
    assert!(err(&rect, &cfg).contains("square"), "{}", err(&rect, &cfg));
    // A rectangular stamp works without fixnoise.
    assert!(metacal(&rect, &nofix(), &mut rng).is_ok());

    let mut o = s.obs.clone();
    o.weight = Image::filled(31, 32, 1.0);
    assert!(matches!(
        metacal(&o, &cfg, &mut rng),
        Err(Error::ShapeMismatch { what: "weight", .. })
    ));

    let mut o = s.obs.clone();
    o.psf.image.set(0, 0, f64::INFINITY);
    assert!(err(&o, &cfg).contains("PSF image has non-finite"));

    let mut o = s.obs.clone();
    o.jacobian.dudcol = 0.0;
    o.jacobian.dvdrow = 0.0;
    assert!(err(&o, &cfg).contains("singular"));
}

/// Output PSF: the dilated target point-sampled on the PSF stamp, flux = sum(psf), Jacobian
/// centre at the stamp centre, weight (5e4/max)²; the target σ is 1.02 × the undilated one.
#[test]
fn output_psf_is_the_dilated_target() {
    let s = setup(32, 0.263, 0.3, 0.382, (0.0, 0.0), (0.0, 0.0));
    let mut o = s.obs.clone();
    o.psf.image.scale(3.0);
    o.psf.jacobian.row0 = 3.0;
    let r = metacal(&o, &nofix(), &mut SfRng::from_seed(1)).unwrap();
    let st = target_sigma(&o.psf, TargetPsf::Gauss).unwrap();
    assert!((r.target_sigma / (st * 1.02) - 1.0).abs() < 1e-14);
    let p = &r.obs[3].psf;
    let c = 15.5;
    assert_eq!((p.jacobian.row0, p.jacobian.col0), (c, c));
    let sig = r.target_sigma;
    let expect = gauss_cov_image(
        32,
        32,
        &o.psf.jacobian,
        [sig * sig, 0.0, sig * sig],
        3.0,
        c,
        c,
    );
    assert!(max_abs_diff(&p.image, &expect) < 1e-14);
    let w = (5e4 / o.psf.image.max()).powi(2);
    assert!(p.weight.data().iter().all(|&x| (x / w - 1.0).abs() < 1e-12));
    // psf_noise adds one field, shared by all types.
    let cfg = MetacalConfig {
        fixnoise: false,
        psf_noise: true,
        ..Default::default()
    };
    let rn = metacal(&o, &cfg, &mut SfRng::from_seed(1)).unwrap();
    assert_ne!(rn.obs[0].psf.image, p.image);
    assert_eq!(rn.obs[0].psf.image, rn.obs[4].psf.image);
}

/// Multi-band, multi-epoch: each epoch is processed independently with its own target.
#[test]
fn multiband_each_epoch_own_target() {
    let a = setup(32, 0.263, 0.3, 0.382, (0.0, 0.0), (0.0, 0.0));
    let b = setup(32, 0.263, 0.3, 0.5, (0.0, 0.0), (0.0, 0.0));
    let mb = MultiBandObsList {
        bands: vec![vec![a.obs.clone(), b.obs.clone()], vec![b.obs.clone()]],
    };
    let cfg = nofix();
    let out = metacal_multiband(&mb, &cfg, &mut SfRng::from_seed(1)).unwrap();
    let ra = metacal(&a.obs, &cfg, &mut SfRng::from_seed(1)).unwrap();
    let rb = metacal(&b.obs, &cfg, &mut SfRng::from_seed(1)).unwrap();
    for (t, o) in out.iter().enumerate() {
        assert_eq!(o.bands.len(), 2);
        assert_eq!(o.bands[0][0], ra.obs[t]);
        assert_eq!(o.bands[0][1], rb.obs[t]);
        assert_eq!(o.bands[1][0], rb.obs[t]);
    }
    assert_ne!(out[0].bands[0][0].psf.image, out[0].bands[0][1].psf.image);
}

/// A PSF image with its own Jacobian (rotated by 30°, at the image's 0.2″ scale and at a
/// coarser 0.25″ scale): its k-grid is read through its own Jacobian. A round Gaussian PSF is
/// the same world profile whatever the PSF grid, so all types still match the analytic answer,
/// to 5e-5 of the peak: here even noshear reads the PSF between its grid points, so the
/// Quintic k-interpolation error (GalSim's own, ~1e-5 of F(0)) shows; measured 3e-5 at 30°,
/// 8e-6 at 5°, 9e-7 at 0° and 90° (exact grid points). (A PSF sampled *finer* than the image has maxk beyond the image's
/// Nyquist frequency; GalSim's recipe then lets the image interpolant's Lanczos transition band
/// through, which costs ~3e-5 of the peak in this setup: we measured it, it is not tested.)
#[test]
fn psf_with_its_own_jacobian() {
    let s = setup(48, 0.2, 0.297, 0.382, (0.1, -0.05), (0.0, 0.0));
    let th: f64 = 30f64.to_radians();
    for (sc, np) in [(0.2, 48usize), (0.25, 40)] {
        let pc = (np as f64 - 1.0) / 2.0;
        // u = sc(cos·col − sin·row), v = sc(sin·col + cos·row)
        let pjac = Jacobian::new(
            pc,
            pc,
            sc * th.cos(),
            sc * th.sin(),
            -sc * th.sin(),
            sc * th.cos(),
        );
        let sp2 = 0.382f64 * 0.382;
        let mut obs = s.obs.clone();
        obs.psf = PsfObs::new(
            gauss_cov_image(np, np, &pjac, [sp2, 0.0, sp2], 1.0, pc, pc),
            1e6,
            pjac,
        );
        let res = metacal(&obs, &nofix(), &mut SfRng::from_seed(1)).unwrap();
        let sig = res.target_sigma;
        for t in MetacalType::ALL {
            let (g1, g2) = t.shear(0.01);
            let gc = shear_cov(s.gal_cov, g1, g2);
            let cov = [gc[0] + sig * sig, gc[1], gc[2] + sig * sig];
            let expect = gauss_cov_image(48, 48, &obs.jacobian, cov, s.flux, 23.5, 23.5);
            let err = max_abs_diff(&res.obs[t as usize].image, &expect) / expect.max();
            eprintln!("own PSF jacobian (scale {sc}) {}: {err:.2e}", t.name());
            assert!(err < 5e-5, "{}: {err:.3e}", t.name());
        }
        // The output PSF uses the PSF's own Jacobian.
        assert_eq!(res.obs[0].psf.jacobian.dudcol, pjac.dudcol);
    }
}
