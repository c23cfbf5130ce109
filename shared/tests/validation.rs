//! Statistical validation of the whole science core (issue 2 acceptance). These runs take
//! minutes, so they are `#[ignore]`d; run them with
//!
//! ```text
//! cargo test --release -p shearfarm --test validation -- --ignored --nocapture --test-threads 1
//! ```
//! (one at a time: each uses every core through rayon). Each prints the figures it checks.

use shearfarm::job::{VariantSpec, run_in_process};
use shearfarm::measure::MeasureConfig;
use shearfarm::sim::{self, SimSpec};
use shearfarm::stats::BiasSummary;

/// Runs `objects` objects (in one region) through the four realisations and returns the
/// paired-bootstrap summary (200 replicates).
fn run(spec: &SimSpec, measure: &MeasureConfig, objects: u32, seed: u64) -> BiasSummary {
    let region = sim::regions_near(0.0, -30.0, 1)[0];
    let variant = VariantSpec {
        name: "v".into(),
        sim: spec.clone(),
        measure: measure.clone(),
    };
    run_in_process(&variant, seed, &[region], objects).expect("objects kept")
}

fn noiseless(preset: &str, stamp: Option<usize>) -> (SimSpec, MeasureConfig) {
    let mut spec = sim::preset(preset).unwrap();
    spec.noise = false;
    spec.ring = true;
    spec.stamp_override = stamp;
    let mut m = MeasureConfig::default();
    m.metacal.fixnoise = false;
    (spec, m)
}

/// Issue 2: with `--noiseless --ring`, m ≈ g². GalSim + ngmix on the same setup (128×128
/// stamps, 40 ring-paired objects) give m1, m2 = 0.038 %, 0.042 % at g = 0.02; 0.245 %, 0.255 %
/// at 0.05; 0.991 %, 1.021 % at 0.1. Required: (0.040 ± 0.006) %, (0.25 ± 0.02) %,
/// (1.00 ± 0.06) % for both components. We use 400 ring objects so that the sample variance
/// of the intrinsic shapes (which moves m1 and m2 apart at 40 objects) stays inside the band.
#[test]
#[ignore]
fn nonlinear_response_is_g_squared() {
    for (preset, want, tol) in [
        ("basic-0.02", 0.040e-2, 0.006e-2),
        ("basic-0.05", 0.25e-2, 0.02e-2),
        ("basic-0.1", 1.00e-2, 0.06e-2),
    ] {
        let (spec, m) = noiseless(preset, Some(128));
        let s = run(&spec, &m, 400, 11);
        println!(
            "{preset}: m1 = {:.4}% ± {:.4}%, m2 = {:.4}% ± {:.4}% (want {:.3}% ± {:.3}%), R11 {:.5} R22 {:.5}",
            s.m1 * 100.0,
            s.m1_err * 100.0,
            s.m2 * 100.0,
            s.m2_err * 100.0,
            want * 100.0,
            tol * 100.0,
            s.r11,
            s.r22
        );
        assert!(
            (s.m1 - want).abs() < tol && (s.m2 - want).abs() < tol,
            "{preset}: {s:?}"
        );
    }
}

/// Issue 2: 64×64 stamps truncate galaxies stretched along a pixel axis and bias m1 (ngmix:
/// −0.16 % at g = 0.02, m2 clean). The paper's rule (a multiple of 32 holding 99.5 % of the
/// sheared object's flux) removes most of it but leaves Δm1 ≈ −5e-4; our default 99.99 % rule
/// reproduces the 128×128 result of the same objects to 1e-4.
#[test]
#[ignore]
fn stamp_truncation_and_the_stamp_rule() {
    let show = |name: &str, s: &BiasSummary| {
        println!(
            "{name:>12}: m1 = {:.4}% ± {:.4}%, m2 = {:.4}% ± {:.4}%",
            s.m1 * 100.0,
            s.m1_err * 100.0,
            s.m2 * 100.0,
            s.m2_err * 100.0
        )
    };
    let (spec64, m) = noiseless("basic-0.02", Some(64));
    let s64 = run(&spec64, &m, 400, 12);
    show("64x64", &s64);
    let (mut paper, m) = noiseless("basic-0.02", None);
    paper.stamp_flux_fraction = 0.995;
    let spaper = run(&paper, &m, 400, 12);
    show("99.5% rule", &spaper);
    let (strict, m) = noiseless("basic-0.02", None);
    let sstrict = run(&strict, &m, 400, 12);
    show("99.99% rule", &sstrict);
    // Truncation: m1 clearly below the g² value and below m2.
    assert!(
        s64.m1 < 0.04e-2 - 0.1e-2 && s64.m1 < s64.m2 - 0.1e-2,
        "64x64: {s64:?}"
    );
    // The default rule reproduces the untruncated (128×128) result on the same objects to
    // 1e-4 in m, a third of the Roman requirement (3.2e-4); the 128×128 result is at g².
    let (s128_spec, m) = noiseless("basic-0.02", Some(128));
    let s128 = run(&s128_spec, &m, 400, 12);
    show("128x128", &s128);
    // The paper's rule removes most of the 64×64 bias but not all: paired against 128×128 on
    // the same noiseless objects it leaves Δm1 = −4.8e-4 (measured with tight fits; the old
    // bound, |m1 − g²| < 1e-3, could not see it). Required: −8e-4 < Δm1 < −2e-4.
    let d_paper = spaper.m1 - s128.m1;
    assert!(
        d_paper < -2e-4 && d_paper > -8e-4,
        "99.5%: Δm1 = {d_paper:e} ({spaper:?})"
    );
    assert!(
        (s128.m1 - 0.04e-2).abs() < 0.006e-2 && (s128.m2 - 0.04e-2).abs() < 0.006e-2,
        "128x128: {s128:?}"
    );
    assert!(
        (sstrict.m1 - s128.m1).abs() < 1e-4 && (sstrict.m2 - s128.m2).abs() < 1e-4,
        "99.99%: {sstrict:?}"
    );
}

/// Issue 2: with the paper's noise, m1 and m2 are consistent with zero within 3σ on at least
/// 20,000 objects, with and without ring twins; prints both σ_m.
#[test]
#[ignore]
fn basic_with_noise_is_unbiased() {
    for ring in [false, true] {
        let mut spec = sim::preset("basic-0.02").unwrap();
        spec.ring = ring;
        let s = run(&spec, &MeasureConfig::default(), 20_000, 21);
        println!(
            "basic-0.02 ring={ring}: n={} m1 = {:.5} ± {:.5}, m2 = {:.5} ± {:.5}, c1 = {:.2e} ± {:.2e}, c2 = {:.2e} ± {:.2e}, R11 {:.4} R22 {:.4}",
            s.n_objects,
            s.m1,
            s.m1_err,
            s.m2,
            s.m2_err,
            s.c1,
            s.c1_err,
            s.c2,
            s.c2_err,
            s.r11,
            s.r22
        );
        assert!(
            s.m1.abs() < 3.0 * s.m1_err && s.m2.abs() < 3.0 * s.m2_err,
            "{s:?}"
        );
    }
}

/// Issue 2: the error bars are honest: over independent seeds of a small run, the scatter of m
/// agrees with the bootstrap σ_m within 30 %.
///
/// The issue asks for 10 seeds, but the sample sd of 10 values itself scatters by ~24 %, so a
/// 30 % bound on it fails about one time in five for perfectly honest errors (it did, on the
/// session-4 noise streams: 1.60 for m1). The check therefore uses 40 seeds of 600 objects
/// (the ratio then scatters by ~11 % and the bound is ~2.7σ) and prints the ratio of the
/// first 10 seeds as well, for the issue's literal figure.
#[test]
#[ignore]
fn bootstrap_errors_are_honest() {
    honest_errors(false);
}

/// The same with ring twins, for m and c: with rings the intrinsic shapes cancel in pairs, so
/// σ_c is small and set by pixel noise alone (c2 came out at 2σ and 2.6σ in the 20,000-object
/// runs of two sessions; this checks whether σ_c is honest there).
#[test]
#[ignore]
fn bootstrap_errors_are_honest_with_rings() {
    honest_errors(true);
}

/// Scatter over 40 seeds of 600 objects against the mean bootstrap σ, for m1, m2, c1, c2;
/// each ratio within 30 % of 1.
fn honest_errors(ring: bool) {
    let mut spec = sim::preset("basic-0.02").unwrap();
    spec.ring = ring;
    let nseed = 40;
    let runs: Vec<BiasSummary> = (0..nseed)
        .map(|s| run(&spec, &MeasureConfig::default(), 600, 100 + s))
        .collect();
    type Pick = fn(&BiasSummary) -> (f64, f64);
    let pick: [(&str, Pick); 4] = [
        ("m1", |s| (s.m1, s.m1_err)),
        ("m2", |s| (s.m2, s.m2_err)),
        ("c1", |s| (s.c1, s.c1_err)),
        ("c2", |s| (s.c2, s.c2_err)),
    ];
    // sample sd of the values and mean bootstrap σ over a set of runs
    let ratio = |v: &[(f64, f64)]| {
        let n = v.len() as f64;
        let mean = v.iter().map(|x| x.0).sum::<f64>() / n;
        let sd = (v.iter().map(|x| (x.0 - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let boot = v.iter().map(|x| x.1).sum::<f64>() / n;
        (sd, boot, sd / boot)
    };
    let mut bad = Vec::new();
    for (name, f) in pick {
        let v: Vec<(f64, f64)> = runs.iter().map(f).collect();
        let (sd, boot, r) = ratio(&v);
        let (_, _, r10) = ratio(&v[..10]);
        println!(
            "ring={ring} {name}: scatter over {nseed} seeds {sd:.5}, mean bootstrap sigma {boot:.5}, ratio {r:.3} (first 10 seeds: {r10:.3})"
        );
        if (r - 1.0).abs() >= 0.3 {
            bad.push(format!("{name}: ratio {r:.3}"));
        }
    }
    assert!(bad.is_empty(), "ring={ring}: {bad:?}");
}
