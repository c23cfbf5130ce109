//! Shared test fixtures: small campaigns, an in-process coordinator on 127.0.0.1:0, in-process
//! and out-of-process workers, row-file checks, bounded waits.

use shearfarm::ShapeRow;
use shearfarm_coordinator::campaign::{Campaign, TemplateOptions, template};
use shearfarm_coordinator::{Coordinator, ServeConfig, ServeOutcome, rowfile};
use shearfarm_proto::pb;
use shearfarm_worker::backoff::BackoffConfig;
use shearfarm_worker::{WorkerConfig, WorkerStats};
use std::collections::HashMap;
use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::task::JoinHandle;

/// The real worker program (built by cargo for this package's tests).
pub const WORKER_BIN: &str = env!("CARGO_BIN_EXE_e2e-worker");
/// The real coordinator program.
pub const COORDINATOR_BIN: &str = env!("CARGO_BIN_EXE_e2e-coordinator");

/// Shape of a small test campaign.
#[derive(Clone, Debug)]
pub struct Shape {
    pub regions: u32,
    pub realisations: u8,
    pub objects: u32,
    pub seed: u64,
    pub ttl_s: f64,
    pub heartbeat_s: f64,
    pub restart_grace_s: f64,
}

impl Shape {
    pub fn new(regions: u32, objects: u32) -> Self {
        Shape {
            regions,
            realisations: 4,
            objects,
            seed: 20261212,
            ttl_s: 2.0,
            heartbeat_s: 0.4,
            restart_grace_s: 2.0,
        }
    }
}

/// A campaign (and its TOML text) writing into `out`.
pub fn campaign(shape: &Shape, out: &Path) -> (Campaign, String) {
    let text = template(&TemplateOptions {
        preset: "basic-0.02".into(),
        regions: shape.regions,
        objects_per_region: shape.objects,
        out: out.to_owned(),
    })
    .expect("template");
    let mut c = Campaign::from_toml(&text).expect("template parses");
    c.name = "e2e".into();
    c.seed = shape.seed;
    c.realisations = shape.realisations;
    // Small stamps keep the real measurement cheap: these tests are about the farm.
    let mut sim = shearfarm::sim::preset("basic-0.02").expect("preset");
    sim.stamp_override = Some(32);
    for v in &mut c.variants {
        v.preset = None;
        v.sim = Some((&sim).into());
    }
    c.output.dir = out.to_owned();
    c.output.bootstrap_replicates = 50;
    c.lease.ttl_s = shape.ttl_s;
    c.lease.heartbeat_s = shape.heartbeat_s;
    c.lease.restart_grace_s = shape.restart_grace_s;
    c.validate().expect("valid test campaign");
    let text = toml::to_string(&c).expect("campaign serialises");
    (c, text)
}

/// A coordinator served in-process on 127.0.0.1:0.
pub struct InProc {
    #[allow(dead_code)]
    pub addr: SocketAddr,
    pub url: String,
    pub coord: Coordinator,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    handle: JoinHandle<shearfarm_coordinator::Result<ServeOutcome>>,
}

impl InProc {
    /// Opens the state and serves `cfg`.
    pub async fn start(cfg: ServeConfig) -> InProc {
        Self::start_on(cfg, "127.0.0.1:0").await
    }

    /// Serves on a given address (e.g. the port of a previous run).
    pub async fn start_on(cfg: ServeConfig, listen: &str) -> InProc {
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .expect("bind loopback");
        let addr = listener.local_addr().unwrap();
        let coord = Coordinator::open(&cfg).expect("open coordinator state");
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let c2 = coord.clone();
        let handle = tokio::spawn(async move {
            shearfarm_coordinator::serve_coordinator(c2, &cfg, listener, async move {
                let _ = rx.await;
            })
            .await
        });
        InProc {
            addr,
            url: format!("http://{addr}"),
            coord,
            stop: Some(tx),
            handle,
        }
    }

    /// Waits until the campaign is finished and summarised.
    pub async fn wait_finished(&self, limit: Duration) {
        let mut fin = self.coord.shared.finished.subscribe();
        within(limit, "campaign finished", async move {
            let _ = fin.wait_for(|f| *f).await;
        })
        .await;
    }

    /// Stops serving and returns the outcome.
    pub async fn stop(mut self) -> ServeOutcome {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        within(Duration::from_secs(20), "coordinator stop", self.handle)
            .await
            .expect("join")
            .expect("serve")
    }
}

/// A serve config with sled state in `dir/state`, for `shape`.
pub fn serve_config(shape: &Shape, dir: &Path) -> ServeConfig {
    let (c, text) = campaign(shape, &dir.join("out"));
    let mut cfg = ServeConfig::new(c, text, dir.join("state"));
    cfg.linger = Duration::from_millis(200);
    cfg.shutdown_grace = Duration::from_secs(2);
    cfg
}

/// An in-process worker configuration with quick timings.
pub fn worker_config(url: &str, threads: usize) -> WorkerConfig {
    let mut w = WorkerConfig::new(url);
    w.threads = Some(threads);
    w.exit_when_idle = true;
    w.lease_wait = Duration::from_millis(500);
    w.drain_grace = Duration::from_secs(2);
    w.backoff = BackoffConfig {
        initial: Duration::from_millis(50),
        max: Duration::from_millis(500),
    };
    w.give_up_after = Some(Duration::from_secs(30));
    w.batch_rows = 16;
    w.hostname = "e2e".into();
    w
}

/// Runs an in-process worker until it exits by itself.
pub fn spawn_worker(
    cfg: WorkerConfig,
) -> JoinHandle<Result<WorkerStats, shearfarm_worker::WorkerError>> {
    tokio::spawn(shearfarm_worker::run(
        cfg,
        shearfarm_worker::signals::Shutdown::never(),
    ))
}

/// Awaits `f`, failing the test after `limit`.
pub async fn within<T>(limit: Duration, what: &str, f: impl Future<Output = T>) -> T {
    match tokio::time::timeout(limit, f).await {
        Ok(v) => v,
        Err(_) => panic!("timed out after {limit:?} waiting for {what}"),
    }
}

/// Polls `cond` every 50 ms until true, failing after `limit`.
pub async fn wait_until<F, Fut>(limit: Duration, what: &str, mut cond: F)
where
    F: FnMut() -> Fut,
    Fut: Future<Output = bool>,
{
    within(limit, what, async {
        while !cond().await {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
}

/// Polls `f` every 50 ms until it returns `Some`, failing after `limit`.
pub async fn poll_for<T, F, Fut>(limit: Duration, what: &str, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Option<T>>,
{
    within(limit, what, async {
        loop {
            if let Some(v) = f().await {
                return v;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
}

/// Every committed row of an output directory.
pub fn read_rows(out: &Path) -> Vec<ShapeRow> {
    let dir = out.join("rows");
    let mut rows = Vec::new();
    for p in rowfile::list(&dir).expect("list row files") {
        let (_, r) =
            rowfile::read_all(&p).unwrap_or_else(|e| panic!("reading {}: {e}", p.display()));
        rows.extend(r);
    }
    rows
}

/// Asserts that every (region, realisation, object, variant) of the campaign is present exactly
/// once and nothing else is.
pub fn assert_rows_exactly_once(
    rows: &[ShapeRow],
    regions: &[u64],
    realisations: u8,
    objects: u32,
    variants: u16,
) {
    let mut seen: HashMap<(u64, u8, u32, u16), u32> = HashMap::new();
    for r in rows {
        *seen
            .entry((r.region, r.realisation, r.object, r.variant))
            .or_default() += 1;
    }
    let dups: Vec<_> = seen.iter().filter(|(_, n)| **n > 1).take(5).collect();
    assert!(dups.is_empty(), "duplicate rows: {dups:?}");
    let mut missing = Vec::new();
    for &region in regions {
        for r in 0..realisations {
            for o in 0..objects {
                for v in 0..variants {
                    if !seen.contains_key(&(region, r, o, v)) {
                        missing.push((region, r, o, v));
                    }
                }
            }
        }
    }
    assert!(
        missing.is_empty(),
        "{} missing rows, e.g. {:?}",
        missing.len(),
        &missing[..missing.len().min(5)]
    );
    let expected = regions.len() * realisations as usize * objects as usize * variants as usize;
    assert_eq!(rows.len(), expected, "row count");
}

/// Rows must equal what the science core computes for them, bit for bit (the farm changes
/// nothing). Checks a sample of the rows (every 17th) to keep the test fast.
pub fn assert_rows_match_science(
    rows: &[ShapeRow],
    spec_of: impl Fn(u64, u8) -> shearfarm::job::JobSpec,
) {
    let digest = |r: &ShapeRow| shearfarm_proto::digest::digest_rows(std::slice::from_ref(r));
    for r in rows.iter().step_by(17) {
        let spec = spec_of(r.region, r.realisation);
        let expected = shearfarm::job::measure_object(&spec, r.variant as usize, r.object);
        // Compare canonical encodings: NaN values compare unequal as f64.
        assert_eq!(
            digest(r),
            digest(&expected),
            "row {}/{}/{}/{} differs from the science core",
            r.region,
            r.realisation,
            r.object,
            r.variant
        );
    }
}

/// A campaign-service client for `url` with an optional token.
pub async fn campaign_client(
    url: &str,
    token: Option<&str>,
) -> shearfarm_coordinator::client::Client {
    shearfarm_coordinator::client::connect(url, token)
        .await
        .expect("connect campaign client")
}

/// The jobs in a state.
pub async fn jobs_in(
    client: &mut shearfarm_coordinator::client::Client,
    state: pb::JobState,
) -> Vec<pb::JobInfo> {
    client
        .list_jobs(pb::ListJobsRequest {
            state: state as i32,
            limit: 0,
        })
        .await
        .expect("list jobs")
        .into_inner()
        .jobs
}

/// A free loopback port (bound then released; fine for tests).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Sends SIGTERM to a process.
pub fn sigterm(pid: u32) {
    let ok = std::process::Command::new("kill")
        .arg("-TERM")
        .arg(pid.to_string())
        .status()
        .map(|s| s.success());
    assert!(matches!(ok, Ok(true)), "kill -TERM {pid} failed");
}

/// A fresh temporary directory (removed when dropped).
pub fn temp_dir() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("shearfarm-e2e-")
        .tempdir()
        .expect("tempdir")
}

/// Path of the summary file of an output directory.
pub fn summary_json(out: &Path) -> PathBuf {
    out.join("summary.json")
}

/// Asserts a finished summary has finite m, c and errors for every variant.
pub fn assert_summary_finite(s: &shearfarm_coordinator::Summary) {
    assert!(s.is_final, "summary not final");
    assert!(!s.variants.is_empty());
    for v in &s.variants {
        assert!(v.has_estimate, "no estimate for {}", v.name);
        for (name, x) in [
            ("m1", v.m1),
            ("m1_err", v.m1_err),
            ("m2", v.m2),
            ("m2_err", v.m2_err),
            ("c1", v.c1),
            ("c1_err", v.c1_err),
            ("c2", v.c2),
            ("c2_err", v.c2_err),
        ] {
            assert!(x.is_finite(), "{}: {name} = {x}", v.name);
        }
        assert!(v.m1_err > 0.0 && v.m2_err > 0.0, "zero bootstrap errors");
        assert_eq!(v.jobs_done, v.jobs_total);
        assert_eq!(v.jobs_failed, 0);
    }
}

/// Asserts two summaries agree: counts exactly, numbers to `rel` relative (JSON round trips
/// and the order of floating-point sums may change the last digits).
pub fn assert_summaries_close(
    a: &shearfarm_coordinator::Summary,
    b: &shearfarm_coordinator::Summary,
    rel: f64,
) {
    assert_eq!(
        (a.seed, a.bootstrap_replicates, a.is_final),
        (b.seed, b.bootstrap_replicates, b.is_final)
    );
    assert_eq!(a.variants.len(), b.variants.len());
    for (x, y) in a.variants.iter().zip(&b.variants) {
        assert_eq!(
            (&x.name, x.n_objects, x.jobs_done, x.jobs_failed),
            (&y.name, y.n_objects, y.jobs_done, y.jobs_failed)
        );
        for (what, p, q) in [
            ("R11", x.r11, y.r11),
            ("R22", x.r22, y.r22),
            ("m1", x.m1, y.m1),
            ("m1_err", x.m1_err, y.m1_err),
            ("m2", x.m2, y.m2),
            ("m2_err", x.m2_err, y.m2_err),
            ("c1", x.c1, y.c1),
            ("c1_err", x.c1_err, y.c1_err),
            ("c2", x.c2, y.c2),
            ("c2_err", x.c2_err, y.c2_err),
        ] {
            let tol = rel * p.abs().max(q.abs()).max(1e-300);
            assert!((p - q).abs() <= tol, "{}: {what} {p} vs {q}", x.name);
        }
    }
}
