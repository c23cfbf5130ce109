//! Issue 13, deliverable 4: why σ(m1) > σ(m2) on `basic-0.02`. Per object, the paired
//! estimator's noise is that of `u_i = g_i(+γ) − g_i(−γ) − 2γ R_ii` (the realisations' noshear
//! difference against the object's own response), so the variances of u1 and u2, split by stamp
//! size and by the object's orientation, show where the asymmetry comes from. `#[ignore]`d
//! (minutes); run with
//!
//! ```text
//! cargo test --release -p shearfarm --test asymmetry -- --ignored --nocapture
//! ```
//! It prints one table per configuration (`ASYM ...` lines) and asserts nothing beyond the
//! runs being usable: it is a diagnostic, its findings are in `docs/science.md`.

use shearfarm::job::{VariantSpec, measure_object, shear_jobs};
use shearfarm::measure::MeasureConfig;
use shearfarm::row::{MetacalType, ShapeRow};
use shearfarm::sim::{self, SimSpec};

/// `(u1, u2, stamp, orientation angle of the intrinsic shape in degrees)` per object kept in
/// all four realisations.
fn residuals(spec: &SimSpec, measure: &MeasureConfig, n: u32, seed: u64) -> Vec<[f64; 4]> {
    let region = sim::regions_near(0.0, -30.0, 1)[0];
    let variant = VariantSpec {
        name: "v".into(),
        sim: spec.clone(),
        measure: measure.clone(),
    };
    let jobs = shear_jobs(seed, &[region], n, &variant);
    let step = measure.step();
    let g = spec.shear;
    let rows: Vec<Vec<ShapeRow>> = jobs
        .iter()
        .map(|j| {
            use rayon::prelude::*;
            (0..n)
                .into_par_iter()
                .map(|i| measure_object(j, 0, i))
                .collect()
        })
        .collect();
    let mut out = Vec::new();
    for i in 0..n as usize {
        let r: Vec<&ShapeRow> = rows.iter().map(|v| &v[i]).collect();
        if r.iter().any(|x| x.flags() != 0) {
            continue;
        }
        let ns = |k: usize| r[k].get(MetacalType::NoShear).g;
        let resp = |k: usize, p: MetacalType, m: MetacalType, c: usize| {
            (r[k].get(p).g[c] - r[k].get(m).g[c]) / (2.0 * step)
        };
        let r11 = 0.5
            * (resp(0, MetacalType::P1, MetacalType::M1, 0)
                + resp(1, MetacalType::P1, MetacalType::M1, 0));
        let r22 = 0.5
            * (resp(2, MetacalType::P2, MetacalType::M2, 1)
                + resp(3, MetacalType::P2, MetacalType::M2, 1));
        let u1 = ns(0)[0] - ns(1)[0] - 2.0 * g * r11;
        let u2 = ns(2)[1] - ns(3)[1] - 2.0 * g * r22;
        let e = r[0].truth.g;
        let angle = 0.5 * e[1].atan2(e[0]).to_degrees();
        out.push([u1, u2, r[0].stamp as f64, angle]);
    }
    out
}

fn sd(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0)).sqrt()
}

fn table(label: &str, res: &[[f64; 4]]) {
    let u1: Vec<f64> = res.iter().map(|r| r[0]).collect();
    let u2: Vec<f64> = res.iter().map(|r| r[1]).collect();
    println!(
        "ASYM {label}: n {} sd(u1) {:.3e} sd(u2) {:.3e} ratio {:.2}",
        res.len(),
        sd(&u1),
        sd(&u2),
        sd(&u1) / sd(&u2)
    );
    let mut stamps: Vec<u64> = res.iter().map(|r| r[2] as u64).collect();
    stamps.sort_unstable();
    stamps.dedup();
    for s in stamps {
        let sel: Vec<&[f64; 4]> = res.iter().filter(|r| r[2] as u64 == s).collect();
        if sel.len() < 10 {
            continue;
        }
        let a: Vec<f64> = sel.iter().map(|r| r[0]).collect();
        let b: Vec<f64> = sel.iter().map(|r| r[1]).collect();
        println!(
            "ASYM {label}:   stamp {s:>3}: n {:>4} sd(u1) {:.3e} sd(u2) {:.3e}",
            sel.len(),
            sd(&a),
            sd(&b)
        );
    }
    // orientation: along a pixel axis (|angle| < 22.5° or > 67.5°) or diagonal
    for (name, axis) in [("axis-aligned", true), ("diagonal", false)] {
        let sel: Vec<&[f64; 4]> = res
            .iter()
            .filter(|r| (r[3].abs() < 22.5 || r[3].abs() > 67.5) == axis)
            .collect();
        let a: Vec<f64> = sel.iter().map(|r| r[0]).collect();
        let b: Vec<f64> = sel.iter().map(|r| r[1]).collect();
        println!(
            "ASYM {label}:   {name:>12}: n {:>4} sd(u1) {:.3e} sd(u2) {:.3e}",
            sel.len(),
            sd(&a),
            sd(&b)
        );
    }
    // the largest |u1| objects
    let mut idx: Vec<usize> = (0..res.len()).collect();
    idx.sort_by(|&a, &b| res[b][0].abs().total_cmp(&res[a][0].abs()));
    for &i in idx.iter().take(5) {
        println!(
            "ASYM {label}:   worst u1 {:+.3e} (u2 {:+.3e}) stamp {} angle {:+.1}",
            res[i][0], res[i][1], res[i][2], res[i][3]
        );
    }
}

#[test]
#[ignore]
fn sigma_m_asymmetry() {
    let n = 400;
    let base = sim::preset("basic-0.02").unwrap();
    let m = MeasureConfig::default();
    let cases: Vec<(&str, SimSpec, MeasureConfig)> = vec![
        ("default", base.clone(), m.clone()),
        (
            "no object Poisson noise",
            SimSpec {
                poisson_object_noise: false,
                ..base.clone()
            },
            m.clone(),
        ),
        (
            "noiseless, fixnoise off",
            SimSpec {
                noise: false,
                ..base.clone()
            },
            {
                let mut x = m.clone();
                x.metacal.fixnoise = false;
                x
            },
        ),
        (
            "stamps 128",
            SimSpec {
                stamp_override: Some(128),
                ..base.clone()
            },
            m.clone(),
        ),
    ];
    for (label, spec, meas) in cases {
        let res = residuals(&spec, &meas, n, 5);
        assert!(res.len() > n as usize / 2, "{label}: too few objects kept");
        table(label, &res);
    }
}
