//! Benchmark: the Roman optical PSF and the per-object cost of `romanpsf-0.02`.
//!
//! ```text
//! cargo bench -p shearfarm --bench roman [-- --objects 60 --builds 3]
//! ```
//! Prints, per call on one thread (thread-CPU time, so other processes on the machine do not
//! count; wall-clock medians beside it):
//! * `build`: one Roman PSF from scratch (`RomanOptics::build`, not cached): pupil field,
//!   two 2-d FFTs (1024² for SCA 1; 1536² for SCA 7), OTF table and moments;
//! * `draw`: the PSF ⊗ pixel on a new 65² PSF stamp at a new random sub-pixel offset, and on
//!   a 33² stamp (the centred PSF stamp metacal gets is drawn once and shared,
//!   `RomanPsf::psf_stamp`);
//! * `object`: one object-realisation (render + metacal + fits, `job::measure_object`) of
//!   `romanpsf-0.02` and of `basic-0.02`, interleaved object by object over the same objects,
//!   and their ratio.

use shearfarm::job::{JobSpec, VariantSpec, measure_object};
use shearfarm::measure::MeasureConfig;
use shearfarm::render::Band;
use shearfarm::roman::{OpticsKey, RomanOptics, RomanPsf};
use shearfarm::{SfRng, sim};
use std::hint::black_box;
use std::time::Instant;

fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Runs `f` and returns (wall ms, thread-CPU ms, NaN if unavailable).
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, f64) {
    let c0 = thread_cpu_ns();
    let t0 = Instant::now();
    let out = f();
    let wall = t0.elapsed().as_secs_f64() * 1e3;
    let cpu = match (c0, thread_cpu_ns()) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-6,
        _ => f64::NAN,
    };
    (out, wall, cpu)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn job(spec: &sim::SimSpec, realisation: u8, n: u32) -> JobSpec {
    JobSpec {
        campaign_seed: 7,
        region: sim::regions_near(0.0, -30.0, 1)[0],
        realisation,
        n_objects: n,
        variants: vec![VariantSpec {
            name: "v".into(),
            sim: spec.clone(),
            measure: MeasureConfig::default(),
        }],
        meds: None,
    }
}

fn main() {
    let mut objects = 60u32;
    let mut builds = 3u32;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--objects" => objects = it.next().and_then(|v| v.parse().ok()).expect("N"),
            "--builds" => builds = it.next().and_then(|v| v.parse().ok()).expect("N"),
            _ => {} // cargo bench passes --bench
        }
    }
    // Cold builds.
    for key in [
        OpticsKey::centre(Band::H158, 1),
        OpticsKey {
            band: Band::J129,
            sca: 7,
            sca_pos: [1000.0, 3000.0],
        },
    ] {
        let (mut w, mut c) = (Vec::new(), Vec::new());
        for _ in 0..builds {
            let (o, wall, cpu) = timed(|| RomanOptics::build(&key).unwrap());
            if w.is_empty() {
                println!(
                    "  {:?} SCA {}: stepk {:.4} rad/arcsec (99.5 % radius {:.2}″), maxk {:.2} \
                     rad/arcsec, adaptive σ {:.4}″",
                    key.band,
                    key.sca,
                    o.stepk,
                    std::f64::consts::PI / o.stepk,
                    o.maxk,
                    (0.5 * o.admom_t).sqrt()
                );
            }
            black_box(o);
            w.push(wall);
            c.push(cpu);
        }
        println!(
            "build {:?} SCA {}: median {:.1} ms wall, mean {:.1} ms CPU ({builds} builds)",
            key.band,
            key.sca,
            median(w),
            mean(&c)
        );
    }
    // Draws at new offsets.
    let psf = RomanPsf::centre(Band::H158, 1).unwrap();
    let mut rng = SfRng::from_seed(5);
    for n in [65usize, 33] {
        let (mut w, mut c) = (Vec::new(), Vec::new());
        for _ in 0..200 {
            let off = [rng.uniform() - 0.5, rng.uniform() - 0.5];
            let (im, wall, cpu) = timed(|| psf.draw(n, 0.11, off, true).unwrap());
            black_box(im);
            w.push(wall);
            c.push(cpu);
        }
        println!(
            "draw PSF ⊗ pixel {n}x{n} at a new offset: median {:.3} ms wall, mean {:.3} ms CPU",
            median(w),
            mean(&c)
        );
    }
    // Per object, interleaved.
    let roman = sim::preset("romanpsf-0.02").unwrap();
    let basic = sim::preset("basic-0.02").unwrap();
    let jr = job(&roman, 0, objects);
    let jb = job(&basic, 0, objects);
    // Warm-up: PSF cache, FFT plans.
    for i in 0..3 {
        black_box(measure_object(&jr, 0, i));
        black_box(measure_object(&jb, 0, i));
    }
    let (mut cr, mut cb, mut wr, mut wb) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut stamps = (0u64, 0u64);
    for i in 0..objects {
        let (r, wall, cpu) = timed(|| measure_object(&jr, 0, i));
        stamps.0 += r.stamp as u64;
        wr.push(wall);
        cr.push(cpu);
        let (b, wall, cpu) = timed(|| measure_object(&jb, 0, i));
        stamps.1 += b.stamp as u64;
        wb.push(wall);
        cb.push(cpu);
    }
    let (mr, mb) = (mean(&cr), mean(&cb));
    println!(
        "object romanpsf-0.02: median {:.2} ms wall, mean {:.2} ms CPU (mean stamp {:.1})",
        median(wr),
        mr,
        stamps.0 as f64 / objects as f64
    );
    println!(
        "object basic-0.02:    median {:.2} ms wall, mean {:.2} ms CPU (mean stamp {:.1})",
        median(wb),
        mb,
        stamps.1 as f64 / objects as f64
    );
    println!(
        "ratio romanpsf/basic per object: {:.3} (CPU), {objects} objects",
        mr / mb
    );
}
