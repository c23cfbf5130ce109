//! Benchmark: one object-realisation of `basic-0.02` on one thread, with the breakdown
//! render / metacal / fits.
//!
//! ```text
//! cargo bench -p shearfarm --bench object [-- --stamp 64|128|mix --iters 300]
//! cargo bench -p shearfarm --bench object -- --threads 2 [--stamp mix --iters 400]
//! ```
//! `--stamp mix` draws the stamps the preset's own rule gives (what a `basic-0.02` campaign
//! measures: 48–128 pixels) instead of one fixed side, and prints their distribution.
//! `--preset NAME` times another preset's objects (`realsize-0.02`, `romanpsf-0.02`, …) and
//! `--psf-oversample K` draws their PSF images `K` times oversampled (`sim.psf_oversample`),
//! `--psf-stamp N` on `N × N` PSF-image pixels (`sim.psf_stamp_override`).
//! `--convergence RULE` sets `measure.convergence` (default `tight`).
//! `--threads N` instead measures the throughput of whole objects on 1..=N threads (objects per
//! wall second, and the speed-up over one thread).
//! Prints the median and mean time per call of: rendering the stamp and PSF (`render`),
//! metacal with noise symmetrisation (`metacal`, five types), the PSF + galaxy fits of the five
//! types (`fits` = full measurement − metacal), and the full object (`total` = render + measure).
//!
//! `-- --warm-start-ab [objects]` instead measures the noiseless ring m ≈ g² case of the
//! validation suite (basic-0.02, 128×128 stamps, no fixnoise, seed 11; default 400 objects × 4
//! realisations) twice on the same objects, with the sheared fits started at the noshear
//! solution (`warm_start`; the default is off) and from their own randomised guesses (ngmix), and
//! prints m1, m2 of both and their difference.
//!
//! `-- --dump-objects FILE.json [--dump-n N]` (default N = 20) also writes, for the first N
//! objects it times, what a GalSim + ngmix script needs to render exactly those objects
//! (`scripts/bench_galsim_ngmix.py --objects FILE.json`): hlr and σ (arcsec), intrinsic g and
//! the applied shear, flux (e⁻), sub-pixel offset (row, col, pixels), stamp side, sky noise σ
//! per pixel (e⁻), pixel scale, PSF hlr and PSF stamp side (for a non-Gaussian PSF such as
//! `romanpsf-0.02`'s, its image as the sim draws it, in `FILE.json.psf.f64`); plus our own
//! metacal measurement of each object rendered *noiseless* (fixnoise off: g, T and PSF T of the
//! five types, R11, R22) and of the first object made round (intrinsic g = 0), so a script can
//! compare its g and R with ours.

use serde_json::json;
use shearfarm::job::render_object;
use shearfarm::measure::{MeasureConfig, measure_object};
use shearfarm::metacal::metacal;
use shearfarm::{MultiBandObsList, Purpose, SfRng, sim};
use std::hint::black_box;
use std::time::Instant;

/// Throughput of whole objects (render + measure) on 1..=`max_threads` threads, each thread
/// taking every k-th object: objects per wall second and the speed-up over one thread.
fn scaling(spec: &sim::SimSpec, cfg: &MeasureConfig, seed: u64, iters: u32, max_threads: usize) {
    let run = |threads: usize| -> f64 {
        let t0 = Instant::now();
        std::thread::scope(|sc| {
            for t in 0..threads {
                sc.spawn(move || {
                    let one = |i: u32| {
                        let (obs, _) = render_object(spec, seed, 1000, 0, i).unwrap();
                        let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
                        black_box(measure_object(
                            &MultiBandObsList::single(obs),
                            cfg,
                            &mut rng,
                        ));
                    };
                    // per-thread warm-up (FFT plans, reconvolver cache, buffers)
                    one(0);
                    for i in (1 + t as u32..=iters).step_by(threads) {
                        one(i);
                    }
                });
            }
        });
        iters as f64 / t0.elapsed().as_secs_f64()
    };
    println!(
        "basic-0.02 throughput, render + measure, {iters} objects, {} cores on this machine",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!("{:<8} {:>14} {:>10}", "threads", "objects/s", "speed-up");
    let one = run(1);
    println!("{:<8} {:>14.1} {:>10.2}", 1, one, 1.0);
    for t in 2..=max_threads {
        let r = run(t);
        println!("{:<8} {:>14.1} {:>10.2}", t, r, r / one);
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Nanoseconds this thread has spent on a CPU (Linux `/proc/thread-self/schedstat`), so the
/// figures do not count time the shared machine gave to other processes. `None` elsewhere.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// (median wall ms, mean wall ms, mean thread-CPU ms) per call.
fn time<F: FnMut(u32)>(iters: u32, mut f: F) -> (f64, f64, f64) {
    let mut t = Vec::with_capacity(iters as usize);
    let c0 = thread_cpu_ns();
    for i in 0..iters {
        let t0 = Instant::now();
        f(i);
        t.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = match (c0, thread_cpu_ns()) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-6 / iters as f64,
        _ => f64::NAN,
    };
    let mean = t.iter().sum::<f64>() / t.len() as f64;
    (median(t), mean, cpu)
}

/// m1, m2 of the noiseless ring case (as `tests/validation.rs::nonlinear_response_is_g_squared`).
fn ring_bias(objects: u32, warm_start: bool) -> (f64, f64) {
    use shearfarm::job::{VariantSpec, run_in_process};
    let mut spec = sim::preset("basic-0.02").expect("preset");
    spec.noise = false;
    spec.ring = true;
    spec.stamp_override = Some(128);
    let mut measure = MeasureConfig::default();
    measure.metacal.fixnoise = false;
    measure.warm_start = warm_start;
    let seed = 11;
    let region = sim::regions_near(0.0, -30.0, 1)[0];
    let variant = VariantSpec {
        name: "v".into(),
        sim: spec.clone(),
        measure: measure.clone(),
    };
    let s = run_in_process(&variant, seed, &[region], objects).expect("objects kept");
    (s.m1, s.m2)
}

/// Our noiseless measurement of object `i` (fixnoise off): g of the five types, R11, R22, flags.
fn noiseless_measurement(
    spec: &sim::SimSpec,
    cfg: &MeasureConfig,
    seed: u64,
    i: u32,
) -> serde_json::Value {
    let mut spec = spec.clone();
    spec.noise = false;
    let mut cfg = cfg.clone();
    cfg.metacal.fixnoise = false;
    let (obs, _) = render_object(&spec, seed, 1000, 0, i).expect("render");
    let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
    let m = measure_object(&MultiBandObsList::single(obs), &cfg, &mut rng);
    let step = cfg.step();
    json!({
        "g": m.iter().map(|x| x.g).collect::<Vec<_>>(),
        "flags": m.iter().map(|x| x.flags).collect::<Vec<_>>(),
        "psf_t": m.iter().map(|x| x.psf_t).collect::<Vec<_>>(),
        "t": m.iter().map(|x| x.t).collect::<Vec<_>>(),
        "R11": (m[1].g[0] - m[2].g[0]) / (2.0 * step),
        "R22": (m[3].g[1] - m[4].g[1]) / (2.0 * step),
    })
}

/// Writes the first `n` timed objects (see the module docs) to `path` as JSON.
fn dump_objects(
    path: &str,
    preset: &str,
    spec: &sim::SimSpec,
    cfg: &MeasureConfig,
    seed: u64,
    n: u32,
) {
    let psf_hlr = match spec.psf {
        sim::PsfModel::Gaussian { hlr } => Some(hlr),
        _ => None,
    };
    // Any other PSF (the Roman one of `romanpsf-0.02`): its image, as the sim draws it (PSF ⊗
    // pixel, possibly oversampled), goes to PATH.psf.f64 (row-major little-endian f64) for the
    // Python side to render with and to hand to ngmix. It must be the same for every object
    // (checked as the objects are written below).
    let (first, _) = render_object(spec, seed, 1000, 0, 0).expect("render");
    let psf_image = psf_hlr.is_none().then(|| {
        let img = &first.psf.image;
        let file = format!("{path}.psf.f64");
        let bytes: Vec<u8> = img.data().iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&file, bytes).unwrap_or_else(|e| panic!("--dump-objects {file}: {e}"));
        let (nrow, ncol) = img.shape();
        json!({
            "file": std::path::Path::new(&file).file_name().map(|f| f.to_string_lossy()),
            "nrow": nrow,
            "ncol": ncol,
            "scale": first.psf.jacobian.scale(),
            "row0": first.psf.jacobian.row0,
            "col0": first.psf.jacobian.col0,
            "includes_pixel": true,
        })
    });
    let hlr_to_sigma = 1.0 / (2.0 * std::f64::consts::LN_2).sqrt();
    let objects: Vec<_> = (0..n)
        .map(|i| {
            let (obs, t) = render_object(spec, seed, 1000, 0, i).expect("render");
            assert!(
                psf_image.is_none() || obs.psf.image == first.psf.image,
                "--dump-objects: object {i} has another PSF image than object 0"
            );
            let shear = shearfarm::job::realisation_shear(0, spec.shear);
            json!({
                "index": i,
                "mag": t.mag,
                "flux": t.flux,
                "hlr": t.hlr,
                "sigma": t.hlr * hlr_to_sigma,
                "g_int": t.g,
                "shear": [shear.0, shear.1],
                "offset_row": t.offset[0],
                "offset_col": t.offset[1],
                "stamp": t.stamp,
                "psf_stamp": obs.psf.image.shape().0,
                "ours_noiseless": noiseless_measurement(spec, cfg, seed, i),
            })
        })
        .collect();
    let mut round = spec.clone();
    round.ellipticity.sigma = 0.0;
    let (_, rt) = render_object(&round, seed, 1000, 0, 0).expect("render");
    let doc = json!({
        "what": "shearfarm bench object.rs --dump-objects: the first timed objects",
        "preset": preset,
        "seed": seed,
        "region": 1000,
        "realisation": 0,
        "pixel_scale": spec.pixel_scale,
        "psf_hlr": psf_hlr,
        "psf_image": psf_image,
        "sky_sigma": spec.sky_per_pixel().sqrt(),
        "noiseless_weight_factor": 1e-6,
        "metacal_step": cfg.step(),
        "objects": objects,
        "round_noiseless": {
            "object": {
                "index": 0,
                "flux": rt.flux,
                "hlr": rt.hlr,
                "sigma": rt.hlr * hlr_to_sigma,
                "g_int": rt.g,
                "shear": [spec.shear, 0.0],
                "offset_row": rt.offset[0],
                "offset_col": rt.offset[1],
                "stamp": rt.stamp,
            },
            "ours": noiseless_measurement(&round, cfg, seed, 0),
        },
    });
    std::fs::write(path, serde_json::to_string_pretty(&doc).expect("json"))
        .unwrap_or_else(|e| panic!("--dump-objects {path}: {e}"));
    eprintln!("wrote {n} objects to {path}");
}

fn main() {
    let mut stamp = 64usize;
    let mut iters = 300u32;
    let mut threads = 0usize;
    let mut dump: Option<String> = None;
    let mut dump_n = 20u32;
    let mut preset = "basic-0.02".to_string();
    let mut psf_oversample = 0usize;
    let mut psf_stamp = None;
    let mut cfg = MeasureConfig::default();
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--warm-start-ab" => {
                let n = it.next().and_then(|v| v.parse().ok()).unwrap_or(400);
                let (w1, w2) = ring_bias(n, true);
                let (r1, r2) = ring_bias(n, false);
                println!("noiseless ring basic-0.02, 128x128, {n} objects x 4 realisations");
                println!(
                    "warm start:   m1 = {:.6}%  m2 = {:.6}%",
                    w1 * 100.0,
                    w2 * 100.0
                );
                println!(
                    "random start: m1 = {:.6}%  m2 = {:.6}%",
                    r1 * 100.0,
                    r2 * 100.0
                );
                println!("difference:   dm1 = {:.2e}  dm2 = {:.2e}", w1 - r1, w2 - r2);
                return;
            }
            "--stamp" => {
                let v = it.next().expect("--stamp N | mix");
                // `mix`: the preset's own stamp rule, i.e. the stamps a campaign really draws
                stamp = if v == "mix" {
                    0
                } else {
                    v.parse().expect("--stamp N | mix")
                };
            }
            "--threads" => threads = it.next().and_then(|v| v.parse().ok()).expect("--threads N"),
            "--iters" => iters = it.next().and_then(|v| v.parse().ok()).expect("--iters N"),
            "--dump-objects" => dump = Some(it.next().expect("--dump-objects FILE")),
            "--dump-n" => dump_n = it.next().and_then(|v| v.parse().ok()).expect("--dump-n N"),
            "--preset" => preset = it.next().expect("--preset NAME"),
            "--psf-oversample" => {
                psf_oversample = it
                    .next()
                    .and_then(|v| v.parse().ok())
                    .expect("--psf-oversample K")
            }
            "--psf-stamp" => {
                psf_stamp = Some(
                    it.next()
                        .and_then(|v| v.parse().ok())
                        .expect("--psf-stamp N"),
                )
            }
            "--convergence" => {
                let v = it.next().expect("--convergence RULE");
                cfg.convergence = serde_json::from_value(json!(v))
                    .unwrap_or_else(|_| panic!("--convergence {v}: not a measure.convergence"));
            }
            _ => {} // cargo bench passes --bench
        }
    }
    let mut spec =
        sim::preset(&preset).unwrap_or_else(|| panic!("--preset {preset}: no such preset"));
    spec.stamp_override = (stamp > 0).then_some(stamp);
    if psf_oversample > 0 {
        spec.psf_oversample = psf_oversample;
    }
    if psf_stamp.is_some() {
        spec.psf_stamp_override = psf_stamp;
    }
    let cfg = cfg;
    let seed = 7;
    if threads > 0 {
        scaling(&spec, &cfg, seed, iters, threads);
        return;
    }
    let label = if stamp > 0 {
        format!("{stamp}x{stamp} stamp")
    } else {
        let sides: Vec<usize> = (0..iters)
            .map(|i| {
                render_object(&spec, seed, 1000, 0, i)
                    .unwrap()
                    .0
                    .image
                    .shape()
                    .0
            })
            .collect();
        let mut hist = std::collections::BTreeMap::new();
        for s in &sides {
            *hist.entry(*s).or_insert(0u32) += 1;
        }
        let mean = sides.iter().sum::<usize>() as f64 / sides.len() as f64;
        println!(
            "stamp mix (the preset's rule): mean side {mean:.1}; side: objects {:?}",
            hist
        );
        "stamp mix".to_string()
    };
    if let Some(path) = &dump {
        dump_objects(path, &preset, &spec, &cfg, seed, dump_n.min(iters));
    }
    // warm-up (FFT plans, tables)
    for i in 0..5 {
        let (obs, _) = render_object(&spec, seed, 1000, 0, i).unwrap();
        let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
        black_box(measure_object(
            &MultiBandObsList::single(obs),
            &cfg,
            &mut rng,
        ));
    }
    let (r_med, r_mean, r_cpu) = time(iters, |i| {
        black_box(render_object(&spec, seed, 1000, 0, i).unwrap());
    });
    let objs: Vec<_> = (0..iters)
        .map(|i| render_object(&spec, seed, 1000, 0, i).unwrap().0)
        .collect();
    // Warm-up of every stamp size the timed objects have (metacal builds one reconvolver per
    // PSF and stamp size, once per thread): otherwise the metacal loop pays those builds and
    // the full-measurement loop after it does not, and "fits" = full − metacal goes negative
    // for presets with costly PSF tables (romanpsf-0.02).
    let mut sizes_seen = std::collections::BTreeSet::new();
    for (i, o) in objs.iter().enumerate() {
        if sizes_seen.insert(o.image.shape()) {
            let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
            black_box(metacal(o, &cfg.metacal, &mut rng).unwrap());
        }
    }
    let (m_med, m_mean, m_cpu) = time(iters, |i| {
        let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
        black_box(metacal(&objs[i as usize], &cfg.metacal, &mut rng).unwrap());
    });
    let mbs: Vec<_> = objs.into_iter().map(MultiBandObsList::single).collect();
    let mut nfev = [0u64; 5];
    let (a_med, a_mean, a_cpu) = time(iters, |i| {
        let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
        let m = black_box(measure_object(&mbs[i as usize], &cfg, &mut rng));
        for (n, x) in nfev.iter_mut().zip(&m) {
            *n += x.n_iter as u64;
        }
    });
    println!(
        "{preset} object-realisation (PSF image {}x), {label}, 5 types, fixnoise, one thread, {iters} objects",
        spec.psf_oversample
    );
    println!(
        "{:<10} {:>10} {:>10} {:>10}",
        "part", "median ms", "mean ms", "cpu ms"
    );
    println!(
        "{:<10} {:>10.3} {:>10.3} {:>10.3}",
        "render", r_med, r_mean, r_cpu
    );
    println!(
        "{:<10} {:>10.3} {:>10.3} {:>10.3}",
        "metacal", m_med, m_mean, m_cpu
    );
    println!(
        "{:<10} {:>10.3} {:>10.3} {:>10.3}",
        "fits",
        a_med - m_med,
        a_mean - m_mean,
        a_cpu - m_cpu
    );
    let total_cpu = r_cpu + a_cpu;
    println!(
        "LM evaluations per galaxy fit (noshear, 1p, 1m, 2p, 2m): {:?}",
        nfev.map(|n| n as f64 / iters as f64)
    );
    println!(
        "{:<10} {:>10.3} {:>10.3} {:>10.3}",
        "total",
        r_med + a_med,
        r_mean + a_mean,
        total_cpu
    );
    // GalSim + ngmix is measured in the same run by `scripts/bench_ratio.sh` (quoting a
    // figure from another session's machine here would not be a ratio).
    println!("scripts/bench_ratio.sh runs GalSim + ngmix on the same stamps for the ratio");
}
