//! Known-answer and statistical tests of the estimator and both bootstraps, on synthetic rows.

use super::*;
use crate::job::realisation_shear;
use crate::rng::SfRng;
use crate::row::{MetacalType, ShapeMeasurement, ShapeRow, Truth, flags};

const STEP: f64 = 0.01;

/// A synthetic row: noshear shape `g`, per-object response matrix `[[r11, r12], [r21, r22]]`,
/// the sheared types built as `g ± step·R column`.
fn row(region: u64, object: u32, s: u8, twin: bool, g: [f64; 2], r: [[f64; 2]; 2]) -> ShapeRow {
    let mut mcal = [ShapeMeasurement::default(); 5];
    let put = |m: &mut ShapeMeasurement, d1: f64, d2: f64| {
        m.g = [
            g[0] + r[0][0] * d1 + r[0][1] * d2,
            g[1] + r[1][0] * d1 + r[1][1] * d2,
        ];
    };
    for t in MetacalType::ALL {
        let (d1, d2) = t.shear(STEP);
        put(&mut mcal[t as usize], d1, d2);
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

/// Gaussian synthetic set: shape noise `e` shared by the four realisations (ring-paired when
/// `ring`), independent per-realisation noise `sn`, constant response `r`; rows per realisation.
fn gaussian_rows(n: u32, g: f64, r: f64, se: f64, sn: f64, ring: bool, seed: u64) -> Vec<ShapeRow> {
    let mut rng = SfRng::from_seed(seed);
    let mut rows = Vec::new();
    let mut e = [0.0; 2];
    for i in 0..n {
        if !ring || i % 2 == 0 {
            e = [se * rng.normal(), se * rng.normal()];
        } else {
            e = [-e[0], -e[1]];
        }
        for s in 0..4u8 {
            let (g1, g2) = realisation_shear(s, g);
            let gv = [
                r * g1 + e[0] + sn * rng.normal(),
                r * g2 + e[1] + sn * rng.normal(),
            ];
            rows.push(row(3, i, s, ring && i % 2 == 1, gv, [[r, 0.0], [0.0, r]]));
        }
    }
    rows
}

fn acc_of(rows: &[ShapeRow], g: f64) -> BiasAccumulator {
    let mut a = BiasAccumulator::with_step(g, STEP);
    rows.iter().for_each(|r| a.add(r));
    a
}

#[test]
fn known_answer_m_c_and_cross_terms() {
    // Truth: ĝ1 = (1+m1) γ1 + m12 γ2 + c1, ĝ2 = m21 γ1 + (1+m2) γ2 + c2; each object's measured
    // g_i = R_ii,obj · ĝ_i + ε with ±ε in adjacent objects, so Σε = 0 up to rounding.
    let (g, m1, m2, c1, c2, m12, m21) = (0.02, 0.013, -0.007, 3e-4, -2e-4, 0.004, -0.002);
    let mut rng = SfRng::from_seed(11);
    let mut acc = BiasAccumulator::new(g);
    let mut eps = [0.0; 2];
    for i in 0..1000u32 {
        let rr = [
            [0.6 + 0.2 * rng.uniform(), 0.05 * rng.normal()],
            [0.05 * rng.normal(), 0.55 + 0.2 * rng.uniform()],
        ];
        if i % 2 == 0 {
            eps = [0.3 * rng.normal(), 0.3 * rng.normal()];
        } else {
            eps = [-eps[0], -eps[1]];
        }
        for s in 0..4u8 {
            let (y1, y2) = realisation_shear(s, g);
            let gh = [
                (1.0 + m1) * y1 + m12 * y2 + c1,
                m21 * y1 + (1.0 + m2) * y2 + c2,
            ];
            let gv = [rr[0][0] * gh[0] + eps[0], rr[1][1] * gh[1] + eps[1]];
            acc.add(&row(7, i, s, false, gv, rr));
        }
    }
    let e = acc.estimate().expect("estimate");
    let tol = 1e-12;
    assert_eq!(e.n_objects, 1000);
    assert!((e.m1 - m1).abs() < tol, "m1 {}", e.m1);
    assert!((e.m2 - m2).abs() < tol, "m2 {}", e.m2);
    assert!((e.c1 - c1).abs() < tol, "c1 {}", e.c1);
    assert!((e.c2 - c2).abs() < tol, "c2 {}", e.c2);
    assert!((e.m12 - m12).abs() < tol, "m12 {}", e.m12);
    assert!((e.m21 - m21).abs() < tol, "m21 {}", e.m21);
    assert!((e.c12 - c1).abs() < tol, "c12 {}", e.c12);
    assert!((e.c21 - c2).abs() < tol, "c21 {}", e.c21);
    assert!((0.6..0.8).contains(&e.r11) && (0.55..0.75).contains(&e.r22));
    assert_eq!(e.m1_err, 0.0);
}

#[test]
fn responses_are_means_of_finite_differences() {
    // Two objects, R11 = 0.5 and 0.7, R22 = 0.4 and 0.6, R12 = 0.1, R21 = −0.2: means are exact.
    let mut acc = BiasAccumulator::new(0.05);
    for s in 0..4u8 {
        acc.add(&row(1, 0, s, false, [0.1, 0.2], [[0.5, 0.1], [-0.2, 0.4]]));
        acc.add(&row(1, 1, s, false, [-0.1, 0.1], [[0.7, 0.1], [-0.2, 0.6]]));
    }
    let e = acc.estimate().unwrap();
    assert!((e.r11 - 0.6).abs() < 1e-13 && (e.r22 - 0.5).abs() < 1e-13);
    assert!((e.r12 - 0.1).abs() < 1e-13 && (e.r21 + 0.2).abs() < 1e-13);
}

#[test]
fn objects_flagged_or_missing_in_one_realisation_are_dropped_from_all() {
    let rows = gaussian_rows(200, 0.02, 0.7, 0.26, 0.1, false, 5);
    let mut acc = BiasAccumulator::new(0.02);
    let mut reference = BiasAccumulator::new(0.02);
    for r in &rows {
        let mut r = *r;
        if r.object == 7 && r.realisation == 3 {
            continue; // missing in one realisation
        }
        if r.object == 5 && r.realisation == 2 {
            r.mcal[MetacalType::M1 as usize].flags = flags::GAL_FAILURE;
        }
        if r.object == 9 && r.realisation == 0 {
            r.mcal[MetacalType::NoShear as usize].g[0] = f64::NAN; // non-finite counts as flagged
        }
        acc.add(&r);
        if ![5, 7, 9].contains(&r.object) {
            reference.add(&r);
        }
    }
    let a = acc.estimate().unwrap();
    let b = reference.estimate().unwrap();
    assert_eq!((a.n_objects, a.n_flagged, a.n_incomplete), (197, 2, 1));
    assert_eq!(b.n_objects, 197);
    assert_eq!(
        (a.m1, a.m2, a.c1, a.c2, a.r11),
        (b.m1, b.m2, b.c1, b.c2, b.r11)
    );
    assert_eq!(
        acc.bootstrap(20, 1).unwrap().m1_err,
        reference.bootstrap(20, 1).unwrap().m1_err
    );
}

#[test]
fn incremental_in_any_order_equals_batch_and_merge() {
    let rows = gaussian_rows(300, 0.02, 0.7, 0.26, 0.1, true, 6);
    let batch = acc_of(&rows, 0.02);
    let mut shuffled = rows.clone();
    let mut rng = SfRng::from_seed(99);
    for i in (1..shuffled.len()).rev() {
        shuffled.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let inc = acc_of(&shuffled, 0.02);
    assert_eq!(batch.estimate(), inc.estimate());
    assert_eq!(batch.bootstrap(30, 4), inc.bootstrap(30, 4));
    // Merging accumulators of two job subsets (split by realisation parity) gives the same.
    let (a, b): (Vec<ShapeRow>, Vec<ShapeRow>) =
        shuffled.iter().partition(|r| r.realisation % 2 == 0);
    let mut m = acc_of(&a, 0.02);
    m.merge(&acc_of(&b, 0.02)).unwrap();
    assert_eq!(batch.bootstrap(30, 4), m.bootstrap(30, 4));
    assert!(m.merge(&BiasAccumulator::new(0.05)).is_err());
}

#[test]
fn summary_json_tolerates_missing_fields() {
    // An older summary.json without the cross terms still parses (fields default to 0).
    let s: BiasSummary = serde_json::from_str(r#"{"n_objects": 3, "m1": 0.001}"#).unwrap();
    assert_eq!((s.n_objects, s.m1, s.m12), (3, 0.001, 0.0));
}

#[test]
fn empty_or_zero_response_gives_none() {
    assert!(BiasAccumulator::new(0.02).estimate().is_none());
    let mut acc = BiasAccumulator::new(0.02);
    for s in 0..4u8 {
        acc.add(&row(1, 0, s, false, [0.1, 0.1], [[0.0, 0.0], [0.0, 0.0]]));
    }
    assert!(acc.estimate().is_none());
    assert!(acc.bootstrap(10, 1).is_none());
    let mut bad = acc_of(&[], 0.02);
    let mut r = row(1, 0, 0, false, [0.1, 0.1], [[0.5, 0.0], [0.0, 0.5]]);
    r.realisation = 4;
    bad.add(&r);
    assert_eq!(bad.rejected_rows(), 1);
    assert!(bad.is_empty());
}

/// Analytic standard errors of the Gaussian set (constant R, N objects):
/// m: √2·σn/(2gR√N) (shape noise cancels in the paired difference);
/// c: √(σe² + σn²/2)/(R√N); independent resampling of m: √(2(σe²+σn²))/(2gR√N).
#[test]
fn paired_bootstrap_matches_analytic_error() {
    let (n, g, r, se, sn) = (4000u32, 0.02, 0.7, 0.26, 0.1);
    let acc = acc_of(&gaussian_rows(n, g, r, se, sn, false, 21), g);
    let b = acc.bootstrap(DEFAULT_REPLICATES, 2024).unwrap();
    let nf = n as f64;
    let sm = 2f64.sqrt() * sn / (2.0 * g * r * nf.sqrt());
    let sc = (se * se + sn * sn / 2.0).sqrt() / (r * nf.sqrt());
    // 200 replicates: relative error of a std ≈ 1/√398 = 5%; 15% is 3σ.
    for (name, got, want) in [
        ("m1", b.m1_err, sm),
        ("m2", b.m2_err, sm),
        ("m12", b.m12_err, sm),
        ("m21", b.m21_err, sm),
        ("c1", b.c1_err, sc),
        ("c2", b.c2_err, sc),
    ] {
        assert!(
            (got / want - 1.0).abs() < 0.15,
            "{name}: bootstrap {got:.3e} vs analytic {want:.3e}"
        );
    }
    assert_eq!(b.n_replicates, 200);
    let ind = acc
        .bootstrap_with(DEFAULT_REPLICATES, 2024, Resampling::Independent)
        .unwrap();
    let si = (2.0 * (se * se + sn * sn)).sqrt() / (2.0 * g * r * nf.sqrt());
    assert!(
        (ind.m1_err / si - 1.0).abs() < 0.15,
        "independent m1_err {:.3e} vs {si:.3e}",
        ind.m1_err
    );
    assert!(ind.m1_err > 2.0 * b.m1_err);
}

#[test]
fn ring_twins_are_resampled_together() {
    // Twins carry ±e, so shape noise cancels inside a unit: c's error is then pixel noise only,
    // σn/(√2 R √N); resampling the same rows as separate objects brings the shape noise back.
    let (n, g, r, se, sn) = (4000u32, 0.02, 0.7, 0.3, 0.05);
    let rows = gaussian_rows(n, g, r, se, sn, true, 31);
    let paired = acc_of(&rows, g);
    let e = paired.estimate().unwrap();
    assert_eq!((e.n_objects, e.n_units), (4000, 2000));
    let b = paired.bootstrap(DEFAULT_REPLICATES, 7).unwrap();
    let want = sn / (2f64.sqrt() * r * (n as f64).sqrt());
    assert!(
        (b.c1_err / want - 1.0).abs() < 0.15,
        "ring c1_err {:.3e} vs {want:.3e}",
        b.c1_err
    );
    let unpaired: Vec<ShapeRow> = rows
        .iter()
        .map(|r| ShapeRow {
            ring_twin: false,
            ..*r
        })
        .collect();
    let u = acc_of(&unpaired, g)
        .bootstrap(DEFAULT_REPLICATES, 7)
        .unwrap();
    assert!(
        u.c1_err > 3.0 * b.c1_err,
        "unpaired {:.3e} paired {:.3e}",
        u.c1_err,
        b.c1_err
    );
}

#[test]
fn poisson_table_and_weights() {
    let e1 = (-1.0f64).exp();
    assert!(
        (
            poisson1_from_uniform(0.0) as i32,
            poisson1_from_uniform(e1 - 1e-12) as i32
        ) == (0, 0)
    );
    assert_eq!(poisson1_from_uniform(e1 + 1e-12), 1);
    assert_eq!(poisson1_from_uniform(2.0 * e1 + 1e-12), 2);
    assert_eq!(poisson1_from_uniform(0.99), 4); // CDF(3) = 0.98101, CDF(4) = 0.99634
    assert_eq!(poisson1_from_uniform(1.0 - 1e-16), 18);
    // Mean and variance of the hashed weights: 1 and 1 (5σ bounds for 200 000 draws).
    let (mut s1, mut s2) = (0.0, 0.0);
    let n = 200_000u64;
    for i in 0..n {
        let w = super::poisson::tests_weight(12, i / 200, i % 200) as f64;
        s1 += w;
        s2 += w * w;
    }
    let mean = s1 / n as f64;
    let var = s2 / n as f64 - mean * mean;
    assert!((mean - 1.0).abs() < 5.0 / (n as f64).sqrt(), "mean {mean}");
    assert!(
        (var - 1.0).abs() < 5.0 * 1.5 / (n as f64).sqrt(),
        "var {var}"
    );
}

#[test]
fn poisson_bootstrap_agrees_with_exact() {
    let (n, g) = (4000u32, 0.02);
    let rows = gaussian_rows(n, g, 0.7, 0.26, 0.1, false, 41);
    let exact = acc_of(&rows, g).bootstrap(DEFAULT_REPLICATES, 3).unwrap();
    let mut pb = PoissonBootstrap::new(g, DEFAULT_REPLICATES, 3);
    rows.iter().for_each(|r| pb.add_row(r));
    let p = pb.summary().unwrap();
    assert_eq!(p.n_objects, n as u64);
    assert!((p.m1 - exact.m1).abs() < 1e-12 && (p.c2 - exact.c2).abs() < 1e-15);
    for (name, a, b) in [
        ("m1", p.m1_err, exact.m1_err),
        ("m2", p.m2_err, exact.m2_err),
        ("c1", p.c1_err, exact.c1_err),
    ] {
        assert!(
            (a / b - 1.0).abs() < 0.2,
            "{name}: poisson {a:.3e} exact {b:.3e}"
        );
    }
    // Merging per-job accumulators equals one accumulator (up to summation order).
    let mut parts: Vec<PoissonBootstrap> = (0..4)
        .map(|_| PoissonBootstrap::new(g, DEFAULT_REPLICATES, 3))
        .collect();
    rows.iter()
        .for_each(|r| parts[r.realisation as usize].add_row(r));
    let mut merged = parts[0].clone();
    for p in &parts[1..] {
        merged.merge(p).unwrap();
    }
    let q = merged.summary().unwrap();
    assert!((q.m1_err - p.m1_err).abs() < 1e-9 * p.m1_err && (q.m1 - p.m1).abs() < 1e-12);
    assert!(merged.merge(&PoissonBootstrap::new(g, 10, 3)).is_err());
}

#[test]
fn poisson_add_object_applies_the_all_four_rule() {
    let rows = gaussian_rows(100, 0.02, 0.7, 0.26, 0.1, true, 51);
    let mut by_obj = PoissonBootstrap::new(0.02, 50, 9);
    let mut by_row = PoissonBootstrap::new(0.02, 50, 9);
    for chunk in rows.chunks(4) {
        let mut four: [ShapeRow; 4] = chunk.try_into().unwrap();
        four.swap(0, 3);
        if four[0].object == 10 {
            four[2].mcal[0].flags = flags::RANGE_ERROR;
        }
        assert_eq!(by_obj.add_object(&four).unwrap(), four[0].object != 10);
        if four[0].object != 10 {
            four.iter().for_each(|r| by_row.add_row(r));
        }
    }
    let (a, b) = (by_obj.summary().unwrap(), by_row.summary().unwrap());
    assert_eq!(a.n_objects, 99);
    assert!((a.m1 - b.m1).abs() < 1e-12 && (a.m1_err - b.m1_err).abs() < 1e-9 * b.m1_err);
    let mut wrong: [ShapeRow; 4] = rows[0..4].try_into().unwrap();
    wrong[1].object = 55;
    assert!(by_obj.add_object(&wrong).is_err());
}

/// Timing of the exact bootstrap at 10⁶ objects (prints, asserts nothing about speed):
/// `cargo test -p shearfarm --lib stats::tests::timing_bootstrap_1e6 -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing_bootstrap_1e6() {
    use std::time::Instant;
    let g = 0.02;
    let mut acc = BiasAccumulator::new(g);
    let mut pb = PoissonBootstrap::new(g, DEFAULT_REPLICATES, 1);
    let (mut t_add, mut t_pois, mut n_pois) = (0.0, 0.0, 0usize);
    for chunk in 0..100u32 {
        let mut rows = gaussian_rows(10_000, g, 0.7, 0.26, 0.1, false, 61 + chunk as u64);
        rows.iter_mut().for_each(|r| r.object += 10_000 * chunk);
        let t = Instant::now();
        rows.iter().for_each(|r| acc.add(r));
        t_add += t.elapsed().as_secs_f64();
        if chunk < 5 {
            let t = Instant::now();
            rows.iter().for_each(|r| pb.add_row(r));
            t_pois += t.elapsed().as_secs_f64();
            n_pois += rows.len();
        }
    }
    let t = Instant::now();
    let e = acc.estimate().unwrap();
    let t_est = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let b = acc.bootstrap(DEFAULT_REPLICATES, 1).unwrap();
    let t_boot = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let bi = acc
        .bootstrap_with(DEFAULT_REPLICATES, 1, Resampling::Independent)
        .unwrap();
    let t_ind = t.elapsed().as_secs_f64();
    println!(
        "{} objects on {} threads: add {:.3} µs/row, estimate {:.3} s, paired bootstrap(200) {:.2} s \
         (m1 {:.2e} ± {:.2e}), independent {:.2} s (± {:.2e}); Poisson add_row {:.2} µs/row",
        e.n_objects,
        rayon::current_num_threads(),
        t_add * 1e6 / (4.0 * e.n_objects as f64),
        t_est,
        t_boot,
        e.m1,
        b.m1_err,
        t_ind,
        bi.m1_err,
        t_pois * 1e6 / n_pois as f64
    );
}
