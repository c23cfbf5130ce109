//! Tests of the detector chain: each effect against its analytic value, the chain's invariants
//! and its statistics. Analytic references were also checked against GalSim 2.8.5
//! (`galsim.roman.addReciprocityFailure`, `applyNonlinearity`, `roman_detectors.fermi_linear`).

use super::*;
use crate::rng::Purpose;

fn rngs(seed: u64) -> (SfRng, SfRng) {
    (
        SfRng::for_key(seed, Purpose::PixelNoise, &[1, 2]),
        SfRng::for_key(seed, Purpose::MetacalNoise, &[1, 2]),
    )
}

const AREA: f64 = 0.11 * 0.11;

fn mean_var(x: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = x.clone().count() as f64;
    let m = x.clone().sum::<f64>() / n;
    let v = x.map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1.0);
    (m, v)
}

/// The interior pixels (one pixel from every edge) of an `n × n` image.
fn interior(img: &Image) -> impl Iterator<Item = f64> + Clone + '_ {
    let n = img.ncol();
    img.data()
        .iter()
        .enumerate()
        .filter(move |(i, _)| {
            let (r, c) = (i / n, i % n);
            r > 0 && c > 0 && r + 1 < img.nrow() && c + 1 < n
        })
        .map(|(_, v)| *v)
}

#[test]
fn reciprocity_known_pixels() {
    // p^(1+a) / t^a with a = 0.0065 / ln 10, t = 139.8 s, p′ = 1 e-/s; the same numbers as
    // GalSim's addReciprocityFailure (1005.56966, 89.88818, 101872.740)
    for (p, want) in [
        (1000.0, 1_005.569_656_570_259_6),
        (90.0, 89.888_179_696_286_05),
        (1e5, 101_872.740_214_753_08),
        (0.0, 0.0),
    ] {
        let got = reciprocity_value(p, 139.8, 0.0065, 1.0);
        assert!((got - want).abs() < 1e-9 * want.max(1.0), "{p}: {got}");
    }
    // p = t p′ is the fixed point
    assert!((reciprocity_value(139.8, 139.8, 0.0065, 1.0) - 139.8).abs() < 1e-12);
    let mut im = Image::from_vec(1, 2, vec![1000.0, -1.0]).unwrap();
    assert!(reciprocity_failure(&mut im, 139.8, 0.0065, 1.0).is_err());
}

#[test]
fn nonlinearity_and_its_inverse() {
    // x + βx² with β = −6e-7: 5e4 → 48,500; 1e5 → 94,000 (GalSim applyNonlinearity)
    assert_eq!(nonlinearity_value(5e4, -6e-7), 48_500.0);
    assert!((nonlinearity_value(1e5, -6e-7) - 94_000.0).abs() < 1e-9);
    let xs = [0.0, 0.3, 1.0, 90.0, 1e4, 1e5, 3e5, -20.0];
    let mut im = Image::from_vec(1, xs.len(), xs.to_vec()).unwrap();
    nonlinearity(&mut im, -6e-7);
    inverse_nonlinearity(&mut im, -6e-7).unwrap();
    // stated tolerance: 1e-12 relative (1e-12 e- absolute near 0)
    for (x, y) in xs.iter().zip(im.data()) {
        assert!((x - y).abs() <= 1e-12 * x.abs().max(1.0), "{x} → {y}");
    }
    // a positive β and β = 0 also invert
    for beta in [0.0, 3e-7] {
        let y = nonlinearity_value(7e4, beta);
        assert!((inverse_nonlinearity_value(y, beta).unwrap() - 7e4).abs() < 1e-8);
    }
    // above 1/(4|β|) = 416,667 e- there is no inverse: an error, image unchanged
    assert!(inverse_nonlinearity_value(4.2e5, -6e-7).is_none());
    let mut bad = Image::from_vec(1, 2, vec![10.0, 4.2e5]).unwrap();
    assert!(inverse_nonlinearity(&mut bad, -6e-7).is_err());
    assert_eq!(bad.data(), &[10.0, 4.2e5]);
}

#[test]
fn quantize_rounds_half_to_even_like_numpy() {
    let mut im = Image::from_vec(1, 7, vec![2.5, 3.5, -0.5, 1.4999, 7.6, -2.6, 4.0]).unwrap();
    quantize(&mut im);
    assert_eq!(im.data(), &[2.0, 4.0, -0.0, 1.0, 8.0, -3.0, 4.0]);
}

#[test]
fn gain_converts_to_adu_rounds_and_back() {
    let mut im = Image::from_vec(1, 3, vec![5.3, 5.0, 7.0]).unwrap();
    adc(&mut im, 2.0, true);
    // 2.65 ADU → 3 → 6 e-; 2.5 → 2 (ties to even) → 4 e-; 3.5 → 4 → 8 e-
    assert_eq!(im.data(), &[6.0, 4.0, 8.0]);
    let mut im = Image::from_vec(1, 2, vec![5.3, -1.25]).unwrap();
    adc(&mut im, 2.0, false);
    assert_eq!(im.data(), &[5.3, -1.25]);
    let mut im = Image::from_vec(1, 1, vec![5.3]).unwrap();
    adc(&mut im, 1.0, true);
    assert_eq!(im.data(), &[5.0]);
}

/// The Poisson sampler against the exact pmf: for each mean (both branches, their border at 10,
/// background and bright-pixel levels) 200,000 draws binned where the expected count is ≥ 20
/// (tails pooled); χ² must stay below dof + 6√(2 dof) (> 4σ), the mean within 5σ.
#[test]
fn poisson_deviates_follow_the_pmf() {
    let n = 200_000;
    let mut r = SfRng::from_seed(41);
    for lam in [0.3, 2.097, 9.99, 10.0, 24.0, 96.0, 5000.0] {
        let draws: Vec<f64> = (0..n).map(|_| poisson_deviate(&mut r, lam)).collect();
        assert!(draws.iter().all(|k| k.fract() == 0.0 && *k >= 0.0));
        let mean = draws.iter().sum::<f64>() / n as f64;
        assert!(
            (mean - lam).abs() < 5.0 * (lam / n as f64).sqrt(),
            "{lam}: {mean}"
        );
        // pmf by the recurrence from k = 0 in log space
        let kmax = (lam + 12.0 * lam.sqrt() + 20.0) as usize;
        let mut ln_p = -lam;
        let mut pmf = Vec::with_capacity(kmax + 1);
        for k in 0..=kmax {
            if k > 0 {
                ln_p += lam.ln() - (k as f64).ln();
            }
            pmf.push(ln_p.exp());
        }
        let mut counts = vec![0.0; kmax + 1];
        for &k in &draws {
            counts[(k as usize).min(kmax)] += 1.0;
        }
        // bins: runs of k merged until the expected count reaches 20
        let (mut chi2, mut dof) = (0.0, 0usize);
        let (mut e, mut o) = (0.0, 0.0);
        for k in 0..=kmax {
            e += pmf[k] * n as f64;
            o += counts[k];
            if e >= 20.0 {
                chi2 += (o - e) * (o - e) / e;
                dof += 1;
                (e, o) = (0.0, 0.0);
            }
        }
        chi2 += if e > 0.0 {
            (o - e) * (o - e) / e.max(1.0)
        } else {
            o
        };
        let dof = dof.max(2) as f64 - 1.0;
        assert!(
            chi2 < dof + 6.0 * (2.0 * dof).sqrt(),
            "{lam}: chi2 {chi2} dof {dof}"
        );
    }
    assert_eq!(poisson_deviate(&mut r, 0.0), 0.0);
    assert_eq!(poisson_deviate(&mut r, -1.0), 0.0);
    // ln k! (table, then Stirling's series) against the direct sum
    let mut direct = 0.0;
    for k in 1..400 {
        direct += (k as f64).ln();
        let got = super::effects::ln_factorial(k as f64);
        assert!(
            (got - direct).abs() < 1e-12 * direct.max(1.0),
            "{k}: {got} vs {direct}"
        );
    }
}

#[test]
fn dark_current_mean_and_variance() {
    let n = 200;
    let mut im = Image::zeros(n, n);
    let mut r = SfRng::from_seed(31);
    let d = 0.015 * 139.8; // 2.097 e-
    add_dark_current(&mut im, d, &mut r);
    let (m, v) = mean_var(im.data().iter().copied());
    let npix = (n * n) as f64;
    // 5σ: sd(mean) = √(d/N) = 0.0072; sd(var) ≈ √((2d² + d)/N) = 0.0137
    assert!((m - d).abs() < 5.0 * (d / npix).sqrt(), "mean {m}");
    assert!(
        (v - d).abs() < 5.0 * ((2.0 * d * d + d) / npix).sqrt(),
        "var {v}"
    );
    assert!(im.data().iter().all(|x| x.fract() == 0.0 && *x >= 0.0));
}

#[test]
fn ipc_kernel_values_and_flux() {
    let k = normalized_kernel(&ROMAN_IPC_KERNEL).unwrap();
    // roman-galsim.md section 1: the kernel sums to 1.065870267 before normalisation
    let s: f64 = ROMAN_IPC_KERNEL.iter().flatten().sum();
    assert!((s - 1.065_870_267).abs() < 1e-9);
    // a delta at (5, 5) spreads as out[y,x] = K[1+5−y][1+5−x] (a correlation)
    let mut im = Image::zeros(11, 11);
    im.set(5, 5, 1000.0);
    for edge in [IpcEdge::Replicate, IpcEdge::Zero, IpcEdge::Wrap] {
        let out = ipc(&im, &ROMAN_IPC_KERNEL, edge).unwrap();
        assert!((out.sum() - 1000.0).abs() < 1e-9, "{edge:?}: {}", out.sum());
        for (r, c, want) in [
            (5, 5, 0.938_200),
            (4, 5, 0.015_133),
            (6, 5, 0.014_448),
            (5, 4, 0.014_636),
            (5, 6, 0.012_947),
            (4, 4, 0.001_126),
            (6, 6, 0.001_191),
        ] {
            assert!(
                (out.get(r, c) / 1000.0 - want).abs() < 1e-6,
                "{edge:?} ({r},{c})"
            );
        }
        assert!((out.get(5, 5) / 1000.0 - k[1][1]).abs() < 1e-15);
    }
    // edge rules on a uniform image: Replicate and Wrap keep it uniform, Zero (GalSim's
    // 'extend') loses the outer kernel weight along the edges
    let flat = Image::filled(6, 7, 100.0);
    for edge in [IpcEdge::Replicate, IpcEdge::Wrap] {
        let out = ipc(&flat, &ROMAN_IPC_KERNEL, edge).unwrap();
        assert!(
            out.data().iter().all(|v| (v - 100.0).abs() < 1e-10),
            "{edge:?}"
        );
    }
    let out = ipc(&flat, &ROMAN_IPC_KERNEL, IpcEdge::Zero).unwrap();
    assert!((out.get(3, 3) - 100.0).abs() < 1e-10);
    let top = 100.0 * (1.0 - k[0].iter().sum::<f64>());
    assert!((out.get(0, 3) - top).abs() < 1e-10);
    // Wrap conserves the total of any image, including flux at the edges
    let mut r = SfRng::from_seed(5);
    let rnd = Image::from_fn(9, 8, |_, _| r.uniform_range(0.0, 50.0));
    let out = ipc(&rnd, &ROMAN_IPC_KERNEL, IpcEdge::Wrap).unwrap();
    assert!((out.sum() - rnd.sum()).abs() < 1e-9);
    // bad kernels
    let mut bad = ROMAN_IPC_KERNEL;
    bad[0][0] = -0.1;
    assert!(ipc(&im, &bad, IpcEdge::Zero).is_err());
    assert!(ipc(&im, &[[0.0; 3]; 3], IpcEdge::Zero).is_err());
}

#[test]
fn saturation_masks_exactly_the_pixels_above_the_limit() {
    let vals = vec![99_999.0, 100_000.0, 100_000.5, 2e5, -5.0, 3.0];
    let mut im = Image::from_vec(2, 3, vals.clone()).unwrap();
    let mut mask = vec![0u32, 4, 0, 0, 0, 0];
    let n = saturate(&mut im, 1e5, &mut mask, BMASK_SATURATED).unwrap();
    assert_eq!(n, 2);
    assert_eq!(mask, vec![0, 4, 1, 1, 0, 0]);
    assert_eq!(
        im.data(),
        &[99_999.0, 100_000.0, 100_000.0, 100_000.0, -5.0, 3.0]
    );
    assert!(saturate(&mut im, 1e5, &mut vec![0; 3], 1).is_err());
}

#[test]
fn persistence_fermi_model() {
    let m = FermiPersistence::default();
    // x = x0: A (t/1000)^-1 / 2; 0.0085 e-/s at t = 1000 s (GalSim fermi_linear)
    assert!((m.current(60_000.0, 1000.0) - 0.0085).abs() < 1e-15);
    assert!((m.current(60_000.0, 500.0) - 0.017).abs() < 1e-15);
    // below the half well: linear, P(half_well) × x / half_well (GalSim: 0.00379515 at 25,000)
    let hw = 0.017 * (5.0f64 / 6.0).powf(0.045) / ((0.2f64).exp() + 1.0);
    assert!((m.current(25_000.0, 1000.0) - 0.5 * hw).abs() < 1e-15);
    assert!((m.current(25_000.0, 1000.0) - 0.003_795_15).abs() < 1e-8);
    assert!((m.current(80_000.0, 1000.0) - 0.010_310_3).abs() < 1e-7);
    assert_eq!(m.current(0.0, 1000.0), 0.0);
    assert_eq!(m.current(-3.0, 1000.0), 0.0);
    // previous exposures at (0.5 + i) t; a background-level exposure adds ≈ 0.027 e-
    let mut im = Image::zeros(2, 2);
    let prev = [Image::filled(2, 2, 90.0), Image::filled(2, 2, 60_000.0)];
    add_persistence(&mut im, &prev, 139.8, &m).unwrap();
    let want = m.current(90.0, 69.9) * 139.8 + m.current(60_000.0, 1.5 * 139.8) * 139.8;
    assert!((im.get(1, 1) - want).abs() < 1e-12);
    assert!((m.current(90.0, 69.9) * 139.8 - 0.027_325_05).abs() < 1e-8);
    assert!(add_persistence(&mut im, &[Image::zeros(3, 2)], 139.8, &m).is_err());
}

#[test]
fn all_off_returns_the_signal_unchanged() {
    let mut r = SfRng::from_seed(8);
    let signal = Image::from_fn(17, 15, |_, _| r.uniform_range(-3.0, 2e5));
    let (mut a, mut b) = rngs(1);
    let e = expose(
        &DetectorSpec::all_off(),
        Band::H158,
        &signal,
        AREA,
        &mut a,
        &mut b,
    )
    .unwrap();
    assert_eq!(e.image, signal);
    assert!(e.weight.data().iter().all(|w| *w == 1.0));
    assert!(e.bmask.iter().all(|m| *m == 0));
    assert!(e.noise.data().iter().all(|v| *v == 0.0));
    assert!(e.background.data().iter().all(|v| *v == 0.0));
}

#[test]
fn sky_per_pixel_uses_table_stray_light_and_thermal() {
    let s = DetectorSpec::default();
    // H158: 48.663 e-/s/arcsec² × 1.1 × 139.8 s × 0.0121 arcsec² + 0.04 e-/s × 139.8 s
    let want = 48.662_775 * 1.1 * 139.8 * AREA + 0.04 * 139.8;
    assert!((s.sky_per_pixel(Band::H158, AREA).unwrap() - want).abs() < 1e-9);
    // the paper's simple-simulation level replaces the table and the stray-light factor
    let p = DetectorSpec {
        sky_level: Some(5714.36),
        thermal_rate: Some(0.0),
        ..DetectorSpec::default()
    };
    assert!((p.sky_per_pixel(Band::J129, AREA).unwrap() - 69.143_756).abs() < 1e-6);
    assert!(s.sky_per_pixel(Band::H158, 0.0).is_err());
    assert!(s.sky_per_pixel(Band::H158, f64::NAN).is_err());
}

/// The noise image's variance matches 1/weight: 256² pixels with every effect on (H158,
/// background ≈ 98 e- before IPC); the sample variance of the interior has a relative sd of
/// √(2/N) = 0.55 %, the tolerance is 3 % (≈ 5σ), well below the 7 % the IPC factor ΣK² alone
/// makes. The background-subtracted noise has mean 0 within 5σ.
#[test]
fn noise_variance_matches_the_weight() {
    for (name, spec) in [
        ("default", DetectorSpec::default()),
        (
            "zero-edge ipc, no read noise",
            DetectorSpec {
                read_noise: false,
                ipc_edge: IpcEdge::Zero,
                ..DetectorSpec::default()
            },
        ),
    ] {
        let n = 256;
        let signal = Image::zeros(n, n);
        let (mut a, mut b) = rngs(77);
        let e = expose(&spec, Band::H158, &signal, AREA, &mut a, &mut b).unwrap();
        let w = e.weight.get(n / 2, n / 2);
        assert!(w > 0.0 && e.weight.all_finite());
        let var_model = 1.0 / w;
        for (what, img) in [("noise", &e.noise), ("image", &e.image)] {
            let (m, v) = mean_var(interior(img));
            let npix = ((n - 2) * (n - 2)) as f64;
            assert!(
                (v / var_model - 1.0).abs() < 0.03,
                "{name} {what}: var {v} vs 1/weight {var_model}"
            );
            assert!(
                m.abs() < 5.0 * (var_model / npix).sqrt(),
                "{name} {what}: mean {m}"
            );
        }
    }
}

#[test]
fn background_model_is_exact_where_it_can_be() {
    // sky + Poisson only: mean B, variance B
    let spec = DetectorSpec {
        sky: true,
        poisson: true,
        ..DetectorSpec::all_off()
    };
    let b = spec.sky_per_pixel(Band::J129, AREA).unwrap();
    let m = background_model(&spec, Band::J129, AREA, (3, 3)).unwrap();
    assert!((m.mean.get(1, 1) - b).abs() < 1e-9 * b);
    assert!((m.variance.get(1, 1) - b).abs() < 1e-9 * b);
    // + IPC with zero edges: the mean follows the kernel's in-image weight, the variance ΣK²
    let spec = DetectorSpec {
        ipc: true,
        ipc_edge: IpcEdge::Zero,
        ..spec
    };
    let m = background_model(&spec, Band::J129, AREA, (4, 5)).unwrap();
    let expect = ipc(&Image::filled(4, 5, b), &ROMAN_IPC_KERNEL, IpcEdge::Zero).unwrap();
    for (x, y) in m.mean.data().iter().zip(expect.data()) {
        assert!((x - y).abs() < 1e-9);
    }
    let k2: f64 = normalized_kernel(&ROMAN_IPC_KERNEL)
        .unwrap()
        .iter()
        .flatten()
        .map(|k| k * k)
        .sum();
    assert!((m.variance.get(2, 2) - k2 * b).abs() < 1e-9);
    // deterministic background (no noise step): the weight is 1, the image is exactly 0
    let spec = DetectorSpec {
        sky: true,
        reciprocity: true,
        quantize: true,
        dark: false,
        sky_subtract: true,
        ..DetectorSpec::all_off()
    };
    let (mut a, mut bb) = rngs(3);
    let e = expose(
        &spec,
        Band::J129,
        &Image::zeros(4, 4),
        AREA,
        &mut a,
        &mut bb,
    )
    .unwrap();
    assert!(e.image.data().iter().all(|v| *v == 0.0), "{:?}", e.image);
    assert!(e.weight.data().iter().all(|w| *w == 1.0));
}

#[test]
fn roman_imsim_subtraction_subtracts_quantised_sky_and_dark() {
    let spec = DetectorSpec {
        sky_subtract_mode: SkySubtractMode::RomanImsim,
        ..DetectorSpec::default()
    };
    let (mut a, mut b) = rngs(4);
    let e = expose(&spec, Band::H158, &Image::zeros(3, 3), AREA, &mut a, &mut b).unwrap();
    let sky = spec.sky_per_pixel(Band::H158, AREA).unwrap();
    let want = sky.round_ties_even() + (0.015f64 * 139.8).round_ties_even();
    assert!(e.background.data().iter().all(|v| *v == want), "{want}");
}

#[test]
fn saturated_pixels_are_masked_with_zero_weight() {
    let n = 9;
    let mut signal = Image::filled(n, n, 50.0);
    signal.set(4, 4, 3e5);
    signal.set(4, 5, 1.2e5);
    let (mut a, mut b) = rngs(9);
    let e = expose(
        &DetectorSpec::default(),
        Band::F184,
        &signal,
        AREA,
        &mut a,
        &mut b,
    )
    .unwrap();
    for i in 0..n * n {
        let sat = i == 4 * n + 4 || i == 4 * n + 5;
        assert_eq!(e.bmask[i] == BMASK_SATURATED, sat, "pixel {i}");
        assert_eq!(e.weight.data()[i] == 0.0, sat, "pixel {i}");
    }
    // the saturated core reads about 1e5 (1 − 6e-2) after non-linearity, minus the background
    assert!(e.image.get(4, 4) < 1e5 && e.image.get(4, 4) > 8.5e4);
}

#[test]
fn determinism_and_independent_noise() {
    let mut r = SfRng::from_seed(2);
    let signal = Image::from_fn(32, 32, |_, _| r.uniform_range(0.0, 500.0));
    let spec = DetectorSpec::default();
    let run = |s1: u64, s2: u64| {
        let mut a = SfRng::for_key(s1, Purpose::PixelNoise, &[0]);
        let mut b = SfRng::for_key(s2, Purpose::MetacalNoise, &[0]);
        expose(&spec, Band::J129, &signal, AREA, &mut a, &mut b).unwrap()
    };
    let x = run(1, 1);
    assert_eq!(x, run(1, 1));
    let y = run(1, 2);
    assert_eq!(x.image, y.image);
    assert_ne!(x.noise, y.noise);
    assert_ne!(x.image, run(2, 1).image);
}

#[test]
fn negative_signal_is_clipped_like_galsim_and_nan_is_an_error() {
    let mut neg = Image::filled(6, 6, 40.0);
    neg.set(2, 3, -7.5);
    let mut zero = neg.clone();
    zero.set(2, 3, 0.0);
    let spec = DetectorSpec::default();
    let (mut a1, mut b1) = rngs(5);
    let (mut a2, mut b2) = rngs(5);
    let e1 = expose(&spec, Band::Y106, &neg, AREA, &mut a1, &mut b1).unwrap();
    let e2 = expose(&spec, Band::Y106, &zero, AREA, &mut a2, &mut b2).unwrap();
    assert_eq!(e1, e2);
    for bad in [f64::NAN, f64::INFINITY] {
        let mut s = zero.clone();
        s.set(1, 1, bad);
        let (mut a, mut b) = rngs(5);
        match expose(&spec, Band::Y106, &s, AREA, &mut a, &mut b) {
            Err(Error::InvalidInput(m)) => assert!(m.contains("row 1, col 1"), "{m}"),
            other => panic!("{other:?}"),
        }
    }
    let (mut a, mut b) = rngs(5);
    assert!(expose(&spec, Band::Y106, &zero, -1.0, &mut a, &mut b).is_err());
}

#[test]
fn invalid_specs_are_errors_naming_the_field() {
    let field_of = |s: DetectorSpec| match s.validate() {
        Err(Error::Config { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    let d = DetectorSpec::default;
    assert_eq!(
        field_of(DetectorSpec {
            exptime: -1.0,
            ..d()
        }),
        "detector.exptime"
    );
    assert_eq!(
        field_of(DetectorSpec {
            nonlinearity_beta: f64::NAN,
            ..d()
        }),
        "detector.nonlinearity_beta"
    );
    let mut k = ROMAN_IPC_KERNEL;
    k[2][1] = f64::NAN;
    assert_eq!(
        field_of(DetectorSpec {
            ipc_kernel: k,
            ..d()
        }),
        "detector.ipc_kernel"
    );
    assert_eq!(
        field_of(DetectorSpec {
            gain_e_per_adu: 0.0,
            ..d()
        }),
        "detector.gain_e_per_adu"
    );
    assert_eq!(
        field_of(DetectorSpec {
            read_noise_sigma: f64::INFINITY,
            ..d()
        }),
        "detector.read_noise_sigma"
    );
    assert_eq!(
        field_of(DetectorSpec {
            sky_position: EclipticPosition {
                latitude_deg: 0.0,
                longitude_deg: 1.0
            },
            ..d()
        }),
        "detector.sky_position"
    );
    assert_eq!(
        field_of(DetectorSpec {
            persistence_previous: vec![10.0, -1.0],
            ..d()
        }),
        "detector.persistence_previous[1]"
    );
    // expose refuses an invalid spec instead of panicking
    let (mut a, mut b) = rngs(1);
    let bad = DetectorSpec {
        dark_current: f64::NAN,
        ..d()
    };
    assert!(expose(&bad, Band::H158, &Image::zeros(4, 4), AREA, &mut a, &mut b).is_err());
    assert!(d().validate().is_ok() && DetectorSpec::all_off().validate().is_ok());
}

#[test]
fn spec_serde_defaults_and_unknown_fields() {
    let s: DetectorSpec = serde_json::from_str(r#"{"ipc": false, "exptime": 100.0}"#).unwrap();
    assert_eq!(
        s,
        DetectorSpec {
            ipc: false,
            exptime: 100.0,
            ..DetectorSpec::default()
        }
    );
    assert!(serde_json::from_str::<DetectorSpec>(r#"{"ipcc": false}"#).is_err());
    let round: DetectorSpec =
        serde_json::from_str(&serde_json::to_string(&DetectorSpec::default()).unwrap()).unwrap();
    assert_eq!(round, DetectorSpec::default());
    let t: DetectorSpec =
        toml::from_str("ipc_edge = \"zero\"\nsky_subtract_mode = \"roman_imsim\"\n").unwrap();
    assert_eq!(t.ipc_edge, IpcEdge::Zero);
    assert_eq!(t.sky_subtract_mode, SkySubtractMode::RomanImsim);
}

/// Each switch alone, through `expose`, gives its formula on known pixels; two switches
/// together show the order (saturation before non-linearity, reciprocity before quantisation).
#[test]
fn each_switch_alone_gives_its_formula_through_expose() {
    let px = [0.0, 2.5, 90.0, 1000.0, 5e4, 2e5];
    let signal = Image::from_vec(2, 3, px.to_vec()).unwrap();
    let off = DetectorSpec::all_off;
    let run = |spec: DetectorSpec| {
        let (mut a, mut b) = rngs(6);
        expose(&spec, Band::H158, &signal, AREA, &mut a, &mut b).unwrap()
    };
    let check = |name: &str, e: &Exposed, f: &dyn Fn(f64) -> f64| {
        for (x, y) in px.iter().zip(e.image.data()) {
            assert!(
                (y - f(*x)).abs() <= 1e-9 * f(*x).abs().max(1.0),
                "{name}: {x} → {y}"
            );
        }
    };
    let e = run(DetectorSpec {
        reciprocity: true,
        ..off()
    });
    check("reciprocity", &e, &|x| {
        reciprocity_value(x, 139.8, 0.0065, 1.0)
    });
    assert!((e.image.get(1, 0) - 1_005.569_656_570_259_6).abs() < 1e-9);
    let e = run(DetectorSpec {
        nonlinearity: true,
        ..off()
    });
    check("nonlinearity", &e, &|x| x - 6e-7 * x * x);
    assert_eq!(e.image.get(1, 1), 48_500.0);
    let e = run(DetectorSpec {
        quantize: true,
        ..off()
    });
    check("quantize", &e, &|x| x.round_ties_even());
    assert_eq!(e.image.get(0, 1), 2.0);
    let e = run(DetectorSpec {
        gain: true,
        quantize: true,
        gain_e_per_adu: 2.0,
        ..off()
    });
    check("gain", &e, &|x| (x / 2.0).round_ties_even() * 2.0);
    let e = run(DetectorSpec { sky: true, ..off() });
    let sky = DetectorSpec::default()
        .sky_per_pixel(Band::H158, AREA)
        .unwrap();
    check("sky", &e, &|x| x + sky);
    // + subtraction of the expected background gives the signal back
    let e = run(DetectorSpec {
        sky: true,
        sky_subtract: true,
        ..off()
    });
    check("sky - background", &e, &|x| x);
    let e = run(DetectorSpec {
        saturation: true,
        nonlinearity: true,
        ..off()
    });
    // clip to 1e5 first, then 1e5 − 6e-7 · 1e10 = 94,000 (the other order would give 1e5)
    assert!((e.image.get(1, 2) - 94_000.0).abs() < 1e-9);
    assert_eq!(e.bmask[5], BMASK_SATURATED);
    assert_eq!(e.weight.data()[5], 0.0);
    // dark alone: integer Poisson counts added, mean 2.097 over a large stamp
    let big = Image::zeros(128, 128);
    let (mut a, mut b) = rngs(7);
    let spec = DetectorSpec {
        dark: true,
        ..off()
    };
    let e = expose(&spec, Band::H158, &big, AREA, &mut a, &mut b).unwrap();
    let (m, _) = mean_var(e.image.data().iter().copied());
    assert!((m - 2.097).abs() < 5.0 * (2.097f64 / 16384.0).sqrt(), "{m}");
    // the weight follows the ADC's resolution: gain² / 12 of rounding variance
    let with_gain = |g: f64| {
        let s = DetectorSpec {
            gain_e_per_adu: g,
            ..DetectorSpec::default()
        };
        background_model(&s, Band::H158, AREA, (3, 3))
            .unwrap()
            .variance
            .get(1, 1)
    };
    assert!((with_gain(2.0) - with_gain(1.0) - 3.0 / 12.0).abs() < 1e-9);
}
