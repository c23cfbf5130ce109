//! Load benchmark of the coordinator (issue 17): one coordinator process on loopback against N
//! simulated workers. A benchmark, not a test: nothing is asserted, it prints what it
//! measured.
//!
//! The coordinator is the real program (`serve`, sled state and row files in a temporary
//! directory, default upload limit) run as a child process, so its CPU time and RSS are its
//! own (read from `/proc/<pid>/stat` and `/proc/<pid>/status`). The workers are lightweight
//! tonic clients in this process (one HTTP/2 connection each, one tokio runtime): each
//! registers, then loops lease → one heartbeat → upload of synthetic rows (finite, distinct
//! values from `shearfarm_proto::testing::sample_row`; a correct digest) for as long as the
//! run lasts, backing off as told when the coordinator is at its upload limit. No science is
//! computed, so this measures the farm alone. A prober calls GetProgress (what `status`
//! shows) and ListJobs (`jobs`) once a second meanwhile, and before the load starts.
//!
//! Both sides share the machine: on a small machine the clients' CPU competes with the
//! coordinator, so the rates are lower bounds of what the coordinator sustains.
//!
//! Two modes:
//! * **saturated** (`LOAD_JOB_MS=0`, the default): every worker leases again as soon as its
//!   upload returns. This finds the coordinator's ceiling (commits/s, rows/s); latencies then
//!   are queueing in a saturated machine, not service times.
//! * **paced** (`LOAD_JOB_MS=T`): a worker "computes" each job for a time drawn uniformly in
//!   [T/2, 3T/2] (seeded by the job key), heartbeating every `LOAD_HEARTBEAT_MS` meanwhile, as
//!   a real worker does; the workers start spread uniformly over the first T (a farm ramps up
//!   as the batch system starts them). This is the latency a farm of that size sees: 1000
//!   workers with 10 s jobs make 100 commits/s. Latencies are counted after that ramp.
//!
//! Run: `cargo bench -p shearfarm-tests --bench load` (release build). Knobs (environment):
//! `LOAD_WORKERS` (1000), `LOAD_JOBS` (100000; rounded up to whole regions of 4
//! realisations), `LOAD_OBJECTS` (rows per job, 100), `LOAD_SECONDS` (60),
//! `LOAD_UPLOAD_LIMIT` (the coordinator's `--max-concurrent-uploads`, 256), `LOAD_JOB_MS` (0:
//! saturated), `LOAD_HEARTBEAT_MS` (paced mode's heartbeat period, 5000),
//! `LOAD_COORDINATOR` (another coordinator binary to measure, e.g. an older build for an A/B;
//! default the one this crate builds), `LOAD_CACHE_MIB` (the coordinator's `--cache-mib`, the
//! sled page cache; default the coordinator's own).

use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::{self, upload_message::Msg};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::time::{Duration, Instant};
use tonic::transport::{Channel, Endpoint};

const COORDINATOR_BIN: &str = env!("CARGO_BIN_EXE_e2e-coordinator");

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Latencies of one kind of call, microseconds.
#[derive(Default)]
struct Lat(Vec<u64>);

impl Lat {
    fn add(&mut self, d: Duration) {
        self.0.push(d.as_micros() as u64);
    }
    fn merge(&mut self, o: Lat) {
        self.0.extend(o.0);
    }
    fn q(&self, p: f64) -> f64 {
        if self.0.is_empty() {
            return f64::NAN;
        }
        let mut v = self.0.clone();
        v.sort_unstable();
        let i = ((v.len() - 1) as f64 * p).round() as usize;
        v[i] as f64 / 1000.0
    }
    fn line(&self, what: &str) -> String {
        format!(
            "{what:<28} n={:<8} p50 {:>8.2} ms  p99 {:>8.2} ms  max {:>8.2} ms",
            self.0.len(),
            self.q(0.5),
            self.q(0.99),
            self.q(1.0)
        )
    }
}

#[derive(Default)]
struct WorkerOut {
    lease: Lat,
    heartbeat: Lat,
    upload: Lat,
    committed: u64,
    rows: u64,
    busy: u64,
    empty: u64,
    errors: u64,
    /// Errors by call and gRPC code, with the first message of each.
    error_kinds: std::collections::BTreeMap<String, (u64, String)>,
}

impl WorkerOut {
    fn error(&mut self, call: &str, s: &tonic::Status) {
        self.errors += 1;
        let e = self
            .error_kinds
            .entry(format!("{call} {:?}", s.code()))
            .or_insert_with(|| (0, s.message().chars().take(160).collect()));
        e.0 += 1;
    }
}

struct Counters {
    stop: AtomicBool,
    committed: AtomicU64,
    /// Latencies are recorded once this is set (after the paced mode's ramp).
    measuring: AtomicBool,
}

/// Paced mode: how long a worker computes each job, and its heartbeat period.
#[derive(Clone, Copy)]
struct Pace {
    job_ms: u64,
    heartbeat_ms: u64,
}

/// A uniform draw in [0, 1) from a key (splitmix64): reproducible pacing without an RNG.
fn unit(mut x: u64) -> f64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 31;
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// (utime + stime seconds, VmRSS KiB, VmHWM KiB) of a process.
fn proc_usage(pid: u32) -> (f64, u64, u64) {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = 100.0; // USER_HZ on Linux
    let cpu = f.get(11).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let kib = |key: &str| {
        status
            .lines()
            .find(|l| l.starts_with(key))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    };
    (cpu / tick, kib("VmRSS:"), kib("VmHWM:"))
}

fn write_campaign(path: &Path, out: &Path, regions: u64, objects: u32) {
    let pixels: Vec<String> = (0..regions).map(|p| p.to_string()).collect();
    let toml = format!(
        "name = \"load\"\npreset = \"basic-0.02\"\nseed = 1\nrealisations = 4\nobjects_per_region = {objects}\n\
         [regions]\npixels = [{}]\n\
         [lease]\nttl_s = 60\nheartbeat_s = 20\n\
         [output]\ndir = {:?}\nlive_replicates = 0\nbootstrap_replicates = 10\n",
        pixels.join(", "),
        out.display().to_string()
    );
    std::fs::write(path, toml).unwrap();
}

async fn one_worker(
    ch: Channel,
    index: usize,
    objects: u32,
    pace: Option<Pace>,
    c: Arc<Counters>,
) -> WorkerOut {
    let mut w = pb::worker_client::WorkerClient::new(ch)
        .max_decoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES);
    let mut out = WorkerOut::default();
    let id = loop {
        let r = w
            .register(pb::RegisterRequest {
                protocol_version: shearfarm_proto::PROTOCOL_VERSION,
                hostname: "load".into(),
                threads: 1,
                software_version: "bench".into(),
                build: shearfarm_proto::build_info::BUILD.into(),
                spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
            })
            .await;
        match r {
            Ok(r) => break r.into_inner().worker_id,
            Err(s) if !c.stop.load(Relaxed) => {
                out.error("register", &s);
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            Err(_) => return out,
        }
    };
    if let Some(p) = pace {
        // The ramp: workers start spread over the first job time.
        let d = (unit(index as u64 ^ 0x5eed) * p.job_ms as f64) as u64;
        tokio::time::sleep(Duration::from_millis(d)).await;
    }
    while !c.stop.load(Relaxed) {
        let t = Instant::now();
        let r = w
            .lease_job(pb::LeaseJobRequest {
                worker_id: id.clone(),
                wait_ms: 0,
            })
            .await;
        let measuring = c.measuring.load(Relaxed);
        if measuring {
            out.lease.add(t.elapsed());
        }
        let g = match r {
            Ok(r) => {
                let r = r.into_inner();
                match r.grant {
                    Some(g) => g,
                    None => {
                        out.empty += 1;
                        if r.campaign_finished {
                            break;
                        }
                        tokio::time::sleep(Duration::from_millis(r.retry_after_ms.max(100))).await;
                        continue;
                    }
                }
            }
            Err(s) => {
                out.error("lease", &s);
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let key = shearfarm_proto::JobKey::try_from(g.key.unwrap()).unwrap();
        let heartbeat = async |w: &mut pb::worker_client::WorkerClient<Channel>,
                               out: &mut WorkerOut,
                               rows_done: u64| {
            let t = Instant::now();
            let _ = w
                .heartbeat(pb::HeartbeatRequest {
                    worker_id: id.clone(),
                    key: g.key,
                    epoch: g.epoch,
                    rows_done,
                })
                .await;
            if c.measuring.load(Relaxed) {
                out.heartbeat.add(t.elapsed());
            }
        };
        match pace {
            None => heartbeat(&mut w, &mut out, objects as u64).await,
            Some(p) => {
                // Compute for [T/2, 3T/2], heartbeating with progress meanwhile.
                let job_key = key.region.wrapping_mul(8) + key.realisation as u64;
                let total = p.job_ms as f64 * (0.5 + unit(job_key));
                let t_job = Instant::now();
                loop {
                    let done = t_job.elapsed().as_secs_f64() * 1000.0;
                    if done >= total || c.stop.load(Relaxed) {
                        break;
                    }
                    let step = (total - done).min(p.heartbeat_ms as f64);
                    tokio::time::sleep(Duration::from_secs_f64(step / 1000.0)).await;
                    let rows_done = ((done + step) / total * objects as f64) as u64;
                    heartbeat(&mut w, &mut out, rows_done.min(objects as u64)).await;
                }
                if c.stop.load(Relaxed) {
                    break;
                }
            }
        }
        let rows: Vec<_> = (0..objects)
            .map(|o| shearfarm_proto::testing::sample_row(key.region, key.realisation, o, 0))
            .collect();
        let digest = digest_rows(&rows);
        loop {
            let mut msgs = vec![pb::UploadMessage {
                msg: Some(Msg::Header(pb::UploadHeader {
                    key: g.key,
                    epoch: g.epoch,
                    worker_id: id.clone(),
                    n_rows: objects as u64,
                })),
            }];
            for chunk in rows.chunks(shearfarm_proto::DEFAULT_BATCH_ROWS) {
                msgs.push(pb::UploadMessage {
                    msg: Some(Msg::Batch(shearfarm_proto::convert::rows::rows_to_batch(
                        chunk,
                    ))),
                });
            }
            msgs.push(pb::UploadMessage {
                msg: Some(Msg::Trailer(pb::UploadTrailer {
                    count: objects as u64,
                    digest,
                })),
            });
            let t = Instant::now();
            match w.upload(tokio_stream::iter(msgs)).await {
                Ok(_) => {
                    if c.measuring.load(Relaxed) {
                        out.upload.add(t.elapsed());
                    }
                    out.committed += 1;
                    out.rows += objects as u64;
                    c.committed.fetch_add(1, Relaxed);
                    break;
                }
                Err(s) if s.code() == tonic::Code::ResourceExhausted => {
                    out.busy += 1;
                    let ms = s
                        .metadata()
                        .get("retry-after-ms")
                        .and_then(|v| v.to_str().ok())
                        .and_then(|v| v.parse::<u64>().ok())
                        .unwrap_or(1000);
                    // Jittered, as the real worker does (seeded by the key: reproducible).
                    let jitter = (key.region * 7919 + key.realisation as u64 * 104_729) % ms.max(1);
                    tokio::time::sleep(Duration::from_millis(ms / 2 + jitter / 2)).await;
                    if c.stop.load(Relaxed) {
                        break;
                    }
                }
                Err(s) => {
                    out.error("upload", &s);
                    break;
                }
            }
        }
    }
    out
}

/// GetProgress and ListJobs latencies, once.
async fn probe(
    cc: &mut pb::campaign_client::CampaignClient<Channel>,
    status: &mut Lat,
    jobs_all: &mut Lat,
    jobs_leased: &mut Lat,
) -> usize {
    let t = Instant::now();
    let _ = cc.get_progress(pb::GetProgressRequest {}).await;
    status.add(t.elapsed());
    let t = Instant::now();
    let n = cc
        .list_jobs(pb::ListJobsRequest { state: 0, limit: 0 })
        .await
        .map(|r| r.into_inner().jobs.len())
        .unwrap_or(0);
    jobs_all.add(t.elapsed());
    let t = Instant::now();
    let _ = cc
        .list_jobs(pb::ListJobsRequest {
            state: pb::JobState::Leased as i32,
            limit: 100,
        })
        .await;
    jobs_leased.add(t.elapsed());
    n
}

fn main() {
    let workers: usize = env_or("LOAD_WORKERS", 1000);
    let jobs: u64 = env_or("LOAD_JOBS", 100_000);
    let objects: u32 = env_or("LOAD_OBJECTS", 100);
    let seconds: f64 = env_or("LOAD_SECONDS", 60.0);
    let upload_limit: usize = env_or("LOAD_UPLOAD_LIMIT", 256);
    let job_ms: u64 = env_or("LOAD_JOB_MS", 0);
    let pace = (job_ms > 0).then(|| Pace {
        job_ms,
        heartbeat_ms: env_or("LOAD_HEARTBEAT_MS", 5000).max(1),
    });
    let coordinator_bin =
        std::env::var("LOAD_COORDINATOR").unwrap_or_else(|_| COORDINATOR_BIN.to_string());
    let regions = jobs.div_ceil(4).max(1);
    let dir = tempfile::Builder::new()
        .prefix("shearfarm-load-")
        .tempdir()
        .unwrap();
    let campaign = dir.path().join("campaign.toml");
    write_campaign(&campaign, &dir.path().join("out"), regions, objects);
    let addr_file = dir.path().join("addr.json");
    let log = std::fs::File::create(dir.path().join("coordinator.log")).unwrap();
    let t_start = Instant::now();
    let mut child = std::process::Command::new(&coordinator_bin)
        .arg("serve")
        .arg("--campaign")
        .arg(&campaign)
        .arg("--state")
        .arg(dir.path().join("state"))
        .arg("--listen")
        .arg("127.0.0.1:0")
        .arg("--address-file")
        .arg(&addr_file)
        .arg("--max-concurrent-uploads")
        .arg(upload_limit.to_string())
        .args(
            std::env::var("LOAD_CACHE_MIB")
                .ok()
                .map(|m| vec!["--cache-mib".to_string(), m])
                .unwrap_or_default(),
        )
        .env("RUST_LOG", "warn")
        .env_remove("SHEARFARM_TOKEN")
        .stdout(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .expect("start the coordinator");
    let pid = child.id();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let url = loop {
            if let Ok(t) = std::fs::read_to_string(&addr_file)
                && let Ok(v) = serde_json::from_str::<serde_json::Value>(&t)
                && let Some(u) = v["url"].as_str()
            {
                break u.to_string();
            }
            assert!(
                t_start.elapsed() < Duration::from_secs(300),
                "the coordinator did not start; see its log"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let startup = t_start.elapsed().as_secs_f64();
        let ep = Endpoint::from_shared(url.clone()).unwrap();
        let mut cc = pb::campaign_client::CampaignClient::new(ep.connect().await.unwrap())
            .max_decoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES);
        let (mut st_idle, mut ja_idle, mut jl_idle) = Default::default();
        let mut listed = 0;
        for _ in 0..5 {
            listed = probe(&mut cc, &mut st_idle, &mut ja_idle, &mut jl_idle).await;
        }
        let (cpu0, rss0, _) = proc_usage(pid);
        let c = Arc::new(Counters {
            stop: AtomicBool::new(false),
            committed: AtomicU64::new(0),
            measuring: AtomicBool::new(pace.is_none()),
        });
        let t0 = Instant::now();
        let handles: Vec<_> = (0..workers)
            .map(|i| {
                let ch = ep.clone().connect_lazy();
                tokio::spawn(one_worker(ch, i, objects, pace, c.clone()))
            })
            .collect();
        // Paced mode: latencies and rates count from the end of the ramp (one job time).
        let ramp = pace.map_or(0.0, |p| (p.job_ms as f64 / 1000.0).min(seconds / 2.0));
        let mut t_measure = t0;
        let mut committed_at_measure = 0;
        let mut cpu_at_measure = cpu0;
        let (mut st, mut ja, mut jl) = Default::default();
        let mut rss_samples = Vec::new();
        while t0.elapsed().as_secs_f64() < seconds {
            tokio::time::sleep(Duration::from_secs(1)).await;
            if !c.measuring.load(Relaxed) && t0.elapsed().as_secs_f64() >= ramp {
                c.measuring.store(true, Relaxed);
                t_measure = Instant::now();
                committed_at_measure = c.committed.load(Relaxed);
                cpu_at_measure = proc_usage(pid).0;
            }
            probe(&mut cc, &mut st, &mut ja, &mut jl).await;
            let (_, rss, _) = proc_usage(pid);
            rss_samples.push((c.committed.load(Relaxed), rss));
        }
        c.stop.store(true, Relaxed);
        let wall = t_measure.elapsed().as_secs_f64();
        let commits = c.committed.load(Relaxed) - committed_at_measure;
        let (cpu1, rss1, hwm) = proc_usage(pid);
        let mut all = WorkerOut::default();
        for h in handles {
            if let Ok(o) = h.await {
                all.lease.merge(o.lease);
                all.heartbeat.merge(o.heartbeat);
                all.upload.merge(o.upload);
                all.committed += o.committed;
                all.rows += o.rows;
                all.busy += o.busy;
                all.empty += o.empty;
                all.errors += o.errors;
                for (k, (n, m)) in o.error_kinds {
                    let e = all.error_kinds.entry(k).or_insert((0, m));
                    e.0 += n;
                }
            }
        }
        println!(
            "load: {workers} workers, {} jobs ({regions} regions x 4), {objects} rows per job, {seconds} s, upload limit {upload_limit}",
            regions * 4
        );
        match pace {
            None => println!("mode: saturated (each worker leases again at once)"),
            Some(p) => println!(
                "mode: paced, jobs of {}-{} ms (uniform), heartbeats every {} ms; measured after a {ramp:.1} s ramp",
                p.job_ms / 2,
                p.job_ms * 3 / 2,
                p.heartbeat_ms
            ),
        }
        println!("coordinator start-up (campaign init, sled) {startup:.2} s; ListJobs returned {listed} jobs");
        for (k, (n, m)) in &all.error_kinds {
            println!("  errors: {k} x{n} (first: {m})");
        }
        println!("{}", all.lease.line("lease"));
        println!("{}", all.heartbeat.line("heartbeat"));
        println!("{}", all.upload.line("upload (commit)"));
        println!(
            "commits {commits} in {wall:.1} s = {:.0} commits/s, {:.0} rows/s; busy refusals {}, empty leases {}, errors {}",
            commits as f64 / wall,
            (commits * objects as u64) as f64 / wall,
            all.busy,
            all.empty,
            all.errors
        );
        println!(
            "coordinator CPU {:.1} s over {wall:.1} s = {:.0} % of one core; RSS {} MiB before the load, {} MiB after, peak {} MiB",
            cpu1 - cpu_at_measure,
            100.0 * (cpu1 - cpu_at_measure) / wall,
            rss0 / 1024,
            rss1 / 1024,
            hwm / 1024
        );
        // RSS against commits: the first part of a run includes each connection's buffers
        // growing to their working size (once per connection, not per row), so the growth
        // that would matter in a long campaign is the slope over the second half.
        let n = rss_samples.len();
        let line: Vec<String> = [n / 4, n / 2, 3 * n / 4, n.saturating_sub(1)]
            .iter()
            .filter_map(|&i| rss_samples.get(i))
            .map(|(c, r)| format!("{} MiB at {c} commits", r / 1024))
            .collect();
        println!("RSS under load: {}", line.join(", "));
        if let (Some(a), Some(b)) = (rss_samples.get(n / 2), rss_samples.last())
            && b.0 > a.0
        {
            let per = (b.1 as f64 - a.1 as f64) / ((b.0 - a.0) as f64 / 1000.0);
            println!(
                "RSS growth over the second half: {per:+.1} KiB per 1000 commits = {:+.2} bytes per row ({} -> {} commits)",
                per * 1024.0 / 1000.0 / objects as f64,
                a.0,
                b.0
            );
        }
        println!("{}", st_idle.line("status (idle)"));
        println!("{}", ja_idle.line("jobs, all (idle)"));
        println!("{}", jl_idle.line("jobs, leased, 100 (idle)"));
        println!("{}", st.line("status (under load)"));
        println!("{}", ja.line("jobs, all (under load)"));
        println!("{}", jl.line("jobs, leased, 100 (load)"));
    });
    let _ = child.kill();
    let _ = child.wait();
}
