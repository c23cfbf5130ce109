//! Benchmark: the cost of the realistic HLIS simulation (`roman-hlis`), per object and per
//! region, against the paper's runtimes.
//!
//! ```text
//! cargo bench -p shearfarm --bench hlis [-- --objects 12]
//! ```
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
            measure: Default::default(),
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
