//! Benchmark: MEDS reader throughput, tile-compressed vs uncompressed.
//!
//! ```text
//! cargo bench -p shearfarm --bench meds [-- --objects 300 --passes 5 --keep]
//! ```
//! Renders `--objects` objects of `basic-0.02` (two epochs each: realisations 0 and 1, plus
//! the placeholder coadd slot), writes them with [`write_meds`] as float64 and float32 MEDS
//! files, each plain and tile-compressed (lossless GZIP_2), then times `read_object` over every
//! object, `--passes` times per file, on one thread. Prints objects per second (wall and
//! thread-CPU) and the file sizes; the ratio compressed/plain is the figure to quote.

use shearfarm::job::render_object;
use shearfarm::meds::{MedsFile, MedsObjectIn, ReadOptions, WriteOptions, write_meds};
use shearfarm::sim;
use std::hint::black_box;
use std::time::Instant;

/// Nanoseconds this thread has spent on a CPU (Linux `/proc/thread-self/schedstat`).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn main() {
    let mut n = 300u32;
    let mut passes = 5u32;
    let mut keep = false;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--objects" => n = it.next().and_then(|v| v.parse().ok()).expect("--objects N"),
            "--passes" => passes = it.next().and_then(|v| v.parse().ok()).expect("--passes N"),
            "--keep" => keep = true,
            _ => {} // cargo bench passes --bench
        }
    }
    let spec = sim::preset("basic-0.02").expect("preset");
    let objects: Vec<MedsObjectIn> = (0..n)
        .map(|k| {
            let epochs: Vec<_> = (0..2)
                .map(|r| render_object(&spec, 1, 4242, r, k).expect("render").0)
                .collect();
            MedsObjectIn::from_epochs(k as i64, 0.0, 0.0, &epochs)
        })
        .collect();
    let stamps: usize = objects.iter().map(|o| o.cutouts[0].image.nrow()).sum();
    let dir = std::env::temp_dir().join(format!("shearfarm-meds-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("bench dir");
    println!(
        "{n} objects x 2 epochs (+ coadd slot), mean stamp {:.1} px, {passes} passes per file",
        stamps as f64 / n as f64
    );
    println!(
        "{:<28} {:>10} {:>12} {:>12} {:>10}",
        "file", "size KiB", "obj/s wall", "obj/s CPU", "write ms"
    );
    let mut plain_rate = [0.0f64; 2];
    for (fi, float64) in [true, false].into_iter().enumerate() {
        for compress in [false, true] {
            let name = format!(
                "{}{}",
                if float64 { "f64" } else { "f32" },
                if compress { ".fits.fz" } else { ".fits" }
            );
            let path = dir.join(&name);
            let opts = WriteOptions {
                float64,
                compress,
                ..WriteOptions::default()
            };
            let t0 = Instant::now();
            write_meds(&path, &objects, &opts).expect("write");
            let write_ms = t0.elapsed().as_secs_f64() * 1e3;
            let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            let m = MedsFile::open(&path).expect("open");
            let ro = ReadOptions::default();
            let c0 = thread_cpu_ns();
            let t0 = Instant::now();
            for _ in 0..passes {
                for i in 0..m.n_objects() {
                    let o = m.read_object(i, &ro).expect("read");
                    assert_eq!(o.obs.len(), 2);
                    black_box(o);
                }
            }
            let wall = t0.elapsed().as_secs_f64();
            let cpu = match (c0, thread_cpu_ns()) {
                (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
                _ => f64::NAN,
            };
            let reads = (n * passes) as f64;
            let rate = reads / wall;
            if !compress {
                plain_rate[fi] = rate;
            }
            println!(
                "{:<28} {:>10.0} {:>12.0} {:>12.0} {:>10.1}{}",
                name,
                size as f64 / 1024.0,
                rate,
                reads / cpu,
                write_ms,
                if compress {
                    format!("   (compressed/plain = {:.2})", rate / plain_rate[fi])
                } else {
                    String::new()
                }
            );
        }
    }
    if keep {
        println!("files kept in {}", dir.display());
    } else {
        let _ = std::fs::remove_dir_all(&dir);
    }
}
