//! Issue 14: metacal's m on undersampled images against how the PSF image is sampled.
//!
//! Noiseless ring pairs (each galaxy and its 90°-rotated twin, so intrinsic shape cancels) of
//! small Gaussian galaxies on 0.11″ pixels with a round Gaussian PSF of FWHM 0.176″ (1.6 pixels),
//! g = 0.02, metacal without noise symmetrisation, the default fits. Metacal's answer is then
//! m ≈ g² ≈ 4e-4 whatever the galaxy (its second-order response), if the PSF is handled well.
//! The PSF image is given four ways: on the image's pixels with an odd stamp (its centre on a
//! pixel centre) or an even one (centre between pixels), and 3× oversampled (the PSF ⊗ native
//! pixel at the centres of 0.11/3″ pixels, `sim.psf_oversample = 3`) with odd or even stamps.
//!
//! `psf_parity_moves_m_unless_oversampled` (default suite, 24 ring pairs of hlr 0.15″) checks
//! that the native stamps disagree by far more than the requirement and the oversampled ones do
//! not. `psf_sampling_table` (ignored) prints m1, m2 over galaxy sizes:
//!
//! ```text
//! cargo test --release -p shearfarm --test psf_sampling -- --ignored --nocapture
//! ```

use shearfarm::job::{VariantSpec, run_in_process};
use shearfarm::measure::MeasureConfig;
use shearfarm::sim::{self, GalaxyModel, PsfModel, SimSpec};

/// The simulation of one case; `stamp`: a fixed stamp side, or the preset's stamp rule.
fn spec(hlr: f64, oversample: usize, psf_stamp: usize, stamp: Option<usize>) -> SimSpec {
    let mut s = sim::preset("basic-0.02").unwrap();
    s.noise = false;
    s.ring = true;
    s.galaxy = GalaxyModel::Gaussian { hlr };
    // FWHM 0.176″ = 1.6 pixels: hlr = FWHM / 2 for a Gaussian
    s.psf = PsfModel::Gaussian { hlr: 0.088 };
    s.psf_oversample = oversample;
    s.psf_stamp_override = Some(psf_stamp);
    s.stamp_override = stamp;
    s
}

/// The bias summary of `objects` objects of `spec` (metacal without noise symmetrisation).
fn summary(spec: &SimSpec, objects: u32) -> shearfarm::stats::BiasSummary {
    summary_on(spec, objects, shearfarm::metacal::OutputGrid::Default)
}

/// [`summary`] with metacal's output grid `grid`.
fn summary_on(
    spec: &SimSpec,
    objects: u32,
    grid: shearfarm::metacal::OutputGrid,
) -> shearfarm::stats::BiasSummary {
    summary_with(spec, objects, |m| m.metacal.grid = grid)
}

/// [`summary`] with the measurement changed by `set`.
fn summary_with(
    spec: &SimSpec,
    objects: u32,
    set: impl FnOnce(&mut MeasureConfig),
) -> shearfarm::stats::BiasSummary {
    let mut measure = MeasureConfig::default();
    measure.metacal.fixnoise = false;
    set(&mut measure);
    let v = VariantSpec {
        name: "v".into(),
        sim: spec.clone(),
        measure,
    };
    let regions = sim::regions_near(0.0, -30.0, 1);
    run_in_process(&v, 41, &regions, objects).expect("objects kept")
}

fn m(spec: &SimSpec, objects: u32) -> (f64, f64) {
    let s = summary(spec, objects);
    (s.m1, s.m2)
}

/// Objects per case from the environment variable `var`, else `default`.
fn objects_from_env(var: &str, default: u32) -> u32 {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

const CASES: [(&str, usize, usize); 4] = [
    ("native odd 33", 1, 33),
    ("native even 32", 1, 32),
    ("3x oversampled odd 99", 3, 99),
    ("3x oversampled even 98", 3, 98),
];

#[test]
fn psf_parity_moves_m_unless_oversampled() {
    let ms: Vec<(f64, f64)> = CASES
        .iter()
        .map(|&(_, k, n)| m(&spec(0.15, k, n, Some(48)), 48))
        .collect();
    for ((name, _, _), (m1, m2)) in CASES.iter().zip(&ms) {
        println!("PSF-SAMPLING hlr 0.15 {name}: m1 {m1:+.3e} m2 {m2:+.3e}");
    }
    let d_native = (ms[0].0 - ms[1].0).abs().max((ms[0].1 - ms[1].1).abs());
    let d_over = (ms[2].0 - ms[3].0).abs().max((ms[2].1 - ms[3].1).abs());
    assert!(
        d_native > 2e-3,
        "native parity moves m by only {d_native:e}"
    );
    assert!(d_over < 1e-4, "oversampled parity moves m by {d_over:e}");
}

/// The remedy for galaxies of the PSF's size (hlr 0.1″ on 0.11″ pixels, PSF image 3×
/// oversampled, 48 ring pairs): with ngmix's target m1 misses g² by more than 1e-3 (measured
/// −1.9e-3 ± 8.5e-4 here, −3.6e-3 ± 3.8e-4 on 1000 objects), with the target 1.4× wider
/// (`metacal.target_scale`) both components are within 3e-4 (measured +1.1e-4 ± 0.8e-4,
/// −1.7e-4; 1000 objects: +1.3e-4, −1.3e-4).
#[test]
fn a_wider_target_brings_the_smallest_galaxies_to_g_squared() {
    let s = spec(0.1, 3, 99, None);
    let g2 = s.shear * s.shear;
    let at = |scale: f64| summary_with(&s, 48, |m| m.metacal.target_scale = scale);
    let (d, w) = (at(1.0), at(1.4));
    println!(
        "TARGET-SCALE hlr 0.1: m1 - g² {:+.2e} (default), {:+.2e} (1.4); m2 - g² {:+.2e}, {:+.2e}",
        d.m1 - g2,
        w.m1 - g2,
        d.m2 - g2,
        w.m2 - g2
    );
    assert!(
        d.m1 - g2 < -1e-3,
        "default target: m1 - g² = {:e}",
        d.m1 - g2
    );
    assert!(
        (w.m1 - g2).abs() < 3e-4 && (w.m2 - g2).abs() < 3e-4,
        "target 1.4x: m - g² = {:e}, {:e}",
        w.m1 - g2,
        w.m2 - g2
    );
}

/// The PSF's sub-pixel phase (its centre moved by half a pixel in row and column): on the
/// image's pixels it moves m by more than 2e-3 at hlr 0.15″ (the table below: 5.8e-3 in m1),
/// 3× oversampled by less than 3e-4 (table: 1.1e-4 in m1, 1.4e-4 in m2). 24 ring pairs on
/// 48-pixel stamps.
#[test]
fn psf_phase_moves_m_unless_oversampled() {
    let at = |k: usize, n: usize, off: [f64; 2]| {
        let mut s = spec(0.15, k, n, Some(48));
        s.psf_offset = Some(off);
        m(&s, 48)
    };
    let d = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs().max((a.1 - b.1).abs());
    let native = d(at(1, 33, [0.0, 0.0]), at(1, 33, [0.5, 0.5]));
    let over = d(at(3, 99, [0.0, 0.0]), at(3, 99, [0.5, 0.5]));
    println!("PSF-PHASE hlr 0.15: native moves m by {native:.2e}, 3x oversampled by {over:.2e}");
    assert!(native > 2e-3, "native phase moves m by only {native:e}");
    assert!(over < 3e-4, "oversampled phase moves m by {over:e}");
}

#[test]
#[ignore]
fn psf_sampling_table() {
    println!("| hlr (arcsec) | PSF image | m1 | m2 |");
    println!("|---|---|---|---|");
    for hlr in [0.1, 0.15, 0.2, 0.3, 0.5, 1.0] {
        for &(name, k, n) in &CASES {
            let (m1, m2) = m(&spec(hlr, k, n, None), 200);
            println!("| {hlr} | {name} | {m1:+.2e} | {m2:+.2e} |");
        }
    }
}

/// The `realsize-0.02` preset (Roman's weak-lensing sizes: log-normal hlr, median 0.28″, down
/// to 0.1″; basic-0.02's PSF of hlr 0.089″ and its stamp rule), noiseless ring pairs: m1, m2
/// with the native PSF image and 3× oversampled, on the same objects (ring pairs cancel the
/// intrinsic shapes, so the difference is the PSF image's), then 3× oversampled with the
/// target 1.2× and 1.4× wider (`metacal.target_scale`). Figures: `docs/science.md`
/// ("Realistic sizes").
/// `cargo test --release -p shearfarm --test psf_sampling -- --ignored --nocapture realsize`
#[test]
#[ignore]
fn realsize_preset_noiseless_ring_pairs() {
    let objects = objects_from_env("REALSIZE_OBJECTS", 400);
    for k in [1, 3] {
        let mut s = sim::preset("realsize-0.02").unwrap();
        s.noise = false;
        s.ring = true;
        s.psf_oversample = k;
        let r = summary(&s, objects);
        println!(
            "realsize-0.02, PSF image {k}x, {objects} ring objects: m1 = {:+.3e} ± {:.1e}, m2 = {:+.3e} ± {:.1e} (g² = 4e-4), flagged {}",
            r.m1, r.m1_err, r.m2, r.m2_err, r.n_flagged
        );
    }
    // the wider reconvolution targets of `campaigns/exp-target-scale-realsize.toml`
    for scale in [1.2, 1.4] {
        let mut s = sim::preset("realsize-0.02").unwrap();
        s.noise = false;
        s.ring = true;
        let r = summary_with(&s, objects, |m| m.metacal.target_scale = scale);
        println!(
            "realsize-0.02, PSF image 3x, target scale {scale}, {objects} ring objects: m1 = {:+.3e} ± {:.1e}, m2 = {:+.3e} ± {:.1e}",
            r.m1, r.m1_err, r.m2, r.m2_err
        );
    }
}

/// m against the PSF's sub-pixel phase: the PSF drawn about its stamp's centre moved by
/// (row, column) native pixels (`sim.psf_offset`), on the image's pixels (odd 33) or 3×
/// oversampled (odd 99), noiseless ring pairs as above. Figures: `docs/science.md`.
/// `cargo test --release -p shearfarm --test psf_sampling -- --ignored --nocapture phase`
#[test]
#[ignore]
fn psf_phase_table() {
    let objects = objects_from_env("PHASE_OBJECTS", 200);
    println!("| hlr (arcsec) | PSF image | PSF offset (row, col) px | m1 | m2 |");
    println!("|---|---|---|---|---|");
    for hlr in [0.15, 0.3] {
        for &(name, k, n) in &[CASES[0], CASES[2]] {
            for off in [
                [0.0, 0.0],
                [0.25, 0.0],
                [0.5, 0.0],
                [0.25, 0.25],
                [0.5, 0.5],
            ] {
                let mut s = spec(hlr, k, n, None);
                s.psf_offset = Some(off);
                let (m1, m2) = m(&s, objects);
                println!(
                    "| {hlr} | {name} | ({}, {}) | {m1:+.3e} | {m2:+.3e} |",
                    off[0], off[1]
                );
            }
        }
    }
}

/// The output grid's convergence on the presets (issue 14; `metacal.grid`): noiseless ring
/// pairs of `basic-0.02`, `realsize-0.02` and `romanpsf-0.02` on their own stamp rules, m1, m2
/// with the default grid and twice as wide (`wide`); the same objects, so the difference is
/// exact. `GRID_OBJECTS=N` objects per preset (default 200).
///
/// `cargo test --release -p shearfarm --test psf_sampling -- --ignored --nocapture grid`
#[test]
#[ignore]
fn output_grid_convergence_table() {
    use shearfarm::metacal::OutputGrid;
    let objects = objects_from_env("GRID_OBJECTS", 200);
    println!("| preset | grid | m1 | m2 | m1 − m1(wide) | m2 − m2(wide) |");
    println!("|---|---|---|---|---|---|");
    for name in ["basic-0.02", "realsize-0.02", "romanpsf-0.02"] {
        let mut s = sim::preset(name).unwrap();
        s.noise = false;
        s.ring = true;
        let run = |grid: OutputGrid| summary_on(&s, objects, grid);
        let wide = run(OutputGrid::Wide);
        for (label, grid) in [
            ("default", OutputGrid::Default),
            ("galsim", OutputGrid::Galsim),
        ] {
            let r = run(grid);
            println!(
                "| {name} | {label} | {:+.3e} | {:+.3e} | {:+.2e} | {:+.2e} |",
                r.m1,
                r.m2,
                r.m1 - wide.m1,
                r.m2 - wide.m2
            );
        }
        println!(
            "| {name} | wide | {:+.3e} | {:+.3e} | | |",
            wide.m1, wide.m2
        );
    }
}

/// Where the small galaxies' bias comes from: the same galaxies and PSF (FWHM 0.176″), the PSF
/// image 3× oversampled, on the Roman pixels (0.11″) and on pixels 2× and 3× finer. If the
/// bias left at hlr 0.1″ on 0.11″ pixels falls on the finer pixels, it is the galaxy image's
/// own undersampling (aliasing no PSF image can undo), not the PSF's. Noiseless ring pairs as
/// above, `SCALE_OBJECTS=N` per cell (default 200). Figures: `docs/science.md`.
/// `cargo test --release -p shearfarm --test psf_sampling -- --ignored --nocapture pixel_scale`
#[test]
#[ignore]
fn small_galaxy_bias_against_pixel_scale() {
    let objects = objects_from_env("SCALE_OBJECTS", 200);
    println!("| hlr ″ | pixel ″ | m1 − g² | m2 − g² |");
    println!("|---|---|---|---|");
    for hlr in [0.1, 0.15, 0.2] {
        for scale in [0.11, 0.055, 0.11 / 3.0] {
            let mut s = spec(hlr, 3, 99, None);
            s.pixel_scale = scale;
            let (m1, m2) = m(&s, objects);
            let g2 = s.shear * s.shear;
            println!(
                "| {hlr} | {scale:.4} | {:+.2e} | {:+.2e} |",
                m1 - g2,
                m2 - g2
            );
        }
    }
}

/// A remedy for the galaxy image's aliasing: a wider reconvolution target
/// (`metacal.target_scale`, the target's σ over ngmix's 'gauss' rule) weights down the
/// frequencies near the 0.11″ pixels' Nyquist limit where the aliased power sits. Same objects
/// as `small_galaxy_bias_against_pixel_scale` (noiseless ring pairs, PSF FWHM 0.176″, PSF image
/// 3× oversampled, `SCALE_OBJECTS=N` per cell, default 200; 0 skips them), then under
/// `romanpsf-0.02`'s H158 PSF and PSF image (`SCALE_ROMAN_OBJECTS=N`, default 50; 0 skips
/// them); `SCALE_HLR=x` measures that one size only. Also prints each cell's mean response
/// ⟨R11⟩ (noiseless, it moves by less than 0.4 %).
/// `cargo test --release -p shearfarm --test psf_sampling -- --ignored --nocapture target_scale`
#[test]
#[ignore]
fn small_galaxy_bias_against_target_scale() {
    let one: Option<f64> = std::env::var("SCALE_HLR").ok().and_then(|v| v.parse().ok());
    let sizes: Vec<f64> = [0.1, 0.15, 0.2, 0.3]
        .into_iter()
        .filter(|h| one.is_none_or(|x| x == *h))
        .collect();
    let table = |label: &str, objects: u32, spec_of: &dyn Fn(f64) -> SimSpec| {
        if objects == 0 {
            return;
        }
        println!("| hlr ″{label} | target scale | m1 − g² | m2 − g² | σ(m1) | ⟨R11⟩ |");
        println!("|---|---|---|---|---|---|");
        for &hlr in &sizes {
            for scale in [1.0, 1.2, 1.4, 1.6] {
                let s = spec_of(hlr);
                let r = summary_with(&s, objects, |m| m.metacal.target_scale = scale);
                let g2 = s.shear * s.shear;
                println!(
                    "| {hlr} | {scale} | {:+.2e} | {:+.2e} | {:.1e} | {:.4} |",
                    r.m1 - g2,
                    r.m2 - g2,
                    r.m1_err,
                    r.r11
                );
            }
        }
    };
    table("", objects_from_env("SCALE_OBJECTS", 200), &|hlr| {
        spec(hlr, 3, 99, None)
    });
    table(
        " (Roman H158 PSF)",
        objects_from_env("SCALE_ROMAN_OBJECTS", 50),
        &|hlr| {
            let mut s = sim::preset("romanpsf-0.02").unwrap();
            s.noise = false;
            s.ring = true;
            s.galaxy = GalaxyModel::Gaussian { hlr };
            s
        },
    );
}
