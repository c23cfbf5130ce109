//! Farm overhead and worker memory (a benchmark, not a test: nothing is asserted).
//!
//! 1. **Overhead** of the local two-worker campaign (`shearfarm-coordinator run`: a coordinator
//!    on loopback, two worker processes, row files, the final bootstrap) against the in-process
//!    runner (every row of every job measured by `shearfarm::job::measure_object` on one rayon
//!    pool with the same total thread count, no network, no files), on the same objects, at two
//!    campaign sizes. The marginal cost per row of the farm (difference between the sizes) is
//!    separated from its fixed cost (start-up, final bootstrap, the 2 s linger that lets
//!    workers hear the campaign is finished).
//! 2. **Worker memory**: peak RSS (VmHWM) of one worker process measuring a single region of
//!    N objects, for two N a decade apart: the farm's buffers are bounded by threads × batch
//!    size, not by N. Set `BENCH_MEM_STAMP=48` to fix the stamp size (otherwise the peak follows
//!    the largest galaxy the science core draws, which grows with the sample).
//!
//! Written against the public entry points only (`shearfarm::job::measure_object` is the
//! science), so it follows the science core as it changes.
//!
//! Run: `cargo bench -p shearfarm-tests --bench farm_overhead`. Environment knobs:
//! `BENCH_REGIONS` (8), `BENCH_OBJECTS` (200, the small size; the large is 4×),
//! `BENCH_WORKERS` (2), `BENCH_THREADS` (threads per worker, 1), `BENCH_MEM_OBJECTS` (20000),
//! `BENCH_MEM_STAMP` (0: the preset's stamp rule).

use rayon::prelude::*;
use shearfarm_coordinator::local::{RunArgs, local_campaign, run_local};
use shearfarm_coordinator::{ServeConfig, serve};
use shearfarm_proto::JobKey;
use std::path::PathBuf;
use std::time::{Duration, Instant};

const WORKER_BIN: &str = env!("CARGO_BIN_EXE_e2e-worker");

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn args(out: PathBuf, regions: u32, objects: u32, workers: u32, threads: usize) -> RunArgs {
    let mut a = RunArgs::new(out);
    a.regions = Some(regions);
    a.objects_per_region = Some(objects);
    a.workers = workers;
    a.threads_per_worker = Some(threads);
    a.worker_bin = Some(PathBuf::from(WORKER_BIN));
    a.quiet = true;
    a
}

/// The in-process runner: every row of every job on one pool; returns (seconds, rows).
fn in_process(a: &RunArgs, threads: usize) -> (f64, u64) {
    let (c, _) = local_campaign(a).expect("campaign");
    let rc = c.resolve().expect("resolve");
    let specs: Vec<_> = rc
        .job_keys()
        .into_iter()
        .map(|k: JobKey| rc.job_spec(k))
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let t = Instant::now();
    let (rows, checksum) = pool.install(|| {
        specs
            .par_iter()
            .flat_map_iter(|s| {
                let nv = s.variants.len();
                (0..s.n_rows()).map(move |i| (s, (i % nv as u64) as usize, (i / nv as u64) as u32))
            })
            .map(|(s, v, o)| {
                let r = shearfarm::job::measure_object(s, v, o);
                (1u64, r.mcal[0].g[0])
            })
            .reduce(|| (0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
    });
    std::hint::black_box(checksum);
    (t.elapsed().as_secs_f64(), rows)
}

fn farm(rt: &tokio::runtime::Runtime, a: RunArgs) -> f64 {
    let t = Instant::now();
    let o = rt.block_on(run_local(a)).expect("local campaign");
    std::hint::black_box(&o.summary);
    t.elapsed().as_secs_f64()
}

fn vm_hwm_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Peak RSS of one worker process measuring one region of `objects` objects (1 realisation).
fn worker_peak_rss(rt: &tokio::runtime::Runtime, objects: u32, threads: usize) -> (f64, u64) {
    let dir = tempfile::tempdir().unwrap();
    let mut a = args(dir.path().join("out"), 1, objects, 1, threads);
    a.lease_ttl = Some(30.0);
    let (mut c, _) = local_campaign(&a).expect("campaign");
    c.realisations = 1;
    // A fixed stamp size isolates the farm's buffers: with the preset's stamp rule the peak is
    // set by the largest galaxy drawn (a bigger sample draws bigger stamps and FFTs).
    if let Some(stamp) = std::env::var("BENCH_MEM_STAMP")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&s: &usize| s > 0)
    {
        let mut sim =
            shearfarm::sim::preset(a.preset.as_deref().unwrap_or("basic-0.02")).expect("preset");
        sim.stamp_override = Some(stamp);
        for v in &mut c.variants {
            v.preset = None;
            v.sim = Some((&sim).into());
        }
    }
    let text = toml::to_string(&c).unwrap();
    rt.block_on(async move {
        let mut cfg = ServeConfig::new(c, text, dir.path().join("state"));
        cfg.exit_when_finished = true;
        cfg.linger = Duration::from_millis(500);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        let server = tokio::spawn(serve(cfg, listener, std::future::pending::<()>()));
        let t = Instant::now();
        let mut child = tokio::process::Command::new(WORKER_BIN)
            .args(["--coordinator", &url, "--exit-when-idle", "--threads"])
            .arg(threads.to_string())
            .env("RUST_LOG", "warn")
            .kill_on_drop(true)
            .spawn()
            .expect("spawn worker");
        let pid = child.id().unwrap();
        let mut peak = 0;
        loop {
            if let Some(k) = vm_hwm_kib(pid) {
                peak = peak.max(k);
            }
            tokio::select! {
                _ = child.wait() => break,
                _ = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
        }
        let secs = t.elapsed().as_secs_f64();
        let _ = server.await;
        drop(dir);
        (secs, peak)
    })
}

fn main() {
    // `cargo test --benches` / `cargo bench -- --test` run benches in test mode: do a tiny run.
    let quick = std::env::args().any(|a| a == "--test");
    let regions: u32 = env_or("BENCH_REGIONS", if quick { 1 } else { 8 });
    let objects: u32 = env_or("BENCH_OBJECTS", if quick { 10 } else { 200 });
    let workers: u32 = env_or("BENCH_WORKERS", 2);
    let threads: usize = env_or("BENCH_THREADS", 1);
    let mem_objects: u32 = env_or("BENCH_MEM_OBJECTS", if quick { 1000 } else { 20_000 });
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let total = workers as usize * threads;

    println!(
        "farm overhead: {regions} regions x 4 realisations, {workers} workers x {threads} threads"
    );
    println!(
        "{:>10} {:>10} {:>12} {:>12} {:>10}",
        "objects", "rows", "in-proc s", "farm s", "overhead"
    );
    let mut points = Vec::new();
    for n in [objects, 4 * objects] {
        let dir = tempfile::tempdir().unwrap();
        let a = args(dir.path().join("run"), regions, n, workers, threads);
        let (base, rows) = in_process(&a, total);
        let f = farm(&rt, a);
        println!(
            "{n:>10} {rows:>10} {base:>12.3} {f:>12.3} {:>9.0}%",
            100.0 * (f / base - 1.0)
        );
        points.push((rows as f64, base, f));
        if quick {
            break;
        }
    }
    if let [(r1, b1, f1), (r4, b4, f4)] = points[..] {
        let farm_row = (f4 - f1) / (r4 - r1);
        let base_row = (b4 - b1) / (r4 - r1);
        let fixed = f1 - farm_row * r1;
        println!(
            "marginal cost per row: in-process {:.2} µs, farm {:.2} µs (farm overhead per row {:.2} µs); farm fixed cost {:.2} s",
            base_row * 1e6,
            farm_row * 1e6,
            (farm_row - base_row) * 1e6,
            fixed
        );
        println!(
            "overhead per row relative to the measurement: {:.1}% (noisy: small differences of large times)",
            100.0 * (farm_row - base_row) / base_row.max(1e-12)
        );
    }

    println!("worker memory: one region, 1 realisation, {threads} threads");
    println!("{:>10} {:>10} {:>14}", "objects", "seconds", "peak RSS MiB");
    for n in [mem_objects / 10, mem_objects] {
        let (secs, kib) = worker_peak_rss(&rt, n, threads);
        println!("{n:>10} {secs:>10.2} {:>14.1}", kib as f64 / 1024.0);
        if quick {
            break;
        }
    }
}
