//! In-process campaign runner: simulates and measures the four shear realisations of a preset
//! with rayon and prints m, c, their bootstrap errors and the responses.
//!
//! ```text
//! cargo run --release -p shearfarm --example campaign -- --preset basic-0.02 --objects 2000 \
//!     [--noiseless] [--ring] [--threads N] [--stamp N] [--seed S] [--regions N] [--method lm-gauss|admom] [--json]
//! ```
//! `ms_per_object_realisation` is wall time × threads / (objects × 4): the cost of one
//! object-realisation on one thread.

use shearfarm::job::{VariantSpec, measure_jobs, shear_jobs};
use shearfarm::measure::{MeasureConfig, Method};
use shearfarm::sim;
use shearfarm::stats::BiasAccumulator;
use std::time::Instant;

struct Args {
    preset: String,
    objects: u32,
    noiseless: bool,
    ring: bool,
    threads: usize,
    stamp: Option<usize>,
    seed: u64,
    regions: usize,
    method: Method,
    json: bool,
}

const USAGE: &str =
    "usage: campaign [--preset NAME] [--objects N] [--noiseless] [--ring] [--threads N] \
[--stamp N] [--seed S] [--regions N] [--method lm-gauss|admom] [--json]
  --preset     one of basic-0.02, basic-0.05, basic-0.1, doublesky-0.02 (default basic-0.02)
  --objects    objects per realisation, split over --regions regions (default 2000)
  --noiseless  no pixel noise (and no noise symmetrisation)
  --ring       ring twins: object 2k+1 is object 2k rotated by 90 degrees
  --threads    rayon threads (default: all available)
  --stamp      force one stamp side in pixels (default: the preset's 99.5%-flux rule)
  --seed       campaign seed (default 1)
  --regions    HEALPix nside-512 regions the objects are spread over (default 1)
  --method     shape method (default lm-gauss)
  --json       print one JSON object instead of a table";

fn parse() -> Result<Args, String> {
    let mut a = Args {
        preset: "basic-0.02".into(),
        objects: 2000,
        noiseless: false,
        ring: false,
        threads: std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        stamp: None,
        seed: 1,
        regions: 1,
        method: Method::LmGauss,
        json: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || {
            it.next()
                .ok_or_else(|| format!("{flag} needs a value\n{USAGE}"))
        };
        match flag.as_str() {
            "--preset" => a.preset = val()?,
            "--objects" => a.objects = val()?.parse().map_err(|e| format!("--objects: {e}"))?,
            "--noiseless" => a.noiseless = true,
            "--ring" => a.ring = true,
            "--threads" => a.threads = val()?.parse().map_err(|e| format!("--threads: {e}"))?,
            "--stamp" => a.stamp = Some(val()?.parse().map_err(|e| format!("--stamp: {e}"))?),
            "--seed" => a.seed = val()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--regions" => a.regions = val()?.parse().map_err(|e| format!("--regions: {e}"))?,
            "--method" => {
                a.method = match val()?.as_str() {
                    "lm-gauss" => Method::LmGauss,
                    "admom" => Method::Admom,
                    m => return Err(format!("--method: unknown method {m:?}")),
                }
            }
            "--json" => a.json = true,
            "-h" | "--help" => return Err(USAGE.into()),
            f => return Err(format!("unknown flag {f}\n{USAGE}")),
        }
    }
    Ok(a)
}

fn main() {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    let Some(mut spec) = sim::preset(&args.preset) else {
        eprintln!(
            "unknown preset {:?}; known: {}",
            args.preset,
            sim::PRESETS.join(", ")
        );
        std::process::exit(2);
    };
    let mut measure = MeasureConfig {
        method: args.method,
        ..MeasureConfig::default()
    };
    if args.noiseless {
        spec.noise = false;
        measure.metacal.fixnoise = false;
    }
    spec.ring = args.ring;
    spec.stamp_override = args.stamp;
    if let Err(e) = spec.validate().and_then(|_| measure.validate()) {
        eprintln!("{e}");
        std::process::exit(2);
    }
    let regions = sim::regions_near(0.0, -30.0, args.regions.max(1));
    let per_region = args.objects.div_ceil(regions.len() as u32);
    let variant = VariantSpec {
        name: args.preset.clone(),
        sim: spec.clone(),
        measure,
    };
    let jobs = shear_jobs(args.seed, &regions, per_region, &variant);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build()
        .expect("thread pool");
    let t0 = Instant::now();
    let rows = pool.install(|| measure_jobs(&jobs));
    let wall = t0.elapsed().as_secs_f64();
    let n_or = rows.len() as f64;
    let mut acc = BiasAccumulator::with_step(spec.shear, variant.measure.step());
    let mut flagged = 0usize;
    for r in &rows {
        if r.flags() != 0 {
            flagged += 1;
        }
        acc.add(r);
    }
    let Some(s) = acc.bootstrap(200, args.seed) else {
        eprintln!("no object was measured in all four realisations ({flagged} flagged rows)");
        std::process::exit(1);
    };
    let ms = wall * 1e3 * args.threads as f64 / n_or;
    let out = serde_json::json!({
        "preset": args.preset, "noiseless": args.noiseless, "ring": args.ring,
        "objects": per_region as usize * regions.len(), "n_objects": s.n_objects,
        "flagged_rows": flagged,
        "m1": s.m1, "m1_err": s.m1_err, "m2": s.m2, "m2_err": s.m2_err,
        "c1": s.c1, "c1_err": s.c1_err, "c2": s.c2, "c2_err": s.c2_err,
        "R11": s.r11, "R22": s.r22, "threads": args.threads, "wall_s": wall,
        "ms_per_object_realisation": ms,
    });
    if args.json {
        println!("{out}");
    } else {
        println!(
            "preset {}  objects {}  kept {}  flagged rows {}",
            args.preset, out["objects"], s.n_objects, flagged
        );
        println!(
            "m1 = {:+.5} ± {:.5}   m2 = {:+.5} ± {:.5}",
            s.m1, s.m1_err, s.m2, s.m2_err
        );
        println!(
            "c1 = {:+.6} ± {:.6}   c2 = {:+.6} ± {:.6}",
            s.c1, s.c1_err, s.c2, s.c2_err
        );
        println!("R11 = {:.5}   R22 = {:.5}", s.r11, s.r22);
        println!(
            "wall {wall:.2} s on {} threads: {ms:.3} ms per object-realisation per thread",
            args.threads
        );
    }
}
