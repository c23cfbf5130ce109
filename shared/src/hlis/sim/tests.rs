//! Rendering and measuring realistic HLIS objects: paired realisations, flags, the noiseless
//! ring test of multi-epoch, rotated Roman PSFs.

use super::*;
use crate::job::{JobSpec, VariantSpec};

const SEED: u64 = 2029;

fn region() -> u64 {
    crate::sim::regions::pixel_of(53.0, -28.0)
}

fn hlis_sim(noise: bool) -> crate::sim::SimSpec {
    let mut s = crate::sim::preset("roman-hlis").expect("preset");
    s.noise = noise;
    s
}

/// A cheap HLIS spec for the default suite: H158 only, three visits, the default everything
/// else (the full preset costs seconds per object: `docs/hlis.md`).
fn small_sim(noise: bool) -> crate::sim::SimSpec {
    let mut s = hlis_sim(noise);
    let h = s.hlis.as_mut().unwrap();
    h.bands = vec![Band::H158];
    h.exposures.visits = 3;
    s
}

fn job(sim: crate::sim::SimSpec, realisation: u8, n_objects: u32) -> JobSpec {
    JobSpec {
        campaign_seed: SEED,
        region: region(),
        realisation,
        n_objects,
        variants: vec![VariantSpec {
            name: "roman-hlis".into(),
            sim,
            measure: Default::default(),
        }],
        meds: None,
    }
}

/// The four realisations of an object share its stamp, epochs and noise; only the shear
/// differs. Every epoch has a weight, a noise image and a mask of the stamp's shape.
#[test]
fn realisations_share_stamp_epochs_and_noise() {
    let mut sim = hlis_sim(true);
    sim.hlis.as_mut().unwrap().exposures.visits = 2;
    let h = sim.hlis.clone().unwrap();
    let a = render_hlis_object(&sim, &h, SEED, region(), 0, 3, 8)
        .unwrap()
        .unwrap();
    let b = render_hlis_object(&sim, &h, SEED, region(), 2, 3, 8)
        .unwrap()
        .unwrap();
    assert_eq!(a.stamp, b.stamp);
    assert_eq!(a.bands, b.bands);
    assert!(a.obs.iter().count() >= 2, "{} epochs", a.obs.iter().count());
    for (x, y) in a.obs.iter().zip(b.obs.iter()) {
        assert_eq!(x.noise, y.noise);
        assert_eq!(x.jacobian, y.jacobian);
        assert_ne!(x.image, y.image);
        assert_eq!(x.image.shape(), (a.stamp, a.stamp));
        assert_eq!(x.weight.shape(), x.image.shape());
        assert!(x.bmask.is_some());
        let np = psf_stamp_side(&h);
        assert_eq!(x.psf.image.shape(), (np, np));
        assert_eq!(np, 131);
    }
    // Deterministic.
    let again = render_hlis_object(&sim, &h, SEED, region(), 0, 3, 8)
        .unwrap()
        .unwrap();
    assert_eq!(again.obs, a.obs);
}

/// Galaxies of a job are a prefix of those of a larger job (ids are candidate indices).
#[test]
fn galaxies_are_a_prefix_and_pass_the_selection() {
    let p = PopulationSpec::default();
    let a = draw_galaxies(&p, SEED, region(), 5).unwrap();
    let b = draw_galaxies(&p, SEED, region(), 9).unwrap();
    assert_eq!(a[..], b[..5]);
    assert!(b.iter().all(|g| p.selected(g)));
    assert!(b.windows(2).all(|w| w[0].id < w[1].id));
    // A region that is not an nside-512 pixel is an error, not a panic.
    assert!(draw_galaxies(&p, SEED, u64::MAX, 3).is_err());
}

/// An object off every SCA is flagged NO_EPOCH_CUTOUTS and the job goes on; an invalid spec is
/// a config error naming the field.
#[test]
fn objects_off_every_sca_are_flagged_and_specs_are_checked() {
    let mut sim = hlis_sim(true);
    let h = sim.hlis.as_mut().unwrap();
    // Pointings far from the region (random layout in a wide disk, one visit): most objects
    // are seen by no SCA.
    h.exposures.layout = super::exposure::Layout::Random;
    h.exposures.pointing_radius_deg = 5.0;
    h.exposures.visits = 1;
    h.bands = vec![Band::H158];
    let spec = job(sim.clone(), 0, 6);
    let rows: Vec<_> = (0..6)
        .map(|i| crate::job::measure_object(&spec, 0, i))
        .collect();
    let off = rows
        .iter()
        .filter(|r| r.mcal[0].flags == crate::row::flags::NO_EPOCH_CUTOUTS)
        .count();
    assert!(off >= 1, "{rows:?}");
    let mut bad = hlis_sim(true);
    bad.hlis.as_mut().unwrap().exposures.visits = 0;
    match bad.validate() {
        Err(Error::Config { field, .. }) => assert_eq!(field, "sim.hlis.exposures.visits"),
        other => panic!("{other:?}"),
    }
    let mut bad = hlis_sim(true);
    bad.hlis.as_mut().unwrap().bands = vec![Band::Y106];
    assert!(bad.validate().is_err());
    let mut bad = hlis_sim(true);
    bad.hlis.as_mut().unwrap().exposures.exptime = 100.0;
    match bad.validate() {
        Err(Error::Config { field, .. }) => assert_eq!(field, "sim.hlis.exposures.exptime"),
        other => panic!("{other:?}"),
    }
}

/// Noisy objects measure: finite shapes in every metacal type (multi-epoch metacal of the
/// rendered, detector-processed exposures). With one band and three visits the faintest
/// objects of the S/N > 18 (multi-band, six-epoch) sample are below S/N 10 here and may fail
/// their fit; the brighter half must not.
#[test]
fn noisy_objects_measure() {
    let sim = small_sim(true);
    let spec = job(sim.clone(), 0, 8);
    let d = region_data(sim.hlis.as_ref().unwrap(), SEED, region(), 8).unwrap();
    let mut by_snr: Vec<(f64, u32)> = (0..8)
        .map(|i| (d.galaxies[i].snr_multi, i as u32))
        .collect();
    by_snr.sort_by(|a, b| b.0.total_cmp(&a.0));
    for &(snr, i) in &by_snr[..4] {
        let r = crate::job::measure_object(&spec, 0, i);
        assert_eq!(r.mcal[0].flags, 0, "object {i} (S/N {snr:.0}): {r:?}");
        assert!(
            r.mcal
                .iter()
                .all(|m| m.g[0].is_finite() && m.g[1].is_finite())
        );
        assert!(r.stamp >= 32 && r.truth.hlr > 0.0, "{r:?}");
    }
}

/// m and c of noiseless ring pairs (every detector effect off) over `n` objects.
fn ring_summary(sim: &crate::sim::SimSpec, n: u32) -> crate::stats::BiasSummary {
    let mut sim = sim.clone();
    sim.noise = false;
    sim.ring = true;
    let mut acc = crate::stats::BiasAccumulator::with_step(sim.shear, 0.01);
    for r in 0..4u8 {
        let spec = job(sim.clone(), r, n);
        for i in 0..n {
            acc.add(&crate::job::measure_object(&spec, 0, i));
        }
    }
    acc.bootstrap(200, SEED).expect("an estimate")
}

/// m within 3σ (+2e-4 for the bootstrap's own scatter on few pairs) of metacal's known g²
/// response (4e-4 at g = 0.02) and c within 3σ (+1e-4) of 0.
fn assert_g2_response(s: &crate::stats::BiasSummary, shear: f64) {
    let g2 = shear * shear;
    for (m, sm) in [(s.m1, s.m1_err), (s.m2, s.m2_err)] {
        assert!((m - g2).abs() < 3.0 * sm + 2e-4, "m = {m} ± {sm}: {s:?}");
    }
    for (c, sc) in [(s.c1, s.c1_err), (s.c2, s.c2_err)] {
        assert!(c.abs() < 3.0 * sc + 1e-4, "c = {c} ± {sc}: {s:?}");
    }
    assert_eq!(s.n_flagged, 0, "{s:?}");
}

/// Noiseless ring pairs in H158 seen in three rotated, distorted Roman exposures (oversampled
/// PSF images), every detector effect off: m is metacal's g² response, c is 0. Four pairs
/// (the default suite); the three-band, eight-visit version is ignored below.
#[test]
fn noiseless_ring_pairs_give_the_g2_response() {
    let sim = small_sim(false);
    let s = ring_summary(&sim, 8);
    assert_g2_response(&s, sim.shear);
}

/// The full preset (J129, H158, F184; eight visits, about six epochs per band), noiseless ring
/// pairs: about 5 minutes. `cargo test --release -p shearfarm --lib hlis::sim::tests::full_ -- --ignored --nocapture`
#[test]
#[ignore = "minutes: cargo test --release -p shearfarm --lib hlis::sim::tests::full_ -- --ignored --nocapture"]
fn full_preset_noiseless_ring_pairs_give_the_g2_response() {
    let sim = hlis_sim(false);
    let s = ring_summary(&sim, 16);
    eprintln!("full preset ring pairs: {s:?}");
    assert_g2_response(&s, sim.shear);
}

/// The oversampled PSF image's pixel is the epoch's pixel footprint: with k = 1 the two ways
/// of adding the pixel (the renderer's box in pixel coordinates, or the unit box mapped by the
/// Jacobian into the sky) give the same image on a rotated, mirrored, distorted Jacobian; and
/// the k = 3 image has the flux of the native one.
#[test]
fn oversampled_epoch_psf_adds_the_epochs_pixel() {
    let psf = crate::roman::RomanPsf::centre(Band::H158, 7).unwrap();
    let jac = crate::jacobian::Jacobian::new(0.0, 0.0, 0.0312, -0.1051, -0.1062, -0.0297);
    let psf = psf.with_wcs(&jac).unwrap();
    let (a, _) = epoch_psf_image(&psf, &jac, 33, 1).unwrap();
    let c = 16.0;
    let pjac = jac.with_center(c, c);
    let pixel = crate::profile::Profile::pixel(1.0).transform(jac.uv_matrix());
    let b = draw_fft(&[&psf as &dyn KValue, &pixel], 33, 33, &pjac, false).unwrap();
    let peak = a.max();
    for (x, y) in a.data().iter().zip(b.data()) {
        assert!((x - y).abs() < 1e-9 * peak, "{x} vs {y}");
    }
    let (o, ojac) = epoch_psf_image(&psf, &jac, 99, 3).unwrap();
    assert!((ojac.area() * 9.0 - jac.area()).abs() < 1e-15);
    // Samples of PSF ⊗ pixel times the fine pixel's area, as the simple sims' oversampled
    // stamps: they sum to the flux on the stamp, as the native image does.
    let frac = o.sum() / a.sum();
    assert!((frac - 1.0).abs() < 0.01, "{frac}");
}

/// The epoch PSF with IPC is the native PSF image put through the detector's own IPC step:
/// on a rotated, distorted Jacobian, with a lopsided kernel (so that a flipped direction would
/// show), the interior pixels agree to 1e-9 of the peak; the 2× oversampled image keeps its
/// flux and moves its centroid by the kernel's mean offset.
#[test]
fn the_epoch_psf_with_ipc_is_the_psf_through_the_detectors_ipc() {
    let psf = crate::roman::RomanPsf::centre(Band::H158, 7).unwrap();
    let jac = crate::jacobian::Jacobian::new(0.0, 0.0, 0.0312, -0.1051, -0.1062, -0.0297);
    let psf = psf.with_wcs(&jac).unwrap();
    let kernel = [[0.0, 0.1, 0.0], [0.0, 1.0, 0.5], [0.0, 0.0, 0.0]];
    let (plain, _) = epoch_psf_image(&psf, &jac, 33, 1).unwrap();
    let (with, _) = epoch_psf_image_with(&psf, &jac, 33, 1, Some(&kernel)).unwrap();
    let want = detector::ipc(&plain, &kernel, detector::IpcEdge::Replicate).unwrap();
    let peak = want.max();
    for r in 1..32 {
        for c in 1..32 {
            let (a, b) = (with.get(r, c), want.get(r, c));
            assert!((a - b).abs() < 1e-9 * peak, "({r}, {c}): {a} vs {b}");
        }
    }
    // Oversampled: the same flux (to 1e-4: the kernel moves some of the PSF's wings, 3 % of its
    // light beyond this stamp, across the edge); the centroid (in native pixels) moves by
    // −Σ w d = (−0.5, +0.1) / 1.6 in (column, row) (each pixel takes light from its right-hand
    // neighbour), to 0.01 pixel (the truncated wings pull the stamp's centroid).
    let (o, _) = epoch_psf_image(&psf, &jac, 99, 2).unwrap();
    let (oi, _) = epoch_psf_image_with(&psf, &jac, 99, 2, Some(&kernel)).unwrap();
    assert!(
        (oi.sum() / o.sum() - 1.0).abs() < 1e-4,
        "{} vs {}",
        oi.sum(),
        o.sum()
    );
    // in native pixels: the oversampled image's pixels are half as large
    let centroid = |im: &crate::Image| {
        let (r, c) = im.centroid();
        (r / 2.0, c / 2.0)
    };
    let ((r0, c0), (r1, c1)) = (centroid(&o), centroid(&oi));
    assert!(
        (c1 - c0 + 0.5 / 1.6).abs() < 1e-2,
        "column shift {}",
        c1 - c0
    );
    assert!((r1 - r0 - 0.1 / 1.6).abs() < 1e-2, "row shift {}", r1 - r0);
}

/// m and c of noiseless ring pairs for each of `inputs` measured on the same renders
/// ([`crate::job::measure_object_all`]), over `n` objects.
fn ring_summaries(
    sim: &crate::sim::SimSpec,
    inputs: &[crate::input::InputSpec],
    n: u32,
) -> Vec<crate::stats::BiasSummary> {
    let mut sim = sim.clone();
    sim.noise = false;
    sim.ring = true;
    let mut accs: Vec<_> = inputs
        .iter()
        .map(|_| crate::stats::BiasAccumulator::with_step(sim.shear, 0.01))
        .collect();
    for r in 0..4u8 {
        let mut spec = job(sim.clone(), r, n);
        spec.variants = inputs
            .iter()
            .enumerate()
            .map(|(k, input)| VariantSpec {
                name: format!("v{k}"),
                sim: sim.clone(),
                measure: crate::measure::MeasureConfig {
                    input: input.clone(),
                    ..Default::default()
                },
            })
            .collect();
        for i in 0..n {
            for (acc, row) in accs
                .iter_mut()
                .zip(crate::job::measure_object_all(&spec, i))
            {
                acc.add(&row);
            }
        }
    }
    accs.into_iter()
        .map(|a| a.bootstrap(200, SEED).expect("an estimate"))
        .collect()
}

fn input(bands: &[Band], coadd: bool) -> crate::input::InputSpec {
    crate::input::InputSpec {
        bands: bands.to_vec(),
        min_good_fraction: 0.8,
        coadd: coadd.then(crate::coadd::CoaddSpec::default),
        flux_weighted_bands: false,
    }
}

/// Noiseless ring pairs in H158 (three rotated, distorted exposures, undersampled) measured
/// on their coadd (the paper's single-band coadd): metacal's g² response. Eight pairs
/// (about a minute): four pairs gave m1 = (0.23 ± 0.05) %, a sample too small for its
/// bootstrap error. With psc's way of resampling the PSF ([`crate::coadd::CoaddPsf::Direct`])
/// the same pairs give m1 = (−1.8 ± 1.2) %, with the PSF at the object's phase
/// (tried, not kept) (−0.29 ± 0.17) %; the default gives (−0.00 ± 0.10) %, (0.04 ± 0.08) %.
#[test]
fn noiseless_ring_pairs_give_the_g2_response_on_the_coadd() {
    let sim = small_sim(false);
    let s = ring_summaries(&sim, &[input(&[Band::H158], true)], 16);
    eprintln!("{s:?}");
    assert_g2_response(&s[0], sim.shear);
}

/// The paper's eight variants (Table 5) on the full preset, noiseless ring pairs: each m is
/// metacal's g² response. Run 2026-12-21 (1498 s, 8 pairs; m1, m2 in %): multi-epoch J129
/// (−0.65 ± 0.65, −0.45 ± 0.73), H158 (−0.26 ± 0.23, −0.21 ± 0.19), F184 (0.01 ± 0.02,
/// −0.02 ± 0.05); coadd J129 (0.24 ± 0.14, 0.04 ± 0.28), H158 (−0.03 ± 0.06, −0.06 ± 0.09),
/// F184 (0.05 ± 0.03, −0.02 ± 0.05); multi-band multi-epoch (−0.26 ± 0.25, −0.19 ± 0.27);
/// multi-band coadd (0.05 ± 0.05, −0.02 ± 0.11). Minutes:
/// `cargo test --release -p shearfarm --lib hlis::sim::tests::eight_ -- --ignored --nocapture`
#[test]
#[ignore = "minutes: cargo test --release -p shearfarm --lib hlis::sim::tests::eight_ -- --ignored --nocapture"]
fn eight_variants_noiseless_ring_pairs_give_the_g2_response() {
    let sim = hlis_sim(false);
    let all = [Band::J129, Band::H158, Band::F184];
    let mut inputs = Vec::new();
    for coadd in [false, true] {
        for b in all {
            inputs.push(input(&[b], coadd));
        }
    }
    inputs.push(input(&all, false));
    inputs.push(input(&all, true));
    let s = ring_summaries(&sim, &inputs, 16);
    for (i, x) in inputs.iter().zip(&s) {
        eprintln!("{:?} coadd {}: {x:?}", i.bands, i.coadd.is_some());
    }
    for x in &s {
        assert_g2_response(x, sim.shear);
    }
}

/// The detector chain's deterministic effects (sky + its subtraction, reciprocity failure,
/// saturation, non-linearity, IPC, gain; every noise source off so that the ring pairs stay
/// noiseless and the weights stay 1) and the quantisation, each as a paired difference against
/// the chain switched off.
fn deterministic_chain(quantize: bool) -> DetectorSpec {
    DetectorSpec {
        sky: true,
        reciprocity: true,
        quantize,
        saturation: true,
        nonlinearity: true,
        ipc: true,
        gain: true,
        sky_subtract: true,
        ..DetectorSpec::all_off()
    }
}

/// Paired Δm, Δc (variant − reference) of noiseless ring pairs for each of `variants`, all
/// rendered from the same objects and measured with the default measurement: one bias
/// accumulator per variant, paired with the first ([`crate::stats::paired_bootstrap`]).
fn paired_ring_table(
    variants: &[(&str, crate::sim::SimSpec)],
    n: u32,
) -> Vec<(
    String,
    crate::stats::BiasSummary,
    crate::stats::PairedSummary,
)> {
    let shear = variants[0].1.shear;
    let mut accs: Vec<_> = variants
        .iter()
        .map(|_| crate::stats::BiasAccumulator::with_step(shear, 0.01))
        .collect();
    for r in 0..4u8 {
        let mut spec = job(variants[0].1.clone(), r, n);
        spec.variants = variants
            .iter()
            .map(|(name, sim)| {
                let mut sim = sim.clone();
                sim.ring = true;
                let mut measure = crate::measure::MeasureConfig::default();
                // HLIS_PAIRED_GRID=wide|galsim: metacal's output grid (convergence checks).
                if let Ok(g) = std::env::var("HLIS_PAIRED_GRID") {
                    measure.metacal.grid = serde_json::from_value(serde_json::json!(g))
                        .expect("HLIS_PAIRED_GRID: default, galsim or wide");
                }
                VariantSpec {
                    name: (*name).into(),
                    sim,
                    measure,
                }
            })
            .collect();
        for i in 0..n {
            for (acc, row) in accs
                .iter_mut()
                .zip(crate::job::measure_object_all(&spec, i))
            {
                acc.add(&row);
            }
        }
    }
    let reference = &accs[0];
    variants
        .iter()
        .zip(&accs)
        .map(|((name, _), acc)| {
            let s = acc.bootstrap(200, SEED).expect("an estimate");
            let p = crate::stats::paired_bootstrap(reference, acc, 200, SEED)
                .expect("same shear")
                .expect("common objects");
            ((*name).to_string(), s, p)
        })
        .collect()
}

/// Issue 15's paired experiments on noiseless ring pairs in H158 (three rotated, distorted
/// exposures): the detector chain's deterministic effects together and one by one (IPC with
/// and without it in the PSF images), the quantisation, and the simulation's two defaults that
/// were set from a probe (`psf_oversample = 2` against 1 and 3; the 99.5 % stamp rule against
/// 99.9 %). Measured figures: `docs/hlis.md` ("Detector effects on m").
/// `cargo test --release -p shearfarm --lib hlis::sim::tests::paired_ -- --ignored --nocapture`
#[test]
#[ignore = "tens of minutes: cargo test --release -p shearfarm --lib hlis::sim::tests::paired_ -- --ignored --nocapture"]
fn paired_effects_of_the_detector_chain_and_the_defaults() {
    let n: u32 = std::env::var("HLIS_PAIRED_OBJECTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(32);
    let mut reference = small_sim(true);
    reference.hlis.as_mut().unwrap().detector = DetectorSpec::all_off();
    let with = |f: &dyn Fn(&mut HlisSpec)| {
        let mut s = reference.clone();
        f(s.hlis.as_mut().unwrap());
        s
    };
    // the reference with this detector chain
    let chain = |d: DetectorSpec| with(&move |h| h.detector = d.clone());
    let off = DetectorSpec::all_off;
    let variants = [
        ("chain off (reference)", reference.clone()),
        ("deterministic chain", chain(deterministic_chain(false))),
        (
            "deterministic chain + quantisation",
            chain(deterministic_chain(true)),
        ),
        (
            "sky + reciprocity failure",
            chain(DetectorSpec {
                sky: true,
                reciprocity: true,
                sky_subtract: true,
                ..off()
            }),
        ),
        (
            "sky + non-linearity",
            chain(DetectorSpec {
                sky: true,
                nonlinearity: true,
                sky_subtract: true,
                ..off()
            }),
        ),
        (
            "IPC, PSF with IPC (default)",
            chain(DetectorSpec { ipc: true, ..off() }),
        ),
        (
            "IPC, PSF without IPC (roman_imsim)",
            with(&|h| {
                h.psf_includes_ipc = false;
                h.detector = DetectorSpec { ipc: true, ..off() };
            }),
        ),
        ("psf_oversample 1", with(&|h| h.psf_oversample = 1)),
        ("psf_oversample 3", with(&|h| h.psf_oversample = 3)),
        (
            "stamp rule 99.9 %",
            with(&|h| h.stamp_flux_fraction = 0.999),
        ),
    ];
    let t0 = std::time::Instant::now();
    let table = paired_ring_table(&variants, n);
    eprintln!(
        "{n} objects x 4 realisations x {} variants in {:.0} s",
        variants.len(),
        t0.elapsed().as_secs_f64()
    );
    for (name, s, p) in &table {
        eprintln!(
            "{name:36} m1 {:+.4e} ± {:.1e}  m2 {:+.4e} ± {:.1e} | dm1 {:+.2e} ± {:.1e}  dm2 {:+.2e} ± {:.1e}  dc1 {:+.1e} ± {:.1e}  dc2 {:+.1e} ± {:.1e}  n {} flagged {}",
            s.m1,
            s.m1_err,
            s.m2,
            s.m2_err,
            p.dm1,
            p.dm1_err,
            p.dm2,
            p.dm2_err,
            p.dc1,
            p.dc1_err,
            p.dc2,
            p.dc2_err,
            p.n_objects,
            s.n_flagged
        );
    }
    let dm = |name: &str| {
        let p = &table.iter().find(|t| t.0 == name).expect("variant").2;
        [(p.dm1, p.dm1_err), (p.dm2, p.dm2_err)]
    };
    // The chain's deterministic effects with the PSF that includes IPC, IPC alone, and a
    // 3× oversampled PSF: within 3σ + 1e-3 of the reference (below the requirement).
    for name in [
        "deterministic chain",
        "IPC, PSF with IPC (default)",
        "psf_oversample 3",
    ] {
        for (d, e) in dm(name) {
            assert!(d.is_finite() && e > 0.0, "{name}: Δm = {d} ± {e}");
            assert!(d.abs() < 3.0 * e + 1e-3, "{name}: Δm = {d} ± {e}");
        }
    }
    // IPC that the PSF images leave out (roman_imsim's stamps) biases m low, beyond 3σ.
    for (d, e) in dm("IPC, PSF without IPC (roman_imsim)") {
        assert!(d < -3.0 * e, "IPC without it in the PSF: Δm = {d} ± {e}");
    }
}
