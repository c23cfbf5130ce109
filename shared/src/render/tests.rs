//! Known-answer tests of the drawing routines.

use super::*;
use crate::Image;
use crate::jacobian::Jacobian;
use crate::profile::{Convolution, KValue, Profile};
use crate::rng::SfRng;
use crate::shape::{g_to_e, moments_to_e, shear_matrix};

fn max_abs_diff(a: &Image, b: &Image) -> f64 {
    a.data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Flux-weighted centroid and second moments in sky coordinates: (ū, v̄, Iuu, Iuv, Ivv).
fn sky_moments(img: &Image, jac: &Jacobian) -> (f64, f64, f64, f64, f64) {
    let (mut s, mut su, mut sv) = (0.0, 0.0, 0.0);
    for r in 0..img.nrow() {
        for c in 0..img.ncol() {
            let w = img.get(r, c);
            let (v, u) = jac.vu(r as f64, c as f64);
            s += w;
            su += w * u;
            sv += w * v;
        }
    }
    let (mu, mv) = (su / s, sv / s);
    let (mut uu, mut uv, mut vv) = (0.0, 0.0, 0.0);
    for r in 0..img.nrow() {
        for c in 0..img.ncol() {
            let w = img.get(r, c);
            let (v, u) = jac.vu(r as f64, c as f64);
            uu += w * (u - mu) * (u - mu);
            uv += w * (u - mu) * (v - mv);
            vv += w * (v - mv) * (v - mv);
        }
    }
    (mu, mv, uu / s, uv / s, vv / s)
}

#[test]
fn gaussian_convolution_equals_analytic_gaussian() {
    // σ_gal = 0.3″, σ_psf = 0.12″ at 0.11″ pixels, origin off the pixel grid.
    let jac = Jacobian::from_scale(23.3, 24.8, 0.11);
    let gal = Profile::gaussian_sigma(0.3, 1000.0);
    let psf = Profile::gaussian_sigma(0.12, 1.0);
    let img = draw_fft(&[&gal, &psf], 48, 48, &jac, false).unwrap();
    let s = (0.3f64.powi(2) + 0.12f64.powi(2)).sqrt();
    let want = draw_no_pixel(&Profile::gaussian_sigma(s, 1000.0), 48, 48, &jac).unwrap();
    let d = max_abs_diff(&img, &want);
    assert!(d < 1e-6 * want.max(), "max diff {d:e}, peak {}", want.max());
    assert!(
        (img.sum() / 1000.0 - 1.0).abs() < 1e-4,
        "flux {}",
        img.sum()
    );
}

#[test]
fn gaussian_with_pixel_equals_pixel_integrated_gaussian() {
    // A general (sheared, rotated, non-square) Jacobian and a sub-pixel centre.
    let jac = Jacobian::new(31.37, 30.81, 0.105, 0.012, -0.018, 0.113);
    let gal = Profile::gaussian_hlr(0.5, 2.0e4);
    let psf = Profile::gaussian_fwhm(0.3, 1.0);
    let img = draw_fft(&[&gal, &psf], 64, 64, &jac, true).unwrap();
    let s2 = gal.half_light_radius().unwrap().powi(2) / crate::shape::HLR_PER_SIGMA.powi(2)
        + (0.3f64 / crate::shape::FWHM_PER_SIGMA).powi(2);
    let want =
        draw_pixel_integrated(&Profile::gaussian_sigma(s2.sqrt(), 2.0e4), 64, 64, &jac).unwrap();
    let d = max_abs_diff(&img, &want);
    assert!(d < 1e-6 * want.max(), "max diff {d:e}, peak {}", want.max());
    assert!((img.sum() / 2.0e4 - 1.0).abs() < 1e-4, "flux {}", img.sum());
}

#[test]
fn undersampled_psf_is_folded_correctly() {
    // σ = 0.4 pixel: maxk ≈ 9.3 rad/pixel ≫ π, so the k-grid is folded; the pixel-convolved
    // point samples must still equal the pixel integral of the Gaussian.
    let jac = Jacobian::from_scale(15.2, 15.9, 0.11);
    let psf = Profile::gaussian_sigma(0.4 * 0.11, 1.0);
    assert!(psf.maxk() * 0.11 > 2.0 * std::f64::consts::PI);
    let img = draw_fft(&[&psf], 32, 32, &jac, true).unwrap();
    let want = super::draw_pixel_integrated_order(&psf, 32, 32, &jac, 40).unwrap();
    let d = max_abs_diff(&img, &want);
    // The k-grid stops at maxk (|f̃| < 1e-3 of the flux beyond, times the pixel sinc), as in
    // GalSim: that truncation costs ~4e-5 of the peak here (a profile with more k-power left
    // at maxk would do worse, exactly as GalSim does).
    assert!(
        d < 1e-4 * want.max(),
        "max diff {:e} of peak",
        d / want.max()
    );
    assert!((img.sum() - 1.0).abs() < 1e-4);
}

#[test]
fn wings_beyond_the_stamp_do_not_wrap() {
    // A Gaussian of σ = 8 pixels on a 24×24 stamp: a third of the flux falls outside.
    let jac = Jacobian::from_scale(9.6, 13.1, 0.2);
    let gal = Profile::gaussian_sigma(8.0 * 0.2, 50.0);
    let img = draw_fft(&[&gal], 24, 24, &jac, false).unwrap();
    let want = draw_no_pixel(&gal, 24, 24, &jac).unwrap();
    let d = max_abs_diff(&img, &want);
    assert!(
        d < 1e-9 * want.max(),
        "max diff {:e} of peak",
        d / want.max()
    );
    assert!(img.sum() < 0.8 * 50.0);
}

#[test]
fn sheared_gaussian_has_the_analytic_moments() {
    let jac = Jacobian::from_scale(47.5, 47.5, 0.11);
    let sigma = 0.6;
    let (g1, g2) = (0.13, -0.07);
    let gal = Profile::gaussian_sigma(sigma, 1.0).shear(g1, g2);
    let img = draw_fft(&[&gal], 96, 96, &jac, false).unwrap();
    let (mu, mv, uu, uv, vv) = sky_moments(&img, &jac);
    assert!(mu.abs() < 1e-9 && mv.abs() < 1e-9, "centroid {mu} {mv}");
    // Covariance σ² S Sᵀ in (u, v); Irr = ⟨v²⟩ (rows), Icc = ⟨u²⟩.
    let s = shear_matrix(g1, g2);
    let cuu = sigma * sigma * (s[0][0] * s[0][0] + s[0][1] * s[0][1]);
    let cuv = sigma * sigma * (s[0][0] * s[1][0] + s[0][1] * s[1][1]);
    let cvv = sigma * sigma * (s[1][0] * s[1][0] + s[1][1] * s[1][1]);
    assert!(
        (uu - cuu).abs() < 1e-6 * cuu
            && (vv - cvv).abs() < 1e-6 * cvv
            && (uv - cuv).abs() < 1e-6 * cuu
    );
    let (e1, e2, t) = moments_to_e(vv, uv, uu);
    let (ee1, ee2) = g_to_e(g1, g2).unwrap();
    assert!(
        (e1 - ee1).abs() < 1e-6 && (e2 - ee2).abs() < 1e-6,
        "e {e1} {e2} vs {ee1} {ee2}"
    );
    assert!((t - (cuu + cvv)).abs() < 1e-6 * t, "T {t}");

    // Rotation by 90° flips both components of e.
    let rot = Profile::gaussian_sigma(sigma, 1.0)
        .shear(g1, g2)
        .rotate(std::f64::consts::FRAC_PI_2);
    let img = draw_fft(&[&rot], 96, 96, &jac, false).unwrap();
    let (_, _, uu, uv, vv) = sky_moments(&img, &jac);
    let (r1, r2, _) = moments_to_e(vv, uv, uu);
    assert!(
        (r1 + ee1).abs() < 1e-6 && (r2 + ee2).abs() < 1e-6,
        "rotated e {r1} {r2}"
    );
    // Rotation by 45° maps (e1, e2) to (−e2, e1).
    let rot = Profile::gaussian_sigma(sigma, 1.0)
        .shear(g1, g2)
        .rotate(std::f64::consts::FRAC_PI_4);
    let img = draw_fft(&[&rot], 96, 96, &jac, false).unwrap();
    let (_, _, uu, uv, vv) = sky_moments(&img, &jac);
    let (r1, r2, _) = moments_to_e(vv, uv, uu);
    assert!(
        (r1 + ee2).abs() < 1e-6 && (r2 - ee1).abs() < 1e-6,
        "45° rotated e {r1} {r2}"
    );
}

#[test]
fn shift_moves_the_centroid_exactly() {
    let jac = Jacobian::new(31.5, 31.5, 0.11, 0.01, -0.01, 0.11);
    let (du, dv) = (0.237, -0.411);
    let gal = Profile::gaussian_sigma(0.4, 10.0)
        .shear(0.1, 0.05)
        .shift(du, dv);
    let psf = Profile::gaussian_sigma(0.1, 1.0);
    let img = draw_fft(&[&gal, &psf], 64, 64, &jac, true).unwrap();
    let (mu, mv, ..) = sky_moments(&img, &jac);
    assert!(
        (mu - du).abs() < 1e-9 && (mv - dv).abs() < 1e-9,
        "centroid {mu} {mv}"
    );
    // The same as moving the Jacobian centre the other way.
    let (r, c) = jac.rowcol(dv, du);
    let moved = jac.with_center(r, c);
    let unshifted = Profile::gaussian_sigma(0.4, 10.0).shear(0.1, 0.05);
    let img2 = draw_fft(&[&unshifted, &psf], 64, 64, &moved, true).unwrap();
    let d = max_abs_diff(&img, &img2);
    assert!(d < 1e-12 * img.max(), "{d:e}");
}

#[test]
fn half_integer_centre_matches_true_centre_convention() {
    // Even stamp, origin at the true centre (31.5, 31.5): the image is symmetric under rot180.
    let jac = Jacobian::from_scale(31.5, 31.5, 0.11);
    let gal = Profile::exponential_hlr(0.4, 1.0).shear(0.2, 0.1);
    let psf = Profile::gaussian_sigma(0.1, 1.0);
    let img = draw_fft(&[&gal, &psf], 64, 64, &jac, true).unwrap();
    let r = img.rot90(2);
    assert!(max_abs_diff(&img, &r) < 1e-13 * img.max());
}

#[test]
fn convolution_struct_matches_component_list() {
    let jac = Jacobian::from_scale(20.0, 20.3, 0.2);
    let gal = Profile::exponential_hlr(0.7, 3.0).shear(-0.2, 0.3);
    let psf = Profile::moffat_fwhm(3.5, 0.6, 1.0);
    let conv = Convolution::new(vec![&gal, &psf]);
    assert!((conv.flux() - 3.0).abs() < 1e-12);
    let a = draw_fft(&[&conv], 40, 40, &jac, true).unwrap();
    let b = draw_fft(&[&gal, &psf], 40, 40, &jac, true).unwrap();
    assert!(max_abs_diff(&a, &b) < 1e-13 * a.max());
}

#[test]
fn knots_are_shifted_copies_of_the_psf() {
    let mut rng = SfRng::from_seed(17);
    let knots = Profile::knots(7, 0.5, 70.0, &mut rng);
    let Profile::Knots { positions, .. } = &knots else {
        panic!("not knots")
    };
    // σ = 0.2″ = 1.8 pixels: the PSF's power beyond Nyquist (e^{-16}) is negligible.
    let psf = Profile::gaussian_sigma(0.2, 1.0);
    let jac = Jacobian::from_scale(24.2, 23.7, 0.11);
    let img = draw_fft(&[&knots, &psf], 48, 48, &jac, false).unwrap();
    let sum = Profile::sum(
        positions
            .iter()
            .map(|p| Profile::gaussian_sigma(0.2, 10.0).shift(p[0], p[1]))
            .collect(),
    );
    let want = draw_no_pixel(&sum, 48, 48, &jac).unwrap();
    let d = max_abs_diff(&img, &want);
    assert!(d < 1e-6 * want.max(), "{:e}", d / want.max());
}

#[test]
fn gaussian_fast_path_equals_generic_path() {
    let psf = Profile::gaussian_hlr(0.089, 1.0).shear(0.01, -0.02);
    let gal = Profile::gaussian_hlr(0.6, 300.0)
        .shear(0.2, -0.1)
        .rotate(0.4)
        .shift(0.05, -0.12)
        .dilate(1.1);
    for jac in [
        Jacobian::from_scale(31.7, 32.2, 0.11),
        Jacobian::new(30.2, 33.9, 0.105, 0.012, -0.018, 0.113),
    ] {
        for add_pixel in [false, true] {
            let a = draw_fft_profiles(&[&gal, &psf], 64, 64, &jac, add_pixel).unwrap();
            let b = draw_fft(&[&gal, &psf], 64, 64, &jac, add_pixel).unwrap();
            let d = max_abs_diff(&a, &b);
            assert!(d < 1e-12 * b.max(), "{d:e}");
        }
    }
    // A non-Gaussian component falls back to the generic path.
    let e = Profile::exponential_hlr(0.3, 1.0);
    let jac = Jacobian::from_scale(15.5, 15.5, 0.11);
    let a = draw_fft_profiles(&[&e, &psf], 32, 32, &jac, true).unwrap();
    let b = draw_fft(&[&e, &psf], 32, 32, &jac, true).unwrap();
    assert_eq!(a, b);
}

#[test]
fn rendered_flux_sums_to_the_input() {
    // Stamps that hold ≥ 1 − 1e-5 of each profile: the pixel sum equals the flux to 1e-4.
    let psf = Profile::gaussian_fwhm(0.18, 1.0);
    let cases = [
        (Profile::exponential_hlr(0.3, 500.0).shear(0.2, 0.1), 128),
        (Profile::devaucouleurs_hlr(0.08, 500.0), 128),
        (Profile::moffat_fwhm(4.5, 0.5, 500.0), 128),
        (Profile::moffat_fwhm_truncated(3.0, 0.5, 1.5, 500.0), 64),
        (
            Profile::gaussian_hlr(0.5, 500.0)
                .rotate(1.0)
                .shift(0.1, 0.2),
            64,
        ),
    ];
    for (gal, n) in &cases {
        let c = (*n as f64 - 1.0) / 2.0;
        let jac = Jacobian::new(c + 0.21, c - 0.33, 0.11, 0.004, -0.003, 0.11);
        let img = draw_fft(&[gal, &psf], *n, *n, &jac, true).unwrap();
        assert!(
            (img.sum() / 500.0 - 1.0).abs() < 1e-4,
            "{gal:?}: sum {}",
            img.sum()
        );
    }
}

#[test]
fn knot_fast_path_equals_generic_path() {
    let mut rng = SfRng::from_seed(99);
    let gal = Profile::sum(vec![
        Profile::devaucouleurs_hlr(0.3, 30.0).shear(0.05, 0.02),
        Profile::sum(vec![
            Profile::exponential_hlr(0.3, 60.0),
            Profile::knots(25, 0.3, 10.0, &mut rng),
        ])
        .shear(0.2, -0.1)
        .rotate(0.4)
        .shift(0.02, -0.03),
    ]);
    let psf = Profile::gaussian_fwhm(0.3, 1.0);
    let jac = Jacobian::new(24.3, 23.6, 0.108, 0.0125, -0.021, 0.1135);
    let a = draw_fft_profiles(&[&gal, &psf], 48, 48, &jac, true).unwrap();
    let b = draw_fft(&[&gal, &psf], 48, 48, &jac, true).unwrap();
    let d = max_abs_diff(&a, &b);
    assert!(d < 1e-12 * b.max(), "{d:e}");
}

/// [`draw_fft_with`]: a bulge + disk + 25 knots galaxy convolved with the Roman optical PSF
/// (a `KValue` that is not a `Profile`), on a rotated, sheared Jacobian, equals `draw_fft` of
/// the same list to rounding; a galaxy without knots takes `draw_fft` itself (bit-equal).
#[test]
fn knot_tables_with_a_non_profile_psf_equal_the_generic_path() {
    let mut rng = SfRng::from_seed(7);
    let gal = Profile::sum(vec![
        Profile::devaucouleurs_hlr(0.2, 300.0),
        Profile::sum(vec![
            Profile::exponential_hlr(0.3, 600.0),
            Profile::knots(25, 0.3, 100.0, &mut rng),
        ]),
    ])
    .shear(0.02, -0.01)
    .rotate(0.3);
    let psf = crate::roman::RomanPsf::centre(Band::H158, 3).unwrap();
    let jac = Jacobian::new(24.3, 23.6, 0.108, 0.0125, -0.021, 0.1135);
    let a = draw_fft_with(&[&gal], &[&psf as &dyn KValue], 48, 48, &jac, true).unwrap();
    let b = draw_fft(&[&gal as &dyn KValue, &psf], 48, 48, &jac, true).unwrap();
    let d = max_abs_diff(&a, &b);
    assert!(d < 1e-12 * b.max(), "{d:e} of {}", b.max());
    let smooth = Profile::exponential_hlr(0.3, 600.0);
    let a = draw_fft_with(&[&smooth], &[&psf as &dyn KValue], 48, 48, &jac, true).unwrap();
    let b = draw_fft(&[&smooth as &dyn KValue, &psf], 48, 48, &jac, true).unwrap();
    assert_eq!(a, b);
}

#[test]
fn reentrant_drawing_does_not_panic() {
    // A component whose k-value draws an image itself (e.g. a lazily built image PSF).
    struct Lazy(Profile, std::sync::OnceLock<f64>);
    impl KValue for Lazy {
        fn kvalue(&self, ku: f64, kv: f64) -> num_complex::Complex64 {
            let s = *self.1.get_or_init(|| {
                let j = Jacobian::from_scale(7.5, 7.5, 0.1);
                draw_fft(&[&self.0], 16, 16, &j, true).unwrap().sum()
            });
            self.0.kvalue(ku, kv) * (s / s)
        }
        fn flux(&self) -> f64 {
            self.0.flux()
        }
        fn maxk(&self) -> f64 {
            self.0.maxk()
        }
        fn stepk(&self) -> f64 {
            self.0.stepk()
        }
    }
    let lazy = Lazy(
        Profile::gaussian_sigma(0.3, 1.0),
        std::sync::OnceLock::new(),
    );
    let jac = Jacobian::from_scale(15.5, 15.5, 0.1);
    let a = draw_fft(&[&lazy], 32, 32, &jac, true).unwrap();
    let b = draw_fft(&[&lazy.0], 32, 32, &jac, true).unwrap();
    assert!(max_abs_diff(&a, &b) < 1e-14 * b.max());
}

#[test]
fn bad_inputs_are_errors() {
    let g = Profile::gaussian_sigma(0.3, 1.0);
    let singular = Jacobian::new(5.0, 5.0, 0.1, 0.1, 0.1, 0.1);
    assert!(draw_fft(&[&g], 10, 10, &singular, true).is_err());
    assert!(draw_fft(&[&g], 0, 10, &Jacobian::from_scale(0.0, 0.0, 0.1), true).is_err());
    // Bare point sources have no band limit.
    let mut rng = SfRng::from_seed(1);
    let k = Profile::knots(3, 0.3, 1.0, &mut rng);
    assert!(draw_fft(&[&k], 16, 16, &Jacobian::from_scale(8.0, 8.0, 0.1), false).is_err());
    assert!(draw_no_pixel(&k, 16, 16, &Jacobian::from_scale(8.0, 8.0, 0.1)).is_err());
    // Unsupported parameters give NaN sizes and an error, not a panic or a bad table.
    let j = Jacobian::from_scale(8.0, 8.0, 0.1);
    assert!(draw_fft(&[&Profile::sersic_hlr(12.0, 0.3, 1.0)], 16, 16, &j, true).is_err());
    assert!(draw_fft(&[&Profile::moffat_fwhm(0.8, 0.3, 1.0)], 16, 16, &j, true).is_err());
}

#[test]
fn noise_levels() {
    // The paper's sky: 5714.36 e-/arcsec² on 0.11″ pixels.
    let s = sky_sigma_per_pixel(photometry::PAPER_SKY_LEVEL, 0.0121);
    assert!((s - (5714.36f64 * 0.0121).sqrt()).abs() < 1e-12 && (s - 8.3153).abs() < 1e-4);
    let mut rng = SfRng::from_seed(5);
    let mut img = Image::zeros(200, 200);
    add_gaussian_noise(&mut img, 2.0, &mut rng);
    let n = 40_000.0;
    let var = img.data().iter().map(|v| v * v).sum::<f64>() / n;
    // sd(var)/var = sqrt(2/n) = 0.7%: 5σ bound.
    assert!((var / 4.0 - 1.0).abs() < 0.035, "var {var}");
    let mut img = Image::filled(200, 200, 50.0);
    add_poisson_object_noise(&mut img, &mut rng);
    let mean = img.sum() / n;
    let var = img.data().iter().map(|v| (v - 50.0).powi(2)).sum::<f64>() / n;
    assert!(
        (mean - 50.0).abs() < 5.0 * (50.0f64 / n).sqrt(),
        "mean {mean}"
    );
    assert!((var / 50.0 - 1.0).abs() < 0.04, "var {var}");
    // Negative pixels get no object noise.
    let mut img = Image::filled(3, 3, -1.0);
    add_poisson_object_noise(&mut img, &mut rng);
    assert!(img.data().iter().all(|&v| v == -1.0));
}

/// Timing of the common cases (not a test of speed; prints only). Run with
/// `cargo test --release -p shearfarm --lib -- --ignored render_timing --nocapture`.
#[test]
#[ignore]
fn render_timing() {
    use std::time::Instant;
    let gal = Profile::gaussian_hlr(1.0, 1000.0)
        .shear(0.02, 0.0)
        .shear(0.2, -0.1);
    let psf = Profile::gaussian_hlr(0.089, 1.0);
    let dev = Profile::devaucouleurs_hlr(0.4, 1000.0).shear(0.1, 0.2);
    let mof = Profile::moffat_fwhm(3.5, 0.18, 1.0);
    for &n in &[64usize, 128] {
        let jac =
            Jacobian::from_scale(n as f64 / 2.0 - 0.5 + 0.3, n as f64 / 2.0 - 0.5 - 0.2, 0.11);
        let mut rng = SfRng::from_seed(31415);
        let bdk = Profile::sum(vec![
            Profile::devaucouleurs_hlr(0.6, 30.0).shear(0.05, 0.02),
            Profile::sum(vec![
                Profile::exponential_hlr(0.6, 60.0),
                Profile::knots(25, 0.6, 10.0, &mut rng),
            ])
            .shear(0.2, -0.1)
            .rotate(0.4),
        ]);
        let psf3 = Profile::gaussian_fwhm(0.3, 1.0);
        let cases: [(&str, Vec<&dyn KValue>); 4] = [
            ("bulge+disk+25 knots x gauss fwhm 0.3", vec![&bdk, &psf3]),
            ("gauss x gauss", vec![&gal, &psf]),
            ("deV x moffat", vec![&dev, &mof]),
            ("gauss psf alone", vec![&psf]),
        ];
        bdk.prepare_tables();
        let _ = draw_fft_profiles(&[&bdk, &psf3], n, n, &jac, true).unwrap();
        let t = Instant::now();
        for _ in 0..5 {
            std::hint::black_box(draw_fft_profiles(&[&bdk, &psf3], n, n, &jac, true).unwrap());
        }
        println!(
            "{n}x{n} bulge+disk+knots fast path: {:.3} ms",
            t.elapsed().as_secs_f64() * 1e3 / 5.0
        );
        for (name, comps) in cases.iter() {
            let _ = draw_fft(comps, n, n, &jac, true).unwrap();
            let reps = 50;
            let t = Instant::now();
            for _ in 0..reps {
                std::hint::black_box(draw_fft(comps, n, n, &jac, true).unwrap());
            }
            println!(
                "{n}x{n} {name}: {:.3} ms",
                t.elapsed().as_secs_f64() * 1e3 / reps as f64
            );
        }
        let reps = 200;
        let t = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(draw_fft_profiles(&[&gal, &psf], n, n, &jac, true).unwrap());
        }
        println!(
            "{n}x{n} gauss x gauss fast path: {:.3} ms",
            t.elapsed().as_secs_f64() * 1e3 / reps as f64
        );
        let t = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(draw_fft_profiles(&[&psf], n, n, &jac, true).unwrap());
        }
        println!(
            "{n}x{n} gauss psf fast path: {:.3} ms",
            t.elapsed().as_secs_f64() * 1e3 / reps as f64
        );
    }
}

/// Cost of one k-value after the tables are built (prints only). Run with
/// `cargo test --release -p shearfarm --lib -- --ignored kvalue_timing --nocapture`.
#[test]
#[ignore]
fn kvalue_timing() {
    use std::time::Instant;
    let dev = Profile::devaucouleurs_hlr(0.4, 1000.0).shear(0.1, 0.2);
    let mof = Profile::moffat_fwhm(3.5, 0.18, 1.0);
    let g = Profile::gaussian_sigma(0.3, 1.0).shear(0.1, 0.2);
    for (name, p) in [("dev", &dev), ("moffat", &mof), ("gauss", &g)] {
        let t = Instant::now();
        let _ = p.kvalue(1.0, 0.0);
        println!(
            "{name} first call {:.1} ms",
            t.elapsed().as_secs_f64() * 1e3
        );
        let t = Instant::now();
        let mut s = num_complex::Complex64::new(0.0, 0.0);
        for i in 0..100_000 {
            let k = i as f64 * 1e-4 * 30.0;
            s += p.kvalue(k, 0.5 * k);
        }
        println!(
            "{name}: {:.1} ns {s}",
            t.elapsed().as_secs_f64() * 1e9 / 1e5
        );
    }
}

/// Regression: a very elongated Gaussian along a diagonal (|g| = 0.75, g2-dominated) drawn by
/// the Gaussian fast path gave NaN everywhere (e^{−cxx q²/2} underflowing to 0 times
/// e^{−cxy qx qy} overflowing to ∞). It must agree with the generic k-space path.
#[test]
fn gaussian_fast_path_handles_strongly_correlated_shapes() {
    let jac = Jacobian::from_scale(31.5 + 0.408, 31.5 - 0.092, 0.11);
    let gal = Profile::gaussian_hlr(1.0, 5358.0)
        .shear(-0.0977, 0.7426)
        .shear(0.02, 0.0);
    let psf = Profile::gaussian_hlr(0.089, 1.0);
    let a = draw_fft(&[&gal, &psf], 64, 64, &jac, true).unwrap();
    let b = draw_fft_profiles(&[&gal, &psf], 64, 64, &jac, true).unwrap();
    assert!(b.all_finite());
    let peak = a.max();
    let worst = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-9 * peak,
        "fast path differs by {worst} (peak {peak})"
    );
}
