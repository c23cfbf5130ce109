//! Benchmark: the cost of the realistic HLIS simulation (`roman-hlis`), per object and per
//! region, against the paper's runtimes.
//!
//! ```text
//! cargo bench -p shearfarm --bench hlis [-- --objects 12]
//! cargo bench -p shearfarm --bench hlis -- --variants [--objects 12] [--json "$PWD/costs.json"]
//! cargo bench -p shearfarm --bench hlis -- --variants --grid wide   # metacal.grid (default|galsim|wide)
//! ```
//! `--variants` times the paper's eight measurements (Table 5) on the same rendered objects
//! and prints its Table 6 beside ours (see `variants`).
//! On one thread, measured with thread-CPU time (other processes on the machine do not count),
//! for the first `--objects` galaxies of one region in realisation 0 (after one warm-up object
//! that builds the PSF optics of the region's SCAs):
//! * `render`: every epoch of every band of one object (galaxy ⊗ PSF by FFT, detector chain,
//!   the epoch's PSF image), `hlis::sim::render_hlis_object`;
//! * `object`: render + multi-band multi-epoch metacal + fits (`job::measure_object`);
//! * the same per epoch, and extrapolated to a region of 1,900 objects in the four shear
//!   realisations (CPU hours), beside the paper's 3.7–5.0 CPU hours per region (eight
//!   variants, Table 6); and the stamps of one SCA image's objects (about 2,260) rendered once,
//!   beside the paper's 1.8 CPU hours per SCA image (Sec. 3).

use shearfarm::hlis::sim::render_hlis_object;
use shearfarm::job::{JobSpec, VariantSpec, measure_object};
use std::time::Instant;

fn thread_cpu_ms() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .map_or(f64::NAN, |ns| ns as f64 * 1e-6)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: u32 = args
        .iter()
        .position(|a| a == "--objects")
        .and_then(|i| args.get(i + 1)?.parse().ok())
        .unwrap_or(12);
    // `--grid default|galsim|wide`: metacal's output grid (`metacal.grid`).
    let grid: shearfarm::metacal::OutputGrid = args
        .iter()
        .position(|a| a == "--grid")
        .and_then(|i| args.get(i + 1))
        .map(|g| serde_json::from_value(serde_json::json!(g)).expect("--grid default|galsim|wide"))
        .unwrap_or_default();
    if args.iter().any(|a| a == "--variants") {
        let json = args
            .iter()
            .position(|a| a == "--json")
            .and_then(|i| args.get(i + 1))
            .map(String::as_str);
        return variants(n, json, grid);
    }
    let sim = shearfarm::sim::preset("roman-hlis").expect("preset");
    let h = sim.hlis.clone().expect("hlis");
    let region = shearfarm::sim::regions::pixel_of(53.0, -28.0);
    let seed = 2029;
    let spec = JobSpec {
        campaign_seed: seed,
        region,
        realisation: 0,
        n_objects: n + 1,
        variants: vec![VariantSpec {
            name: "roman-hlis".into(),
            sim: sim.clone(),
            measure: {
                let mut m = shearfarm::measure::MeasureConfig::default();
                m.metacal.grid = grid;
                m
            },
        }],
        meds: None,
    };
    let t0 = Instant::now();
    let _ = measure_object(&spec, 0, 0);
    println!(
        "warm-up (optics builds of the region's SCAs + object 0): {:.1} s wall",
        t0.elapsed().as_secs_f64()
    );
    let (mut render, mut object, mut epochs, mut kept) = (0.0, 0.0, 0usize, 0u32);
    for i in 1..=n {
        let c0 = thread_cpu_ms();
        let r = render_hlis_object(&sim, &h, seed, region, 0, i, n + 1);
        let c1 = thread_cpu_ms();
        let row = measure_object(&spec, 0, i);
        let c2 = thread_cpu_ms();
        render += c1 - c0;
        object += c2 - c1;
        if let Ok(Ok(o)) = r {
            epochs += o.obs.iter().count();
        }
        if row.mcal[0].flags == 0 {
            kept += 1;
        }
    }
    let per_obj = object / n as f64;
    let region_h = per_obj * 1900.0 * 4.0 / 3.6e6;
    println!(
        "{n} objects, {epochs} epochs ({:.1} per object over 3 bands), {kept} unflagged",
        epochs as f64 / n as f64
    );
    println!(
        "render {:.0} ms/object ({:.1} ms/epoch); object (render + metacal + fits) {:.0} ms/object",
        render / n as f64,
        render / epochs.max(1) as f64,
        per_obj
    );
    // One SCA image covers (4088 × 0.11″)² = 0.0156 deg², i.e. about 2,260 objects at the
    // paper's 1,900 per nside-512 pixel: our stamps of that many objects, once each.
    let per_sca =
        (4088.0 * 0.11 / 3600.0f64).powi(2) / shearfarm::sim::regions::PIXEL_AREA_DEG2 * 1900.0;
    let sca_h = render / epochs.max(1) as f64 * per_sca / 3.6e6;
    println!(
        "rendering the stamps of one SCA image ({per_sca:.0} objects): {sca_h:.3} CPU h; paper: 1.8 CPU h per SCA image, i.e. {:.0} x ours",
        1.8 / sca_h
    );
    println!(
        "region of 1900 objects x 4 realisations: {region_h:.2} CPU h (one variant); paper: 3.7-5.0 CPU h for eight variants, i.e. {:.2}-{:.2} x ours",
        3.7 / region_h,
        5.0 / region_h
    );
}

/// The paper's eight measurements (Table 5) and its Table 6 runtime of each kind, CPU hours
/// per region of about 1,900 objects (one shear set).
fn eight_inputs() -> Vec<(&'static str, shearfarm::input::InputSpec, f64)> {
    use shearfarm::render::Band;
    let input = |bands: &[Band], coadd: bool| shearfarm::input::InputSpec {
        bands: bands.to_vec(),
        min_good_fraction: 0.8,
        coadd: coadd.then(shearfarm::coadd::CoaddSpec::default),
        flux_weighted_bands: false,
    };
    let all = [Band::J129, Band::H158, Band::F184];
    vec![
        (
            "single-band multi-epoch (J129)",
            input(&[Band::J129], false),
            3.7,
        ),
        (
            "single-band multi-epoch (H158)",
            input(&[Band::H158], false),
            3.7,
        ),
        (
            "single-band multi-epoch (F184)",
            input(&[Band::F184], false),
            3.7,
        ),
        ("single-band coadd (J129)", input(&[Band::J129], true), 2.9),
        ("single-band coadd (H158)", input(&[Band::H158], true), 2.9),
        ("single-band coadd (F184)", input(&[Band::F184], true), 2.9),
        ("multi-band multi-epoch", input(&all, false), 4.8),
        ("multi-band coadd", input(&all, true), 5.0),
    ]
}

/// `--variants`: the cost of each of the eight measurements on the same rendered objects
/// (thread CPU), the coadding part of the coadd ones, and the ratio to the paper's Table 6.
/// With `--json FILE` the per-object costs are written for `shearfarm-coordinator report
/// --costs FILE` (Table 6).
fn variants(n: u32, json: Option<&str>, grid: shearfarm::metacal::OutputGrid) {
    use shearfarm::measure::{MeasureConfig, fit_stage, metacal_stage};
    let sim = shearfarm::sim::preset("roman-hlis").expect("preset");
    let h = sim.hlis.clone().expect("hlis");
    let region = shearfarm::sim::regions::pixel_of(53.0, -28.0);
    let seed = 2029;
    let inputs = eight_inputs();
    // Warm-up: the optics of the region's SCAs.
    let _ = render_hlis_object(&sim, &h, seed, region, 0, 0, n + 1);
    let mut render = 0.0;
    let mut cost = vec![0.0; inputs.len()];
    let mut coadding = vec![0.0; inputs.len()];
    let mut measured = 0u32;
    for i in 1..=n {
        let c0 = thread_cpu_ms();
        let Ok(Ok(o)) = render_hlis_object(&sim, &h, seed, region, 0, i, n + 1) else {
            continue;
        };
        render += thread_cpu_ms() - c0;
        measured += 1;
        for (k, (_, input, _)) in inputs.iter().enumerate() {
            let mut cfg = MeasureConfig {
                input: input.clone(),
                ..MeasureConfig::default()
            };
            cfg.metacal.grid = grid;
            let mut rng = shearfarm::job_meds::metacal_rng(seed, region, i, 0);
            let c1 = thread_cpu_ms();
            let sel = cfg.input.select(&o.obs, Some(&o.bands));
            let c2 = thread_cpu_ms();
            if let Ok(obs) = sel {
                let stage = metacal_stage(&obs, &cfg.metacal, &mut rng);
                std::hint::black_box(fit_stage(&stage, &cfg, &mut rng));
            }
            cost[k] += thread_cpu_ms() - c1;
            coadding[k] += c2 - c1;
        }
    }
    let m = measured.max(1) as f64;
    println!(
        "{measured} objects rendered once: render {:.0} ms/object (shared by the eight)",
        render / m
    );
    println!(
        "| measurement | CPU s/object (measure) | of which coadding | + render | paper s/object (Table 6) | paper / ours |"
    );
    println!("|---|---|---|---|---|---|");
    let mut out = Vec::new();
    for (k, (name, _, paper_h)) in inputs.iter().enumerate() {
        let ours = cost[k] / m / 1e3;
        let with_render = ours + render / m / 1e3;
        let paper = paper_h * 3600.0 / 1900.0;
        println!(
            "| {name} | {ours:.3} | {:.3} | {with_render:.3} | {paper:.2} | {:.0} |",
            coadding[k] / m / 1e3,
            paper / with_render
        );
        out.push(format!(
            "{{\"variant\": \"{name}\", \"cpu_s_per_object\": {with_render:.6}, \"measure_s_per_object\": {ours:.6}, \"coadd_s_per_object\": {:.6}}}",
            coadding[k] / m / 1e3
        ));
    }
    let all: f64 = cost.iter().sum::<f64>() / m / 1e3 + render / m / 1e3;
    println!("all eight in one pass (one render): {all:.3} CPU s/object");
    if let Some(path) = json {
        let text = format!(
            "{{\"source\": \"cargo bench -p shearfarm --bench hlis -- --variants --objects {n}\", \"objects\": {measured}, \"render_s_per_object\": {:.6}, \"variants\": [\n  {}\n]}}\n",
            render / m / 1e3,
            out.join(",\n  ")
        );
        // cargo runs benches in the package directory (shared/): a relative path lands there.
        std::fs::write(path, text).unwrap_or_else(|e| {
            let cwd = std::env::current_dir().map(|d| d.display().to_string());
            panic!(
                "{path}: {e} (relative paths are taken from {}, where cargo runs the bench; \
                 give an absolute path, e.g. --json \"$PWD/costs.json\")",
                cwd.unwrap_or_default()
            )
        });
        let shown = std::path::Path::new(path);
        let shown = std::fs::canonicalize(shown).unwrap_or_else(|_| shown.to_path_buf());
        println!("wrote {}", shown.display());
    }
}
