//! Coordinator benchmarks (not tests): `cargo bench -p shearfarm-coordinator --bench ingest`.
//!
//! 1. Ingest: synthetic uploaders stream complete jobs (header, 4096-row batches, trailer) to an
//!    in-process coordinator on 127.0.0.1 with sled state; reports committed rows/s (end to
//!    end: decode, validate, row file write + fsync + rename, sled transaction + flush) and the
//!    process's resident memory before and after (memory must not grow with rows).
//! 2. Lease round trips: 500 concurrent simulated workers, each looping LeaseJob → Abandon,
//!    over 8 HTTP/2 connections; reports lease round trips/s.
//!
//! Environment: `INGEST_JOBS` (default 64), `INGEST_OBJECTS` (rows per job, default 5000),
//! `INGEST_UPLOADERS` (4), `INGEST_FINAL` (final estimator: auto, exact or poisson; default
//! poisson, so the RSS after shows the serving memory alone), `LEASE_WORKERS` (500),
//! `LEASE_SECONDS` (5).

use shearfarm::row::ShapeRow;
use shearfarm_coordinator::{Campaign, ServeConfig, StoreKind};
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::{self, upload_message::Msg, worker_client::WorkerClient};
use shearfarm_proto::testing::sample_row;
use std::time::{Duration, Instant};
use tonic::transport::Channel;

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn rss_mib() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|k| k.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

async fn start(
    toml: String,
    dir: &std::path::Path,
) -> (
    String,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<()>,
) {
    let c = Campaign::from_toml(&toml).unwrap();
    let mut cfg = ServeConfig::new(c, toml, dir.join("state"));
    cfg.store = StoreKind::Sled {
        cache_bytes: 64 << 20,
    };
    cfg.out_dir = Some(dir.join("out"));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let h = tokio::spawn(async move {
        shearfarm_coordinator::serve(cfg, listener, async move {
            let _ = rx.await;
        })
        .await
        .unwrap();
    });
    tokio::time::sleep(Duration::from_millis(200)).await;
    (addr, tx, h)
}

async fn client(addr: &str) -> WorkerClient<Channel> {
    let ch = Channel::from_shared(addr.to_owned())
        .unwrap()
        .connect()
        .await
        .unwrap();
    WorkerClient::new(ch)
        .max_decoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES)
}

async fn register(c: &mut WorkerClient<Channel>) -> String {
    c.register(pb::RegisterRequest {
        protocol_version: shearfarm_proto::PROTOCOL_VERSION,
        hostname: "bench".into(),
        threads: 1,
        software_version: "bench".into(),
        build: shearfarm_proto::build_info::BUILD.into(),
        spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
    })
    .await
    .unwrap()
    .into_inner()
    .worker_id
}

async fn ingest() {
    let jobs = env("INGEST_JOBS", 64);
    let objects = env("INGEST_OBJECTS", 5000) as u32;
    let uploaders = env("INGEST_UPLOADERS", 4);
    let regions = jobs.div_ceil(4);
    let dir = tempfile::tempdir().unwrap();
    let fin = std::env::var("INGEST_FINAL").unwrap_or_else(|_| "poisson".into());
    let toml = format!(
        "name = \"bench\"\npreset = \"basic-0.02\"\nobjects_per_region = {objects}\n[regions]\ncount = {regions}\n[output]\nlive_replicates = 50\nfinal_estimator = \"{fin}\"\n"
    );
    let (addr, stop, h) = start(toml, dir.path()).await;
    let rss0 = rss_mib();
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..uploaders {
        let addr = addr.clone();
        tasks.push(tokio::spawn(async move {
            let mut c = client(&addr).await;
            let w = register(&mut c).await;
            let mut rows_sent = 0u64;
            loop {
                let r = c
                    .lease_job(pb::LeaseJobRequest {
                        worker_id: w.clone(),
                        wait_ms: 0,
                    })
                    .await
                    .unwrap()
                    .into_inner();
                let Some(g) = r.grant else { break };
                let k = g.key.unwrap();
                let rows: Vec<ShapeRow> = (0..objects)
                    .map(|o| sample_row(k.region, k.realisation as u8, o, 0))
                    .collect();
                let digest = digest_rows(&rows);
                let mut msgs = vec![pb::UploadMessage {
                    msg: Some(Msg::Header(pb::UploadHeader {
                        key: g.key,
                        epoch: g.epoch,
                        worker_id: w.clone(),
                        n_rows: rows.len() as u64,
                    })),
                }];
                for chunk in rows.chunks(shearfarm_proto::DEFAULT_BATCH_ROWS) {
                    msgs.push(pb::UploadMessage {
                        msg: Some(Msg::Batch(rows_to_batch(chunk))),
                    });
                }
                msgs.push(pb::UploadMessage {
                    msg: Some(Msg::Trailer(pb::UploadTrailer {
                        count: rows.len() as u64,
                        digest,
                    })),
                });
                let r = c
                    .upload(tokio_stream::iter(msgs))
                    .await
                    .unwrap()
                    .into_inner();
                assert_eq!(r.outcome, pb::UploadOutcome::Committed as i32);
                rows_sent += rows.len() as u64;
            }
            rows_sent
        }));
    }
    let mut total = 0;
    for t in tasks {
        total += t.await.unwrap();
    }
    let dt = t0.elapsed().as_secs_f64();
    let rss1 = rss_mib();
    println!(
        "ingest: {total} rows in {jobs} jobs ({objects} rows/job, {uploaders} uploaders) in {dt:.2} s = {:.0} rows/s ({:.1} MB/s of 634-byte rows); RSS {rss0:.0} MiB before, {rss1:.0} MiB after",
        total as f64 / dt,
        total as f64 * 634.0 / dt / 1e6
    );
    let _ = stop.send(());
    let _ = h.await;
}

async fn lease_round_trips() {
    let workers = env("LEASE_WORKERS", 500);
    let secs = env("LEASE_SECONDS", 5);
    let dir = tempfile::tempdir().unwrap();
    let toml = "name = \"lease-bench\"\npreset = \"basic-0.02\"\nobjects_per_region = 1\n[regions]\ncount = 2000\n[output]\nlive_replicates = 0\n".to_string();
    let (addr, stop, h) = start(toml, dir.path()).await;
    let mut channels = Vec::new();
    for _ in 0..8 {
        channels.push(client(&addr).await);
    }
    let deadline = Instant::now() + Duration::from_secs(secs);
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..workers {
        let mut c = channels[i as usize % channels.len()].clone();
        tasks.push(tokio::spawn(async move {
            let w = register(&mut c).await;
            let mut n = 0u64;
            let mut lat = Vec::new();
            while Instant::now() < deadline {
                let t = Instant::now();
                let r = c
                    .lease_job(pb::LeaseJobRequest {
                        worker_id: w.clone(),
                        wait_ms: 0,
                    })
                    .await
                    .unwrap()
                    .into_inner();
                lat.push(t.elapsed().as_secs_f64());
                if let Some(g) = r.grant {
                    c.abandon(pb::AbandonRequest {
                        worker_id: w.clone(),
                        key: g.key,
                        epoch: g.epoch,
                        reason: String::new(),
                    })
                    .await
                    .unwrap();
                    n += 1;
                }
            }
            (n, lat)
        }));
    }
    let mut total = 0;
    let mut lat = Vec::new();
    for t in tasks {
        let (n, l) = t.await.unwrap();
        total += n;
        lat.extend(l);
    }
    let dt = t0.elapsed().as_secs_f64();
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| {
        lat.get(((lat.len() as f64 - 1.0) * p) as usize)
            .copied()
            .unwrap_or(f64::NAN)
            * 1e3
    };
    println!(
        "lease: {workers} concurrent workers, {total} lease+abandon round trips in {dt:.2} s = {:.0} round trips/s; LeaseJob latency p50 {:.2} ms, p99 {:.2} ms",
        total as f64 / dt,
        q(0.5),
        q(0.99)
    );
    let _ = stop.send(());
    let _ = h.await;
}

fn main() {
    if std::env::args().any(|a| a == "--test" || a == "--list") {
        // `cargo test --benches` / `cargo bench -- --list`: nothing to run as a test.
        return;
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        ingest().await;
        lease_round_trips().await;
    });
}
