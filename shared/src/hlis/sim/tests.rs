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
    let sim = hlis_sim(true);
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
        assert_eq!(x.psf.image.shape(), (h.psf_stamp, h.psf_stamp));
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
    bad.hlis.as_mut().unwrap().detector.exptime = 100.0;
    match bad.validate() {
        Err(Error::Config { field, .. }) => assert_eq!(field, "sim.hlis.exposures.exptime"),
        other => panic!("{other:?}"),
    }
}

/// A noisy object measures: finite shapes and responses in every metacal type (multi-band,
/// multi-epoch metacal of the rendered exposures).
#[test]
fn a_noisy_object_measures() {
    let spec = job(hlis_sim(true), 0, 4);
    let r = crate::job::measure_object(&spec, 0, 1);
    assert_eq!(r.mcal[0].flags, 0, "{r:?}");
    assert!(
        r.mcal
            .iter()
            .all(|m| m.g[0].is_finite() && m.g[1].is_finite())
    );
    assert!(r.stamp >= 16);
}

/// Noiseless ring pairs seen in multi-epoch, rotated, distorted Roman exposures in three bands,
/// every detector effect off: m within 3σ of metacal's known g² response (4e-4 at g = 0.02),
/// c within 3σ of 0. Eight ring pairs; the bootstrap σ of m is about 1e-3 here (the pairs
/// cancel shape noise, not the PSF anisotropy residual of a few objects).
#[test]
fn noiseless_ring_pairs_give_the_g2_response() {
    let mut sim = hlis_sim(false);
    sim.ring = true;
    let n = 16;
    let mut acc = crate::stats::BiasAccumulator::with_step(sim.shear, 0.01);
    for r in 0..4u8 {
        let spec = job(sim.clone(), r, n);
        for i in 0..n {
            acc.add(&crate::job::measure_object(&spec, 0, i));
        }
    }
    let s = acc.bootstrap(200, SEED).expect("an estimate");
    eprintln!("{s:?}");
    let g2 = sim.shear * sim.shear;
    for (m, sm) in [(s.m1, s.m1_err), (s.m2, s.m2_err)] {
        assert!((m - g2).abs() < 3.0 * sm + 2e-4, "m = {m} ± {sm}");
    }
    for (c, sc) in [(s.c1, s.c1_err), (s.c2, s.c2_err)] {
        assert!(c.abs() < 3.0 * sc + 1e-4, "c = {c} ± {sc}");
    }
}

#[test]
#[ignore = "debug"]
fn debug_metacal_error() {
    let sim = hlis_sim(true);
    let h = sim.hlis.clone().unwrap();
    let o = render_hlis_object(&sim, &h, SEED, region(), 0, 1, 4).unwrap().unwrap();
    for (b, l) in o.obs.bands.iter().enumerate() {
        for (k, x) in l.iter().enumerate() {
            let r = crate::metacal::metacal(x, &Default::default(), &mut SfRng::from_seed(1));
            eprintln!("band {b} epoch {k}: jac det {} psf {:?} -> {:?}", x.jacobian.det(), x.psf.image.shape(), r.err());
        }
    }
    let r = crate::metacal::metacal_multiband(&o.obs, &Default::default(), &mut SfRng::from_seed(1));
    eprintln!("multi: {:?}", r.err());
}
