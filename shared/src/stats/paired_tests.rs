//! Known-answer and statistical tests of the paired (joint-bootstrap) difference estimator.

use super::*;
use crate::job::realisation_shear;
use crate::rng::SfRng;
use crate::row::{MetacalType, ShapeMeasurement, ShapeRow, Truth, flags};

const STEP: f64 = 0.01;
const SHEAR: f64 = 0.02;

/// A synthetic row: noshear shape `g`, the sheared types `base ± step·r` (diagonal response).
fn row(
    region: u64,
    object: u32,
    s: u8,
    twin: bool,
    g: [f64; 2],
    base: [f64; 2],
    r: f64,
) -> ShapeRow {
    let mut mcal = [ShapeMeasurement::default(); 5];
    for t in MetacalType::ALL {
        let (d1, d2) = t.shear(STEP);
        mcal[t as usize].g = if t == MetacalType::NoShear {
            g
        } else {
            [base[0] + r * d1, base[1] + r * d2]
        };
    }
    ShapeRow {
        region,
        realisation: s,
        object,
        variant: 0,
        ring_twin: twin,
        stamp: 64,
        mcal,
        truth: Truth::default(),
    }
}

/// Synthetic noisy objects: shape noise `se` common to the realisations (ring twins negated),
/// per-object response 0.8 ± `sr`, per-realisation pixel noise `sn`, all from `seed`; plus an
/// extra noise `extra` on the noshear shapes from `extra_seed` (what makes a variant differ).
fn synth(n: u32, ring: bool, seed: u64, extra: f64, extra_seed: u64) -> Vec<ShapeRow> {
    let (se, sr, sn) = (0.25, 0.3, 0.1);
    let mut rng = SfRng::from_seed(seed);
    let mut xr = SfRng::from_seed(extra_seed);
    let mut rows = Vec::new();
    let mut e = [0.0; 2];
    for i in 0..n {
        if !ring || i % 2 == 0 {
            e = [se * rng.normal(), se * rng.normal()];
        } else {
            e = [-e[0], -e[1]];
        }
        let r = 0.8 + sr * rng.normal();
        for s in 0..4u8 {
            let (g1, g2) = realisation_shear(s, SHEAR);
            let g = [
                r * g1 + e[0] + sn * rng.normal(),
                r * g2 + e[1] + sn * rng.normal(),
            ];
            let gn = [g[0] + extra * xr.normal(), g[1] + extra * xr.normal()];
            rows.push(row(3, i, s, ring && i % 2 == 1, gn, g, r));
        }
    }
    rows
}

fn acc_of(rows: &[ShapeRow]) -> BiasAccumulator {
    let mut a = BiasAccumulator::with_step(SHEAR, STEP);
    rows.iter().for_each(|r| a.add(r));
    a
}

/// Poisson path: whole objects of both variants (rows are object-major, realisations 0..4).
fn poisson_of(reference: &[ShapeRow], variant: &[ShapeRow], n: usize, seed: u64) -> PairedPoisson {
    let mut p = PairedPoisson::new(SHEAR, STEP, STEP, n, seed);
    for (a, b) in reference.chunks(4).zip(variant.chunks(4)) {
        let a: [ShapeRow; 4] = a.to_vec().try_into().unwrap();
        let b: [ShapeRow; 4] = b.to_vec().try_into().unwrap();
        p.add_object(&a, &b).unwrap();
    }
    p
}

fn scale_noshear(rows: &[ShapeRow], f: f64) -> Vec<ShapeRow> {
    rows.iter()
        .cloned()
        .map(|mut r| {
            let m = &mut r.mcal[MetacalType::NoShear as usize];
            m.g = [m.g[0] * f, m.g[1] * f];
            r
        })
        .collect()
}

/// Two identical variants: Δ = 0 and σ = 0 exactly, in both paths, with and without rings.
#[test]
fn identical_variants_give_zero_with_zero_error() {
    for ring in [false, true] {
        let rows = synth(300, ring, 5, 0.0, 0);
        let (a, b) = (acc_of(&rows), acc_of(&rows));
        let p = paired_bootstrap(&a, &b, 50, 9).unwrap().unwrap();
        assert_eq!((p.n_objects, p.n_replicates), (300, 50));
        assert_eq!(p.n_units, if ring { 150 } else { 300 });
        assert_eq!((p.n_reference_only, p.n_variant_only), (0, 0));
        for v in [
            p.dm1, p.dm1_err, p.dm2, p.dm2_err, p.dc1, p.dc1_err, p.dc2, p.dc2_err,
        ] {
            assert_eq!(v, 0.0, "{p:?}");
        }
        assert!(p.ref_m1_err > 0.0);
        let q = poisson_of(&rows, &rows, 50, 9).summary().unwrap();
        assert_eq!(q.n_objects, 300);
        for v in [
            q.dm1, q.dm1_err, q.dm2, q.dm2_err, q.dc1, q.dc1_err, q.dc2, q.dc2_err,
        ] {
            assert_eq!(v, 0.0, "{q:?}");
        }
    }
}

/// Noshear shapes scaled by (1 + ε), responses unchanged: every calibrated shear scales by
/// (1 + ε), so Δm = ε (1 + m_ref), Δc = ε c_ref (to rounding), and in every replicate the same
/// holds, so σ(Δm) = ε σ(m_ref): tiny.
#[test]
fn scaled_noshear_shapes_give_known_delta() {
    let eps = 1e-3;
    let rows = synth(400, true, 11, 0.0, 0);
    let var = scale_noshear(&rows, 1.0 + eps);
    let a = acc_of(&rows);
    let r = a.bootstrap(64, 3).unwrap();
    let p = paired_bootstrap(&a, &acc_of(&var), 64, 3).unwrap().unwrap();
    let close = |x: f64, want: f64| (x - want).abs() <= 1e-12 * (want.abs() + 1e-3);
    assert!(
        close(p.dm1, eps * (1.0 + r.m1)),
        "{} vs {}",
        p.dm1,
        eps * (1.0 + r.m1)
    );
    assert!(close(p.dm2, eps * (1.0 + r.m2)));
    assert!(
        close(p.dc1, eps * r.c1) && close(p.dc2, eps * r.c2),
        "{p:?}"
    );
    // "Δm = ε to rounding": off only by ε·m_ref (the reference's own bias).
    assert!((p.dm1 - eps).abs() <= eps * r.m1.abs() * (1.0 + 1e-9) + 1e-15);
    // Same replicates as the reference's own bootstrap, scaled by ε.
    assert_eq!(p.ref_m1_err, r.m1_err);
    assert!(
        (p.dm1_err - eps * r.m1_err).abs() <= 1e-6 * eps * r.m1_err,
        "{p:?} {r:?}"
    );
    assert!((p.dm2_err - eps * r.m2_err).abs() <= 1e-6 * eps * r.m2_err);
    let q = poisson_of(&rows, &var, 64, 3).summary().unwrap();
    assert!(close(q.dm1, p.dm1) && close(q.dc2, p.dc2), "{q:?}");
    assert!((q.dm1_err - eps * q.ref_m1_err).abs() <= 1e-6 * eps * q.ref_m1_err);
}

/// Every shape (noshear and sheared) scaled by the same factor: the response is recomputed in
/// every replicate and scales too, so m and c do not move (Δ at rounding level).
#[test]
fn scaling_every_shape_leaves_m_unchanged() {
    let rows = synth(200, false, 2, 0.0, 0);
    let var: Vec<ShapeRow> = rows
        .iter()
        .cloned()
        .map(|mut r| {
            for m in &mut r.mcal {
                m.g = [m.g[0] * 1.01, m.g[1] * 1.01];
            }
            r
        })
        .collect();
    let p = paired_bootstrap(&acc_of(&rows), &acc_of(&var), 40, 1)
        .unwrap()
        .unwrap();
    for v in [p.dm1, p.dm2, p.dc1, p.dc2, p.dm1_err, p.dm2_err] {
        assert!(v.abs() < 1e-13, "{p:?}");
    }
}

/// The point of pairing, seeded and statistical: a variant that differs from the reference by
/// a small extra noise has σ(Δm) far below σ(m); an independent one (other objects, other
/// noise) has σ(Δm) ≈ √2 σ(m). Tolerance: with 400 replicates each bootstrap σ is known to
/// ≈ 3.5 %, so the ratio's window [1.2, 1.65] around √2 = 1.414 is more than 4σ wide.
#[test]
fn paired_error_is_small_when_correlated_and_sqrt2_when_independent() {
    let n = 4000;
    let reference = synth(n, false, 21, 0.0, 0);
    let close = synth(n, false, 21, 0.01, 99);
    let other = synth(n, false, 22, 0.0, 0);
    let a = acc_of(&reference);
    let pc = paired_bootstrap(&a, &acc_of(&close), 400, 4)
        .unwrap()
        .unwrap();
    let pi = paired_bootstrap(&a, &acc_of(&other), 400, 4)
        .unwrap()
        .unwrap();
    for (d, m) in [(pc.dm1_err, pc.ref_m1_err), (pc.dm2_err, pc.ref_m2_err)] {
        assert!(d < 0.2 * m, "correlated: σ(Δm) {d} vs σ(m) {m}");
    }
    for (d, m) in [(pi.dm1_err, pi.ref_m1_err), (pi.dm2_err, pi.ref_m2_err)] {
        let ratio = d / m;
        assert!(
            (1.2..1.65).contains(&ratio),
            "independent: σ(Δm)/σ(m) = {ratio}"
        );
    }
    // The Poisson joint bootstrap agrees with the exact one (same statistic, other weights).
    let qc = poisson_of(&reference, &close, 400, 4).summary().unwrap();
    assert!((qc.dm1 - pc.dm1).abs() < 1e-12);
    let r = qc.dm1_err / pc.dm1_err;
    assert!((0.8..1.25).contains(&r), "Poisson/exact σ(Δm1) = {r}");
}

/// An object flagged in one realisation of the variant drops out of the difference in both
/// variants: the result is bit for bit that of the reference without it.
#[test]
fn objects_flagged_in_either_variant_leave_the_pair() {
    let rows = synth(100, false, 8, 0.0, 0);
    let mut var = synth(100, false, 8, 0.02, 5);
    var[4 * 17 + 2].mcal[MetacalType::P1 as usize].flags = flags::GAL_FAILURE;
    let p = paired_bootstrap(&acc_of(&rows), &acc_of(&var), 30, 2)
        .unwrap()
        .unwrap();
    assert_eq!(
        (p.n_objects, p.n_reference_only, p.n_variant_only),
        (99, 1, 0)
    );
    let keep = |rs: &[ShapeRow]| -> Vec<ShapeRow> {
        rs.iter().filter(|r| r.object != 17).cloned().collect()
    };
    let want = paired_bootstrap(&acc_of(&keep(&rows)), &acc_of(&keep(&var)), 30, 2)
        .unwrap()
        .unwrap();
    assert_eq!(p.dm1, want.dm1);
    assert_eq!(p.dm1_err, want.dm1_err);
    assert_eq!(p.dc2_err, want.dc2_err);
    // Poisson: the object is skipped in both variants too.
    let q = poisson_of(&rows, &var, 30, 2);
    assert_eq!((q.n_objects(), q.skipped()), (99, 1));
}

#[test]
fn different_shears_and_mismatched_rows_are_errors() {
    let rows = synth(10, false, 1, 0.0, 0);
    let a = acc_of(&rows);
    let mut b = BiasAccumulator::with_step(0.05, STEP);
    rows.iter().for_each(|r| b.add(r));
    let e = paired_bootstrap(&a, &b, 10, 1).unwrap_err();
    assert!(e.to_string().contains("same shear"), "{e}");
    assert!(
        paired_bootstrap(&a, &BiasAccumulator::new(SHEAR), 10, 1)
            .unwrap()
            .is_none()
    );
    let mut p = PairedPoisson::new(SHEAR, STEP, STEP, 4, 1);
    let obj = |o: usize| -> [ShapeRow; 4] { rows[4 * o..4 * o + 4].to_vec().try_into().unwrap() };
    assert!(p.add_object(&obj(0), &obj(1)).is_err());
    let mut twice = obj(0);
    twice[3].realisation = 0;
    assert!(p.add_object(&obj(0), &twice).is_err());
    assert!(p.summary().is_none());
    let mut other = PairedPoisson::new(SHEAR, STEP, STEP, 5, 1);
    assert!(other.merge(&p).is_err());
}

/// Merging per-job paired Poisson accumulators equals one fed everything.
#[test]
fn paired_poisson_merges_by_addition() {
    let rows = synth(60, true, 4, 0.0, 0);
    let var = synth(60, true, 4, 0.01, 3);
    let all = poisson_of(&rows, &var, 20, 6).summary().unwrap();
    let mut first = poisson_of(&rows[..120], &var[..120], 20, 6);
    first
        .merge(&poisson_of(&rows[120..], &var[120..], 20, 6))
        .unwrap();
    let m = first.summary().unwrap();
    assert!((m.dm1 - all.dm1).abs() < 1e-14 && (m.dm1_err - all.dm1_err).abs() < 1e-14);
    assert_eq!(m.n_objects, 60);
}

/// A campaign's variants share every random draw (metacal noise field and fit guesses too): two
/// variants with the same settings give the same row, so a paired Δ is the setting's effect
/// alone. Variant 0's stream is the one it always had.
#[test]
fn variants_share_the_measurement_draws() {
    use crate::job::{JobSpec, VariantSpec, measure_object};
    let mut sim = crate::sim::preset("basic-0.02").unwrap();
    sim.stamp_override = Some(32);
    let v = VariantSpec {
        name: "a".into(),
        sim,
        measure: Default::default(),
    };
    let mut b = v.clone();
    b.name = "b".into();
    b.measure.metacal.use_noise_image = false;
    let spec = JobSpec {
        campaign_seed: 4,
        region: 7,
        realisation: 2,
        n_objects: 3,
        variants: vec![v.clone(), v.clone(), b.clone(), b],
        meds: None,
    };
    for o in 0..3 {
        let rows: Vec<ShapeRow> = (0..4).map(|i| measure_object(&spec, i, o)).collect();
        let same = |x: &ShapeRow, y: &ShapeRow| {
            let mut y = *y;
            y.variant = x.variant;
            assert_eq!(x, &y);
        };
        same(&rows[0], &rows[1]);
        same(&rows[2], &rows[3]);
        assert_eq!(rows[0].variant, 0);
        assert_eq!(rows[3].variant, 3);
    }
}
