//! Benchmark: one object-realisation of `basic-0.02` on one thread, with the breakdown
//! render / metacal / fits.
//!
//! ```text
//! cargo bench -p shearfarm --bench object [-- --stamp 64 --iters 300]
//! ```
//! Prints the median and mean time per call of: rendering the stamp and PSF (`render`),
//! metacal with noise symmetrisation (`metacal`, five types), the PSF + galaxy fits of the five
//! types (`fits` = full measurement − metacal), and the full object (`total` = render + measure).

use shearfarm::job::render_object;
use shearfarm::measure::{MeasureConfig, measure_object};
use shearfarm::metacal::metacal;
use shearfarm::{MultiBandObsList, Purpose, SfRng, sim};
use std::hint::black_box;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn time<F: FnMut(u32)>(iters: u32, mut f: F) -> (f64, f64) {
    let mut t = Vec::with_capacity(iters as usize);
    for i in 0..iters {
        let t0 = Instant::now();
        f(i);
        t.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let mean = t.iter().sum::<f64>() / t.len() as f64;
    (median(t), mean)
}

fn main() {
    let mut stamp = 64usize;
    let mut iters = 300u32;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--stamp" => stamp = it.next().and_then(|v| v.parse().ok()).expect("--stamp N"),
            "--iters" => iters = it.next().and_then(|v| v.parse().ok()).expect("--iters N"),
            _ => {} // cargo bench passes --bench
        }
    }
    let mut spec = sim::preset("basic-0.02").expect("preset");
    spec.stamp_override = Some(stamp);
    let cfg = MeasureConfig::default();
    let seed = 7;
    // warm-up (FFT plans, tables)
    for i in 0..5 {
        let (obs, _) = render_object(&spec, seed, 1000, 0, i).unwrap();
        let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
        black_box(measure_object(&MultiBandObsList::single(obs), &cfg, &mut rng));
    }
    let (r_med, r_mean) = time(iters, |i| {
        black_box(render_object(&spec, seed, 1000, 0, i).unwrap());
    });
    let objs: Vec<_> = (0..iters).map(|i| render_object(&spec, seed, 1000, 0, i).unwrap().0).collect();
    let (m_med, m_mean) = time(iters, |i| {
        let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
        black_box(metacal(&objs[i as usize], &cfg.metacal, &mut rng).unwrap());
    });
    let mbs: Vec<_> = objs.into_iter().map(MultiBandObsList::single).collect();
    let (a_med, a_mean) = time(iters, |i| {
        let mut rng = SfRng::for_key(seed, Purpose::MetacalNoise, &[i as u64]);
        black_box(measure_object(&mbs[i as usize], &cfg, &mut rng));
    });
    println!("basic-0.02 object-realisation, {stamp}x{stamp} stamp, 5 types, fixnoise, one thread, {iters} objects");
    println!("{:<10} {:>10} {:>10}", "part", "median ms", "mean ms");
    println!("{:<10} {:>10.3} {:>10.3}", "render", r_med, r_mean);
    println!("{:<10} {:>10.3} {:>10.3}", "metacal", m_med, m_mean);
    println!("{:<10} {:>10.3} {:>10.3}", "fits", a_med - m_med, a_mean - m_mean);
    println!("{:<10} {:>10.3} {:>10.3}", "total", r_med + a_med, r_mean + a_mean);
    let galsim_ngmix_ms = if stamp <= 64 { (110.0, 135.0) } else { (175.0, 215.0) };
    println!(
        "speed-up vs GalSim+ngmix ({:.0}-{:.0} ms per object-realisation, metacal-ngmix.md / issue 2): {:.0}x-{:.0}x",
        galsim_ngmix_ms.0,
        galsim_ngmix_ms.1,
        galsim_ngmix_ms.0 / (r_mean + a_mean),
        galsim_ngmix_ms.1 / (r_mean + a_mean)
    );
}
