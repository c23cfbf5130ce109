//! Known-answer tests of the `'gauss'` and `'azgauss'` target recipes.

use super::operator::build_psf;
use super::tests::gauss_cov_image;
use super::*;
use crate::jacobian::Jacobian;

const FWHM_TO_SIGMA: f64 = 1.0 / 2.354_820_045_030_949_3;

/// Round Gaussian PSF of FWHM `fwhm` point-sampled (no pixel) on an n×n stamp.
fn gauss_psf(n: usize, scale: f64, fwhm: f64) -> PsfObs {
    let c = (n as f64 - 1.0) / 2.0;
    let jac = Jacobian::from_scale(c, c, scale);
    let s = fwhm * FWHM_TO_SIGMA;
    PsfObs::new(
        gauss_cov_image(n, n, &jac, [s * s, 0.0, s * s], 1.0, c, c),
        1.0,
        jac,
    )
}

fn model(psf: &PsfObs, kind: TargetPsf, offset: bool) -> operator::PsfModel {
    let (pr, pc) = psf.image.shape();
    build_psf(psf.image.data(), pr, pc, &psf.jacobian, kind, offset).unwrap()
}

/// 'gauss' on a Gaussian PSF (FWHM 0.9″, 48×48, 0.2″, no pixel): without ngmix's −dk/2 grid
/// offset, σ_t²/σ² = ln(3e-3)/ln(1e-2) = 1.2615 within 0.5% (the residual is the k-grid
/// quantisation of the threshold crossing).
#[test]
fn gauss_target_ratio_unbiased_grid() {
    let psf = gauss_psf(48, 0.2, 0.9);
    let s = 0.9 * FWHM_TO_SIGMA;
    let m = model(&psf, TargetPsf::Gauss, false);
    let ratio = (m.sigma_t / s).powi(2);
    let expect = 3e-3f64.ln() / 1e-2f64.ln();
    assert!(
        (ratio / expect - 1.0).abs() < 5e-3,
        "ratio {ratio} vs {expect}"
    );
}

/// 'gauss' with ngmix's offset grid: equals the brute-force prediction from the analytic
/// Gaussian FT on the same (offset) k grid, within 0.2%; and is larger than the unbiased
/// value, as `metacal-ngmix.md` §1.4 describes.
#[test]
fn gauss_target_offset_grid_matches_brute_force() {
    let psf = gauss_psf(48, 0.2, 0.9);
    let s = 0.9 * FWHM_TO_SIGMA;
    let m = model(&psf, TargetPsf::Gauss, true);
    let (dk, nk) = m.kimage;
    let h = (nk / 2) as i64;
    let mut best = f64::INFINITY;
    for j in -h..=h {
        for i in -h..=h {
            let k2 = ((i * i + j * j) as f64) * dk * dk;
            if (-0.5 * k2 * s * s).exp() < 1e-2 {
                let (x, y) = (i as f64 - 0.5, j as f64 - 0.5);
                best = best.min((x * x + y * y) * dk * dk);
            }
        }
    }
    let expect = (-2.0 * 3e-3f64.ln() / best).sqrt();
    assert!(
        (m.sigma_t / expect - 1.0).abs() < 2e-3,
        "σ_t {} vs brute force {expect}",
        m.sigma_t
    );
    let unbiased = model(&psf, TargetPsf::Gauss, false).sigma_t;
    assert!(m.sigma_t > unbiased);
}

/// 'azgauss' on a Gaussian PSF (ngmix `test_gauss_target_psf_gaussian_analytic` setup and
/// criterion): `σ_t/σ_exp − 1` within 0.5% with `σ_exp² = σ² ln(9e-3)/ln(3e-2)` (= 1.3433 σ²),
/// on ngmix's offset grid. Measured: σ_t²/σ² = 1.3327 (−0.8% in σ², −0.4% in σ); the annular
/// average of a convex profile crosses the threshold slightly late.
#[test]
fn azgauss_target_ratio() {
    let psf = gauss_psf(48, 0.2, 0.9);
    let s = 0.9 * FWHM_TO_SIGMA;
    let sig = target_sigma(&psf, TargetPsf::AzGauss).unwrap();
    let expect2 = 9e-3f64.ln() / 3e-2f64.ln();
    assert!((expect2 - 1.3433).abs() < 1e-4);
    let sig_exp = s * expect2.sqrt();
    assert!(
        (sig / sig_exp - 1.0).abs() < 5e-3,
        "σ_t²/σ² = {} vs {expect2}",
        (sig / s).powi(2)
    );
}

/// Pixel-integrated, sheared Moffat (β, FWHM) by dense 10×10 sub-pixel sampling; unit flux.
pub(crate) fn moffat_psf(n: usize, scale: f64, beta: f64, fwhm: f64, g: (f64, f64)) -> PsfObs {
    let c = (n as f64 - 1.0) / 2.0;
    let jac = Jacobian::from_scale(c, c, scale);
    let r0 = fwhm / (2.0 * (2f64.powf(1.0 / beta) - 1.0).sqrt());
    let i0 = (beta - 1.0) / (std::f64::consts::PI * r0 * r0);
    let (g1, g2) = g;
    let f = 1.0 / (1.0 - g1 * g1 - g2 * g2).sqrt();
    // S⁻¹ = f·[[1 − g1, −g2], [−g2, 1 + g1]]
    let sub = 10;
    let img = Image::from_fn(n, n, |r, cc| {
        let mut s = 0.0;
        for a in 0..sub {
            for b in 0..sub {
                let rr = r as f64 - 0.5 + (a as f64 + 0.5) / sub as f64;
                let c2 = cc as f64 - 0.5 + (b as f64 + 0.5) / sub as f64;
                let (v, u) = jac.vu(rr, c2);
                let (x, y) = (
                    f * ((1.0 - g1) * u - g2 * v),
                    f * (-g2 * u + (1.0 + g1) * v),
                );
                s += i0 * (1.0 + (x * x + y * y) / (r0 * r0)).powf(-beta);
            }
        }
        s * jac.area() / (sub * sub) as f64
    });
    PsfObs::new(img, 1.0, jac)
}

/// The Moffat example of `metacal-ngmix.md` §1.4 (β 2.5, FWHM 0.9″, g = (0.02, −0.01),
/// 0.263″ pixels, 38×38, pixel-convolved): ngmix measured target FWHM (before dilation)
/// gauss 1.0237″ and azgauss 1.1022″. We require 1%.
#[test]
fn moffat_targets_match_ngmix() {
    let psf = moffat_psf(38, 0.263, 2.5, 0.9, (0.02, -0.01));
    let fg = target_sigma(&psf, TargetPsf::Gauss).unwrap() / FWHM_TO_SIGMA;
    let fa = target_sigma(&psf, TargetPsf::AzGauss).unwrap() / FWHM_TO_SIGMA;
    eprintln!("Moffat target FWHM: gauss {fg:.4} (ngmix 1.0237), azgauss {fa:.4} (ngmix 1.1022)");
    assert!((fg / 1.0237 - 1.0).abs() < 0.01, "gauss FWHM {fg}");
    assert!((fa / 1.1022 - 1.0).abs() < 0.01, "azgauss FWHM {fa}");
}

/// `metacal.target_scale = s` widens the target and nothing else: the result's target σ is s
/// times the default's (to rounding) and the output PSF image's second moment s² times; an s
/// outside [1, 4] is a typed error naming the field; the default is not serialised (campaign
/// fingerprints from before the setting stay valid).
#[test]
fn target_scale_widens_the_target_and_nothing_else() {
    use crate::observation::Observation;
    use crate::rng::SfRng;
    let jac = Jacobian::from_scale(23.5, 23.5, 0.2);
    let img = gauss_cov_image(48, 48, &jac, [0.5, 0.1, 0.4], 100.0, 23.5, 23.5);
    let obs = Observation::simple(img, 1.0, jac, gauss_psf(33, 0.2, 0.9));
    let run = |s: f64| {
        let cfg = MetacalConfig {
            fixnoise: false,
            target_scale: s,
            ..Default::default()
        };
        metacal(&obs, &cfg, &mut SfRng::from_seed(1))
    };
    let (a, b) = (run(1.0).unwrap(), run(1.3).unwrap());
    assert!((b.target_sigma / a.target_sigma - 1.3).abs() < 1e-12);
    let second_moment = |im: &crate::image::Image| {
        let (n, _) = im.shape();
        let c = (n as f64 - 1.0) / 2.0;
        let (mut s0, mut s2) = (0.0, 0.0);
        for r in 0..n {
            for q in 0..n {
                let v = im.get(r, q);
                s0 += v;
                s2 += v * ((r as f64 - c).powi(2) + (q as f64 - c).powi(2));
            }
        }
        s2 / s0
    };
    let ratio = second_moment(&b.obs[0].psf.image) / second_moment(&a.obs[0].psf.image);
    assert!(
        (ratio / 1.69 - 1.0).abs() < 2e-3,
        "PSF second moments ratio {ratio}"
    );
    for bad in [0.5, 4.5, f64::NAN] {
        match run(bad) {
            Err(Error::Config { field, .. }) => assert_eq!(field, "metacal.target_scale"),
            other => panic!("target_scale {bad}: {other:?}"),
        }
    }
    let v = serde_json::to_value(MetacalConfig::default()).unwrap();
    assert!(v.get("target_scale").is_none(), "{v}");
    let wide = MetacalConfig {
        target_scale: 1.2,
        ..Default::default()
    };
    assert_eq!(serde_json::to_value(&wide).unwrap()["target_scale"], 1.2);
}
