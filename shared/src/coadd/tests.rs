//! Known-answer tests of the stamp coadd: moments of a well-sampled profile through rotated,
//! dithered epochs; the coadd PSF of rotated PSFs (the mean of the rotated moment tensors);
//! a constant image; the noise image's variance against the weight map; masks.

use super::*;
use crate::profile::{KValue, Profile};
use crate::render::draw_fft;
use crate::rng::{Purpose, SfRng};

const S: f64 = 0.11;

/// A Jacobian of scale `S` rotated by `theta` (the pixel grid turned on the sky), centred
/// on the stamp's true centre plus `offset` (rows, cols).
fn rotated(n: usize, theta: f64, offset: [f64; 2]) -> Jacobian {
    let (sn, cs) = theta.sin_cos();
    let c = (n as f64 - 1.0) / 2.0;
    Jacobian::new(
        c + offset[0],
        c + offset[1],
        S * cs,
        S * sn,
        -S * sn,
        S * cs,
    )
}

/// Unweighted world moments of an image: (flux, centroid (u, v), Muu, Mvv, Muv).
fn moments(img: &Image, jac: &Jacobian) -> (f64, [f64; 2], [f64; 3]) {
    let (nr, nc) = img.shape();
    let (mut f, mut su, mut sv) = (0.0, 0.0, 0.0);
    for r in 0..nr {
        for c in 0..nc {
            let (v, u) = jac.vu(r as f64, c as f64);
            let x = img.get(r, c);
            f += x;
            su += x * u;
            sv += x * v;
        }
    }
    let (mu, mv) = (su / f, sv / f);
    let (mut uu, mut vv, mut uv) = (0.0, 0.0, 0.0);
    for r in 0..nr {
        for c in 0..nc {
            let (v, u) = jac.vu(r as f64, c as f64);
            let x = img.get(r, c);
            uu += x * (u - mu) * (u - mu);
            vv += x * (v - mv) * (v - mv);
            uv += x * (u - mu) * (v - mv);
        }
    }
    (f, [mu, mv], [uu / f, vv / f, uv / f])
}

/// Epochs of `gal` ⊗ `psf(θ)` ⊗ pixel on `n`-pixel stamps at the given angles and
/// offsets, with a uniform weight, no noise, and each epoch's PSF image on a 33-pixel stamp.
fn epochs(
    gal: &Profile,
    psf: impl Fn(f64) -> Profile,
    n: usize,
    angles: &[f64],
    weight: f64,
) -> ObsList {
    let mut rng = SfRng::for_key(7, Purpose::Other, &[1]);
    angles
        .iter()
        .map(|&th| {
            let off = [rng.uniform() - 0.5, rng.uniform() - 0.5];
            let jac = rotated(n, th, off);
            let p = psf(th);
            let img = draw_fft(&[gal as &dyn KValue, &p], n, n, &jac, true).unwrap();
            let pjac = rotated(33, th, [0.0, 0.0]);
            let pimg = draw_fft(&[&p as &dyn KValue], 33, 33, &pjac, true).unwrap();
            Observation::simple(img, weight, jac, PsfObs::new(pimg, 1.0, pjac))
        })
        .collect()
}

const ANGLES: [f64; 5] = [0.0, 0.41, 1.13, 2.02, 2.71];

#[test]
fn a_well_sampled_gaussian_keeps_its_moments_through_rotated_dithered_epochs() {
    // Galaxy σ 0.25″ sheared by (0.2, −0.1), PSF σ 0.15″: σ ≈ 2.7 native pixels. The coadd's
    // moments are the continuous profile's: galaxy + PSF + the native pixel's S²/12 (a square
    // box's second moments do not depend on its rotation).
    let (g1, g2) = (0.2, -0.1);
    let gal = Profile::gaussian_sigma(0.25, 1000.0).shear(g1, g2);
    let psf = |_: f64| Profile::gaussian_sigma(0.15, 1.0);
    let list = epochs(&gal, psf, 48, &ANGLES, 1.0);
    let c = coadd(&list, &CoaddSpec::default()).unwrap();
    assert_eq!(c.obs.image.nrow(), 60, "48 native pixels at 0.8 → 60");
    assert!((c.obs.jacobian.scale() - 0.8 * S).abs() < 1e-15);
    let (f, cen, m) = moments(&c.obs.image, &c.obs.jacobian);
    // The analytic moments of the sheared Gaussian: σ² (1 + g² ± 2g1)/(1 − g²) etc.
    let gg = g1 * g1 + g2 * g2;
    let s2 = 0.25f64 * 0.25;
    let k = s2 / (1.0 - gg);
    let extra = 0.15 * 0.15 + S * S / 12.0;
    let want = [
        k * (1.0 + gg + 2.0 * g1) + extra,
        k * (1.0 + gg - 2.0 * g1) + extra,
        k * 2.0 * g2,
    ];
    assert!((f / 1000.0 - 1.0).abs() < 1e-3, "flux {f}");
    assert!(
        cen[0].abs() < 1e-3 * 0.25 && cen[1].abs() < 1e-3 * 0.25,
        "{cen:?}"
    );
    let t_want = want[0] + want[1];
    let t = m[0] + m[1];
    // The issue asks for 1e-3; the coadd reaches 6e-7 in T and 1e-6 in e.
    assert!((t / t_want - 1.0).abs() < 1e-5, "T {t} vs {t_want}");
    let e = [(m[0] - m[1]) / t, 2.0 * m[2] / t];
    let e_want = [(want[0] - want[1]) / t_want, 2.0 * want[2] / t_want];
    for k in 0..2 {
        assert!(
            (e[k] - e_want[k]).abs() < 1e-3,
            "e{k} {} vs {}",
            e[k],
            e_want[k]
        );
    }
}

#[test]
fn the_coadd_psf_of_rotated_psfs_is_the_mean_of_their_moments() {
    // An elliptical PSF turned with each exposure: the coadd PSF's moment tensor is the
    // weighted mean of the rotated tensors, so its distortion is the mean of e·exp(2iθ) —
    // rounder than any single exposure's.
    let e0 = 0.08;
    let psf = |th: f64| Profile::gaussian_sigma(0.2, 1.0).shear(e0, 0.0).rotate(th);
    let gal = Profile::gaussian_sigma(0.3, 100.0);
    let angles = [0.0, 0.5, 1.0];
    let list = epochs(&gal, psf, 32, &angles, 1.0);
    let c = coadd(&list, &CoaddSpec::default()).unwrap();
    let chi = |img: &Image, j: &Jacobian| {
        let (_, _, m) = moments(img, j);
        let t = m[0] + m[1];
        [(m[0] - m[1]) / t, 2.0 * m[2] / t]
    };
    let each: Vec<[f64; 2]> = list
        .iter()
        .map(|o| chi(&o.psf.image, &o.psf.jacobian))
        .collect();
    let got = chi(&c.obs.psf.image, &c.obs.psf.jacobian);
    // Every epoch has the same T, so the tensor mean is the mean of the distortions.
    let want = [
        each.iter().map(|x| x[0]).sum::<f64>() / 3.0,
        each.iter().map(|x| x[1]).sum::<f64>() / 3.0,
    ];
    for k in 0..2 {
        assert!(
            (got[k] - want[k]).abs() < 2e-4,
            "χ{k} {} vs {}",
            got[k],
            want[k]
        );
    }
    let mag = |x: [f64; 2]| x[0].hypot(x[1]);
    for x in &each {
        assert!(
            mag(got) < 0.8 * mag(*x),
            "coadd |χ| {} vs epoch {}",
            mag(got),
            mag(*x)
        );
    }
    assert!(
        (c.obs.psf.image.sum() - 1.0).abs() < 2e-3,
        "PSF flux {}",
        c.obs.psf.image.sum()
    );
}

#[test]
fn a_constant_image_coadds_to_a_constant() {
    let n = 24;
    let list: ObsList = ANGLES
        .iter()
        .map(|&th| {
            let jac = rotated(n, th, [0.3, -0.2]);
            let pjac = rotated(9, th, [0.0, 0.0]);
            let mut p = Image::zeros(9, 9);
            p.set(4, 4, 1.0);
            Observation::simple(
                Image::filled(n, n, 2.0),
                1.0,
                jac,
                PsfObs::new(p, 1.0, pjac),
            )
        })
        .collect();
    let dc = CoaddSpec {
        interpolant: CoaddInterpolant::Lanczos3Dc,
        ..CoaddSpec::default()
    };
    let c = coadd(&list, &dc).unwrap();
    let raw = coadd(&list, &CoaddSpec::default()).unwrap();
    let m = c.obs.image.nrow();
    // Pixels whose footprint lies inside every rotated stamp (within 6 native pixels of the
    // centre) hold 2 × (coadd area / native area) exactly.
    let want = 2.0 * 0.64;
    let mid = (m as f64 - 1.0) / 2.0;
    let mut checked = 0;
    let mut worst: f64 = 0.0;
    for r in 0..m {
        for col in 0..m {
            if (r as f64 - mid).hypot(col as f64 - mid) * 0.8 < 6.0 {
                let x = c.obs.image.get(r, col);
                assert!((x - want).abs() < 1e-12, "({r},{col}) {x}");
                // The plain kernel's ripple: ±0.6 % (1.1 % peak to peak, `roman-galsim.md`
                // §7.2, around the kernel's integral), not 0.
                let y = raw.obs.image.get(r, col) / want - 1.0;
                assert!(y.abs() < 0.0065, "({r},{col}) {y}");
                worst = worst.max(y.abs());
                checked += 1;
            }
        }
    }
    assert!(checked > 100);
    assert!(worst > 1e-3, "the plain kernel has a ripple: {worst}");
}

#[test]
fn the_coadded_noise_image_has_the_variance_of_the_coadds_noise_and_of_its_weight_map() {
    // Pure noise: epochs of different depth, each image one noise field and its noise image
    // another. The coadd of each has the same variance, and the weight map predicts it.
    let n = 100;
    let sig = [1.0, 1.5, 0.8, 1.2];
    let mut rng = SfRng::for_key(11, Purpose::Other, &[2]);
    let list: ObsList = sig
        .iter()
        .enumerate()
        .map(|(i, &s)| {
            let jac = rotated(n, ANGLES[i], [rng.uniform() - 0.5, rng.uniform() - 0.5]);
            let mut a = Image::zeros(n, n);
            let mut b = Image::zeros(n, n);
            for p in 0..n * n {
                a.data_mut()[p] = s * rng.normal();
                b.data_mut()[p] = s * rng.normal();
            }
            let pjac = rotated(9, ANGLES[i], [0.0, 0.0]);
            let mut p = Image::zeros(9, 9);
            p.set(4, 4, 1.0);
            let mut o = Observation::simple(a, 1.0 / (s * s), jac, PsfObs::new(p, 1.0, pjac));
            o.noise = Some(b);
            o
        })
        .collect();
    let c = coadd(&list, &CoaddSpec::default()).unwrap();
    let m = c.obs.image.nrow();
    // Interior pixels (every epoch covers them with its full kernel).
    let mid = (m as f64 - 1.0) / 2.0;
    let inner: Vec<usize> = (0..m * m)
        .filter(|p| ((p / m) as f64 - mid).hypot((p % m) as f64 - mid) * 0.8 < 44.0)
        .collect();
    let var = |img: &Image| {
        let x: Vec<f64> = inner.iter().map(|&p| img.data()[p]).collect();
        let mean = x.iter().sum::<f64>() / x.len() as f64;
        x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (x.len() - 1) as f64
    };
    let v_img = var(&c.obs.image);
    let v_noise = var(c.obs.noise.as_ref().unwrap());
    let v_pred = inner
        .iter()
        .map(|&p| 1.0 / c.obs.weight.data()[p])
        .sum::<f64>()
        / inner.len() as f64;
    // About 9,000 pixels, correlated over a few: the variance estimates scatter by ≈ 2–3 %.
    assert!(
        (v_img / v_pred - 1.0).abs() < 0.06,
        "image {v_img} vs predicted {v_pred}"
    );
    assert!(
        (v_noise / v_pred - 1.0).abs() < 0.06,
        "noise {v_noise} vs predicted {v_pred}"
    );
    // Inverse-variance weights with max-weight epochs: the coadd is deeper than the best epoch
    // (per unit area: the coadd pixel is 0.64 of a native one).
    let best = 0.8f64 * 0.8;
    assert!(v_pred < best * best * 0.64, "coadd variance {v_pred}");
}

#[test]
fn a_masked_cosmic_ray_is_left_out_and_the_other_epochs_cover_its_pixels() {
    let gal = Profile::gaussian_sigma(0.25, 1000.0);
    let psf = |_: f64| Profile::gaussian_sigma(0.15, 1.0);
    let clean = epochs(&gal, psf, 32, &ANGLES, 1.0);
    let mut hit = clean.clone();
    let p = 15 * 32 + 17;
    hit[2].image.data_mut()[p] = 1e6;
    let mut mask = vec![0u32; 32 * 32];
    mask[p] = 4;
    hit[2].bmask = Some(mask);
    let a = coadd(&clean, &CoaddSpec::default()).unwrap();
    let b = coadd(&hit, &CoaddSpec::default()).unwrap();
    assert_eq!(a.masked_fraction, 0.0);
    assert!(
        b.masked_fraction > 0.0 && b.masked_fraction < 0.05,
        "{}",
        b.masked_fraction
    );
    assert!(
        b.obs.bmask.is_none(),
        "every pixel stays covered by four epochs"
    );
    let peak = a.obs.image.max();
    let worst = a
        .obs
        .image
        .data()
        .iter()
        .zip(b.obs.image.data())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    // Left-out epochs change the interpolation error only: the epochs agree on the sky.
    assert!(worst < 2e-3 * peak, "worst change {worst} of peak {peak}");
    // Fewer epochs there: the weight map drops.
    let wa = a.obs.weight.data().iter().cloned().fold(f64::MAX, f64::min);
    let wb = b.obs.weight.data().iter().cloned().fold(f64::MAX, f64::min);
    assert!(wb < 0.9 * wa, "weights {wb} vs {wa}");
}

#[test]
fn unusable_epochs_are_left_out_and_none_left_is_an_error() {
    let gal = Profile::gaussian_sigma(0.25, 1000.0);
    let psf = |_: f64| Profile::gaussian_sigma(0.15, 1.0);
    let mut list = epochs(&gal, psf, 32, &ANGLES[..3], 1.0);
    // Epoch 1: 30 % of its pixels have zero weight (below roman_imsim's 80 % rule).
    for p in 0..(32 * 32 * 3 / 10) {
        list[1].weight.data_mut()[p] = 0.0;
    }
    let c = coadd(&list, &CoaddSpec::default()).unwrap();
    assert_eq!(c.used, vec![0, 2]);
    for o in &mut list {
        o.weight = Image::zeros(32, 32);
    }
    assert_eq!(
        coadd(&list, &CoaddSpec::default()).unwrap_err(),
        CoaddError::NoUsableEpoch
    );
}

#[test]
fn an_oversampled_epoch_psf_gives_an_oversampled_coadd_psf() {
    let gal = Profile::gaussian_sigma(0.25, 1000.0);
    let mut list = epochs(
        &gal,
        |_| Profile::gaussian_sigma(0.15, 1.0),
        32,
        &ANGLES[..2],
        1.0,
    );
    for o in &mut list {
        let j = o.psf.jacobian;
        let pj = Jacobian::new(
            32.0,
            32.0,
            j.dvdrow / 2.0,
            j.dvdcol / 2.0,
            j.dudrow / 2.0,
            j.dudcol / 2.0,
        );
        let p = Profile::gaussian_sigma(0.15, 1.0);
        let img = draw_fft(&[&p as &dyn KValue], 65, 65, &pj, true).unwrap();
        o.psf = PsfObs::new(img, 1.0, pj);
    }
    let c = coadd(&list, &CoaddSpec::default()).unwrap();
    assert!((c.obs.psf.jacobian.scale() - 0.8 * S / 2.0).abs() < 1e-12);
    assert_eq!(
        c.obs.psf.image.nrow(),
        83,
        "65 pixels of S/2 at 0.8 S/2 → 82 → odd"
    );
    let (f, _, m) = moments(&c.obs.psf.image, &c.obs.psf.jacobian);
    // The PSF ⊗ the half-size pixel: T = 2 (0.15² + (S/2)²/12).
    let t_want = 2.0 * (0.15 * 0.15 + S * S / 48.0);
    assert!((f - 1.0).abs() < 1e-3, "{f}");
    assert!(
        ((m[0] + m[1]) / t_want - 1.0).abs() < 2e-3,
        "{} vs {t_want}",
        m[0] + m[1]
    );
}

#[test]
fn the_coadd_sampling_factors_are_the_papers() {
    use crate::render::Band;
    let q: Vec<f64> = [Band::J129, Band::H158, Band::F184]
        .iter()
        .map(|&b| coadd_sampling_factor(b, 0.8))
        .collect();
    // Paper Table 5: 1.10, 1.35, 1.64 (two decimals).
    for (got, want) in q.iter().zip([1.10, 1.35, 1.64]) {
        assert!((got - want).abs() < 0.006, "{got} vs {want}");
    }
}

/// m1, m2 of noiseless ring pairs (four pairs, |e| = 0.2, g = 0.02) of a Gaussian galaxy seen
/// in the five rotated, dithered epochs of `ANGLES` with a well-sampled Gaussian PSF (σ 0.25″,
/// 2.3 native pixels), measured by metacal on the epochs jointly or on their coadd.
fn ring_m(coadded: bool) -> [f64; 2] {
    use crate::measure::{MeasureConfig, measure_object};
    use crate::observation::MultiBandObsList;
    let g = 0.02;
    let cfg = MeasureConfig::default();
    let mut est = [[0.0; 2]; 2];
    for (comp, est_c) in est.iter_mut().enumerate() {
        for (si, sign) in [1.0, -1.0].into_iter().enumerate() {
            let (mut sum_g, mut sum_r) = (0.0, 0.0);
            for k in 0..8 {
                let phi = (k / 2) as f64 * std::f64::consts::PI / 8.0
                    + (k % 2) as f64 * std::f64::consts::FRAC_PI_2;
                let (s2, c2) = (2.0 * phi).sin_cos();
                let shear = if comp == 0 {
                    (sign * g, 0.0)
                } else {
                    (0.0, sign * g)
                };
                let gal = Profile::gaussian_sigma(0.3, 5000.0)
                    .shear(0.2 * c2, 0.2 * s2)
                    .shear(shear.0, shear.1);
                let mut list = epochs(
                    &gal,
                    |_| Profile::gaussian_sigma(0.25, 1.0),
                    48,
                    &ANGLES,
                    1e6,
                );
                for o in &mut list {
                    o.noise = Some(Image::zeros(48, 48));
                }
                let mb = if coadded {
                    MultiBandObsList::single(coadd(&list, &CoaddSpec::default()).unwrap().obs)
                } else {
                    MultiBandObsList { bands: vec![list] }
                };
                let mut rng = SfRng::for_key(3, Purpose::Fit, &[k as u64]);
                let m = measure_object(&mb, &cfg, &mut rng);
                assert!(m.iter().all(|x| x.flags == 0), "{m:?}");
                // Types: noshear, 1p, 1m, 2p, 2m.
                sum_g += m[0].g[comp];
                sum_r += (m[1 + 2 * comp].g[comp] - m[2 + 2 * comp].g[comp]) / 0.02;
            }
            est_c[si] = sum_g / sum_r;
        }
    }
    [
        (est[0][0] - est[0][1]) / (2.0 * g) - 1.0,
        (est[1][0] - est[1][1]) / (2.0 * g) - 1.0,
    ]
}

/// With a well-sampled PSF, metacal on the coadd gives the same m as on the epochs jointly:
/// metacal's noiseless g² response (4e-4 at g = 0.02), so the coadd and its PSF are
/// consistent to the 1e-4 level.
#[test]
fn metacal_on_a_well_sampled_coadd_gives_the_g2_response() {
    let me = ring_m(false);
    let co = ring_m(true);
    eprintln!("ring m: epochs {me:?}, coadd {co:?}");
    // Measured: epochs (4.08, 4.10)e-4, coadd (4.58, 4.59)e-4; with psc's DC-conserving
    // kernel the coadd gives (5.48, 4.88)e-4.
    for m in me.iter().chain(&co) {
        assert!((m - 4e-4).abs() < 1e-4, "epochs {me:?}, coadd {co:?}");
    }
}

/// The flux-weighted multi-band coadd of a galaxy seen in two bands with different PSFs and
/// fluxes: its image is the galaxy convolved with its PSF (second moments add), which holds
/// only with the PSF's epochs weighted by their band's flux.
#[test]
fn the_flux_weighted_multiband_coadd_image_is_the_galaxy_convolved_with_its_psf() {
    let (g1, g2) = (0.15, 0.05);
    let shape = |flux: f64| Profile::gaussian_sigma(0.25, flux).shear(g1, g2);
    let narrow = epochs(
        &shape(1000.0),
        |_| Profile::gaussian_sigma(0.12, 1.0),
        48,
        &ANGLES[..3],
        1.0,
    );
    let wide = epochs(
        &shape(3000.0),
        |_| Profile::gaussian_sigma(0.22, 1.0),
        48,
        &ANGLES[2..],
        1.0,
    );
    let bands = [narrow, wide];
    let gg = g1 * g1 + g2 * g2;
    let t_gal = 2.0 * 0.25f64 * 0.25 * (1.0 + gg) / (1.0 - gg);
    let residual = |fluxes: [f64; 2]| {
        let c = coadd_bands(&bands, &fluxes, &CoaddSpec::default()).unwrap();
        assert_eq!(c.used.len(), 6);
        let (_, _, mi) = moments(&c.obs.image, &c.obs.jacobian);
        let (_, _, mp) = moments(&c.obs.psf.image, &c.obs.psf.jacobian);
        (mi[0] + mi[1] - (mp[0] + mp[1])) / t_gal - 1.0
    };
    let weighted = residual([1000.0, 3000.0]);
    let naive = residual([1.0, 1.0]);
    eprintln!(
        "T(image) − T(PSF) vs T(galaxy): flux-weighted {weighted:.2e}, unweighted {naive:.2e}"
    );
    assert!(weighted.abs() < 1e-4, "{weighted}");
    assert!(
        naive.abs() > 0.05,
        "the PSF weights must matter here: {naive}"
    );
}
