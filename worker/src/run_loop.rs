//! The worker's main loop: register → lease → compute and upload (with heartbeats) → repeat.
//!
//! Everything here is async and light; the measurements run on the compute pool
//! ([`crate::compute`]). Calls that fail because the coordinator is away are retried with
//! jittered exponential backoff ([`crate::backoff`]); definite answers (rejected, lost lease)
//! are logged and the loop moves on. Shutdown ([`crate::signals`]): at `Drain` the loop stops
//! leasing, lets the current job finish within `drain_grace` or abandons it; at `Immediate` it
//! cancels the job, abandons it if the coordinator answers within a second, and returns.

use crate::backoff::{Backoff, BackoffConfig};
use crate::compute::{self, ComputeError, FaultInjection, JobProgress};
use crate::conn::{self, Client, TlsSettings, is_transient};
use crate::deadline::{self, JobTimer};
use crate::discovery::{self, AddressError};
use crate::signals::{Shutdown, ShutdownLevel};
use crate::upload::{self, Committed, UploadError, UploadPlan};
use shearfarm::job::JobSpec;
use shearfarm_proto::JobKey;
use shearfarm_proto::convert::job::key_from_opt;
use shearfarm_proto::pb;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;
use tracing::{Instrument, debug, info, info_span, warn};

/// Worker settings (the command-line flags).
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    /// Coordinator URL, `http://host:port` (or `https://` with [`tls`](Self::tls)).
    pub coordinator: String,
    /// Compute threads; `None`: the CPUs available to the process.
    pub threads: Option<usize>,
    /// Bearer token sent with every call.
    pub token: Option<String>,
    /// TLS settings for an `https://` URL.
    pub tls: Option<TlsSettings>,
    /// Stop after this many jobs (committed, duplicate, failed or lost).
    pub max_jobs: Option<u64>,
    /// Exit when the coordinator says the campaign is finished (no job will ever come).
    pub exit_when_idle: bool,
    /// After a shutdown request, how long the current job may still run before it is
    /// abandoned.
    pub drain_grace: Duration,
    /// Give up (return an error) when no call has reached the coordinator for this long.
    pub give_up_after: Option<Duration>,
    /// Rows per upload batch (capped by the coordinator's `max_batch_rows`).
    pub batch_rows: usize,
    /// Long-poll wait of one lease call.
    pub lease_wait: Duration,
    /// Reconnection backoff.
    pub backoff: BackoffConfig,
    /// Tries of one job's upload when the connection fails (each recomputes the job).
    pub max_upload_tries: u32,
    /// Host name reported at registration.
    pub hostname: String,
    /// Test knobs (slow objects, injected panics). Default: none.
    pub faults: FaultInjection,
    /// Read the coordinator URL from this address file (written by `serve --address-file`)
    /// instead of [`coordinator`](Self::coordinator); re-read after every failed call.
    pub coordinator_file: Option<PathBuf>,
    /// Do not lease a job that would end after this time (Unix seconds).
    pub deadline_unix: Option<f64>,
    /// Expected wall time of one job (default: measured from this worker's jobs).
    pub job_time_estimate: Option<Duration>,
    /// Write each committed simulated job's region as MEDS files under this directory
    /// (`shearfarm::meds::region`).
    pub write_meds: Option<PathBuf>,
}

impl WorkerConfig {
    /// The defaults for a coordinator at `url`.
    pub fn new(url: impl Into<String>) -> Self {
        Self {
            coordinator: url.into(),
            threads: None,
            token: None,
            tls: None,
            max_jobs: None,
            exit_when_idle: false,
            drain_grace: Duration::from_secs(30),
            give_up_after: None,
            batch_rows: 1000,
            lease_wait: Duration::from_secs(10),
            backoff: BackoffConfig::default(),
            max_upload_tries: 5,
            hostname: hostname(),
            faults: FaultInjection::default(),
            coordinator_file: None,
            deadline_unix: None,
            job_time_estimate: None,
            write_meds: None,
        }
    }
}

fn hostname() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .filter(|h| !h.is_empty())
        .or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .ok()
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// The number of CPUs available to this process (affinity and cgroup quotas respected; see
/// [`crate::cpus`]).
pub fn available_threads() -> usize {
    crate::cpus::available_cpus()
}

/// What a worker did, returned by [`run`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct WorkerStats {
    /// Jobs leased.
    pub jobs_leased: u64,
    /// Jobs whose upload this worker committed.
    pub jobs_committed: u64,
    /// Jobs already committed by another attempt (acknowledged as duplicates).
    pub jobs_duplicate: u64,
    /// Jobs reported with `Fail` (measurement error).
    pub jobs_failed: u64,
    /// Jobs given back with `Abandon` (shutdown, repeated connection failures).
    pub jobs_abandoned: u64,
    /// Jobs whose lease was lost or whose upload was rejected.
    pub jobs_lost: u64,
    /// Rows committed by this worker.
    pub rows_committed: u64,
    /// Calls that failed transiently and were retried.
    pub transient_errors: u64,
    /// Uploads deferred because the coordinator was at its upload limit (retried later).
    pub uploads_deferred: u64,
    /// Whether the worker stopped leasing because of its deadline.
    pub stopped_for_deadline: bool,
}

impl WorkerStats {
    fn jobs_finished(&self) -> u64 {
        self.jobs_committed + self.jobs_duplicate + self.jobs_failed + self.jobs_lost
    }
}

/// A fatal worker error.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// Invalid settings.
    #[error("configuration: {0}")]
    Config(String),
    /// The compute pool could not be built.
    #[error("compute pool: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
    /// The coordinator speaks another protocol version.
    #[error("protocol mismatch: {0}")]
    Protocol(String),
    /// The coordinator refused the token.
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    /// The coordinator answered an unexpected error.
    #[error("coordinator error: {0}")]
    Rpc(tonic::Status),
    /// No call reached the coordinator for too long.
    #[error("coordinator unreachable for {0:?}")]
    CoordinatorGone(Duration),
    /// The address file did not appear, or is unusable.
    #[error("address file: {0}")]
    Address(String),
    /// Jobs kept failing for reasons local to this worker (spec it cannot decode, input files
    /// it cannot open): it stops taking jobs rather than spin through the queue.
    #[error("{0} local failures in a row (last: {1}); this worker stops taking jobs")]
    LocalFailures(u32, String),
}

/// Consecutive "local" failures after which the worker exits (code 2).
pub const MAX_LOCAL_FAILURES: u32 = 3;

impl WorkerError {
    /// Whether retrying cannot help (bad settings, wrong token or protocol): the process exits
    /// with code 2 for these, 1 for the others.
    pub fn is_configuration(&self) -> bool {
        matches!(
            self,
            WorkerError::Config(_)
                | WorkerError::Protocol(_)
                | WorkerError::Unauthenticated(_)
                | WorkerError::LocalFailures(..)
        )
    }
}

/// Waits for the address file to appear and hold a usable URL; an error after `give_up`
/// (forever without it) or at a drain request.
async fn wait_for_address(
    path: &std::path::Path,
    give_up: Option<Duration>,
    shutdown: &Shutdown,
) -> Result<Option<discovery::Address>, WorkerError> {
    let start = Instant::now();
    let mut last_log: Option<Instant> = None;
    loop {
        match discovery::read_address(path) {
            Ok(a) => return Ok(Some(a)),
            Err(e) => {
                if give_up.is_some_and(|g| start.elapsed() > g) {
                    return Err(WorkerError::Address(format!(
                        "{e}; gave up after {:?}",
                        start.elapsed()
                    )));
                }
                if last_log.is_none_or(|t| t.elapsed() > Duration::from_secs(30)) {
                    match &e {
                        AddressError::Missing(_) => {
                            info!(file = %path.display(), "waiting for the coordinator's address file")
                        }
                        other => warn!(cause = %other, "address file unusable; waiting"),
                    }
                    last_log = Some(Instant::now());
                }
            }
        }
        let mut sd = shutdown.clone();
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(500)) => {}
            _ = sd.reached(ShutdownLevel::Drain) => return Ok(None),
        }
    }
}

/// Runs a worker until the campaign finishes (with `exit_when_idle`), `max_jobs` is reached or
/// `shutdown` fires.
///
/// # Errors
/// See [`WorkerError`]; a drain requested by `shutdown` is not an error.
pub async fn run(config: WorkerConfig, shutdown: Shutdown) -> Result<WorkerStats, WorkerError> {
    if config.batch_rows == 0 {
        return Err(WorkerError::Config("batch_rows must be at least 1".into()));
    }
    let threads = config.threads.unwrap_or_else(available_threads).max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("sf-compute-{i}"))
        .build()?;
    let mut config = config;
    let mut address = None;
    if let Some(path) = config.coordinator_file.clone() {
        match wait_for_address(&path, config.give_up_after, &shutdown).await? {
            Some(a) => {
                info!(url = %a.url, epoch = a.epoch, file = %path.display(), "coordinator address read");
                config.coordinator = a.url.clone();
                address = Some(a);
            }
            None => return Ok(WorkerStats::default()),
        }
    }
    let client = conn::client(
        &config.coordinator,
        config.token.as_deref(),
        config.tls.as_ref(),
    )
    .map_err(WorkerError::Config)?;
    let backoff = Backoff::new(config.backoff);
    let timer = JobTimer::new(config.job_time_estimate);
    if let Some(d) = config.deadline_unix {
        info!(
            seconds_left = d - deadline::now_unix(),
            estimate_s = config.job_time_estimate.map(|e| e.as_secs_f64()),
            "deadline set: no job is leased that would end after it"
        );
    }
    let mut worker = Worker {
        address,
        timer,
        config,
        threads,
        pool,
        client,
        shutdown,
        backoff,
        session: None,
        stats: WorkerStats::default(),
        last_contact: Instant::now(),
        local_failures: (0, String::new()),
    };
    let result = worker.main_loop().await;
    info!(stats = ?worker.stats, "worker stopped");
    result.map(|()| worker.stats)
}

/// What the coordinator told us at registration.
#[derive(Clone, Debug)]
struct Session {
    worker_id: String,
    heartbeat: Duration,
    batch_rows: usize,
}

struct Worker {
    /// The address file's last contents (with `coordinator_file`).
    address: Option<discovery::Address>,
    timer: JobTimer,
    config: WorkerConfig,
    threads: usize,
    pool: rayon::ThreadPool,
    client: Client,
    shutdown: Shutdown,
    backoff: Backoff,
    session: Option<Session>,
    stats: WorkerStats,
    last_contact: Instant,
    /// Consecutive local failures and the last message (reset by a commit).
    local_failures: (u32, String),
}

/// How one attempt at a job ended.
enum JobEnd {
    Upload(Result<Committed, UploadError>),
    LeaseEnded(pb::LeaseStatus),
    DrainTimeout,
    Immediate,
}

impl Worker {
    async fn main_loop(&mut self) -> Result<(), WorkerError> {
        loop {
            if self.shutdown.level() >= ShutdownLevel::Drain {
                return Ok(());
            }
            if self
                .config
                .max_jobs
                .is_some_and(|m| self.stats.jobs_finished() + self.stats.jobs_abandoned >= m)
            {
                info!("max jobs reached");
                return Ok(());
            }
            if let Some(d) = self.config.deadline_unix
                && self.timer.too_late(deadline::now_unix(), d)
            {
                let est = self.timer.estimate().map_or(0.0, |e| e.as_secs_f64());
                info!(
                    seconds_left = d - deadline::now_unix(),
                    job_estimate_s = est,
                    "deadline: not enough time for another job; exiting"
                );
                self.stats.stopped_for_deadline = true;
                return Ok(());
            }
            let session = match &self.session {
                Some(s) => s.clone(),
                None => match self.register().await? {
                    Some(s) => s,
                    None => return Ok(()), // shut down while registering
                },
            };
            let req = pb::LeaseJobRequest {
                worker_id: session.worker_id.clone(),
                wait_ms: self.config.lease_wait.as_millis() as u64,
            };
            let mut client = self.client.clone();
            let mut sd = self.shutdown.clone();
            let call = client.lease_job(req);
            tokio::pin!(call);
            let resp = tokio::select! {
                r = &mut call => r,
                _ = sd.reached(ShutdownLevel::Drain) => {
                    // A grant may already be on its way: hear the answer (bounded) and give
                    // the job back rather than leave it leased until its lease expires.
                    let limit = self.config.drain_grace.min(self.config.lease_wait + Duration::from_secs(1));
                    if let Ok(Ok(resp)) = tokio::time::timeout(limit, &mut call).await
                        && let Some(grant) = resp.into_inner().grant
                        && let Ok(key) = key_from_opt(grant.key)
                    {
                        self.abandon(&session, key, grant.epoch, "worker shutting down", Duration::from_secs(2)).await;
                    }
                    return Ok(());
                }
            };
            match resp {
                Ok(resp) => {
                    self.contact();
                    let resp = resp.into_inner();
                    if let Some(grant) = resp.grant {
                        self.stats.jobs_leased += 1;
                        self.run_grant(&session, grant).await;
                        if self.local_failures.0 >= MAX_LOCAL_FAILURES {
                            let (n, last) = std::mem::take(&mut self.local_failures);
                            return Err(WorkerError::LocalFailures(n, last));
                        }
                    } else if resp.campaign_finished && self.config.exit_when_idle {
                        info!("campaign finished: exiting");
                        return Ok(());
                    } else {
                        let wait = match resp.retry_after_ms {
                            0 if resp.campaign_finished => Duration::from_secs(5),
                            0 => Duration::ZERO,
                            ms => Duration::from_millis(ms),
                        };
                        if !wait.is_zero() && !self.sleep(wait).await {
                            return Ok(());
                        }
                    }
                }
                Err(status) => self.lease_error(status).await?,
            }
        }
    }

    fn contact(&mut self) {
        self.last_contact = Instant::now();
        self.backoff.reset();
    }

    /// Sleeps `d` unless a drain is requested first (then returns false).
    async fn sleep(&mut self, d: Duration) -> bool {
        let mut sd = self.shutdown.clone();
        tokio::select! {
            _ = tokio::time::sleep(d) => true,
            _ = sd.reached(ShutdownLevel::Drain) => false,
        }
    }

    /// Backs off after a transient failure; an error when the coordinator has been away too long.
    async fn back_off(&mut self, what: &str, status: &tonic::Status) -> Result<bool, WorkerError> {
        self.stats.transient_errors += 1;
        if let Some(limit) = self.config.give_up_after
            && self.last_contact.elapsed() > limit
        {
            return Err(WorkerError::CoordinatorGone(limit));
        }
        let d = self.backoff.next_delay();
        if self.backoff.failures() <= 1 || self.backoff.failures().is_multiple_of(10) {
            warn!(code = ?status.code(), message = status.message(), retry_in_ms = d.as_millis() as u64, "{what} failed; retrying");
        } else {
            debug!(code = ?status.code(), "{what} failed; retrying");
        }
        let slept = self.sleep(d).await;
        self.refresh_address();
        Ok(slept)
    }

    /// With an address file: re-reads it and reconnects if the URL or the run epoch changed
    /// (a resubmitted coordinator). Unreadable or missing files keep the current address.
    fn refresh_address(&mut self) {
        let (Some(path), Some(cur)) = (&self.config.coordinator_file, &self.address) else {
            return;
        };
        let new = match discovery::read_address(path) {
            Ok(a) => a,
            Err(e) => {
                debug!(cause = %e, "address file not readable; keeping {}", cur.url);
                return;
            }
        };
        if &new == cur {
            return;
        }
        match conn::client(
            &new.url,
            self.config.token.as_deref(),
            self.config.tls.as_ref(),
        ) {
            Ok(c) => {
                info!(url = %new.url, epoch = new.epoch, old_url = %cur.url, old_epoch = cur.epoch, "coordinator moved or restarted: reconnecting");
                self.client = c;
                self.config.coordinator = new.url.clone();
                self.address = Some(new);
            }
            Err(e) => warn!(cause = %e, "address file names an unusable URL; keeping the old one"),
        }
    }

    async fn lease_error(&mut self, status: tonic::Status) -> Result<(), WorkerError> {
        match status.code() {
            tonic::Code::Unauthenticated => {
                Err(WorkerError::Unauthenticated(status.message().into()))
            }
            // The coordinator does not know us (e.g. it lost its worker table): register again.
            tonic::Code::NotFound => {
                warn!(
                    message = status.message(),
                    "coordinator does not know this worker; registering again"
                );
                self.session = None;
                Ok(())
            }
            _ if is_transient(&status) => self.back_off("lease", &status).await.map(|_| ()),
            _ => Err(WorkerError::Rpc(status)),
        }
    }

    /// Registers (retrying with backoff); `None` if shut down meanwhile.
    async fn register(&mut self) -> Result<Option<Session>, WorkerError> {
        loop {
            let req = pb::RegisterRequest {
                protocol_version: shearfarm_proto::PROTOCOL_VERSION,
                hostname: self.config.hostname.clone(),
                threads: self.threads as u32,
                software_version: env!("CARGO_PKG_VERSION").to_string(),
                build: shearfarm_proto::build_info::BUILD.to_string(),
                spec_schema: self
                    .config
                    .faults
                    .spec_schema
                    .unwrap_or(shearfarm_proto::build_info::SPEC_SCHEMA),
            };
            let mut client = self.client.clone();
            let mut sd = self.shutdown.clone();
            let r = tokio::select! {
                r = client.register(req) => r,
                _ = sd.reached(ShutdownLevel::Drain) => return Ok(None),
            };
            match r {
                Ok(resp) => {
                    self.contact();
                    let resp = resp.into_inner();
                    if resp.protocol_version != shearfarm_proto::PROTOCOL_VERSION {
                        return Err(WorkerError::Protocol(format!(
                            "coordinator speaks version {}, this worker {}",
                            resp.protocol_version,
                            shearfarm_proto::PROTOCOL_VERSION
                        )));
                    }
                    let heartbeat = match resp.heartbeat_interval_ms {
                        0 => Duration::from_millis((resp.lease_ttl_ms / 3).max(100)),
                        ms => Duration::from_millis(ms),
                    };
                    let batch_rows = match resp.max_batch_rows {
                        0 => self.config.batch_rows,
                        m => self.config.batch_rows.min(m as usize),
                    };
                    let s = Session {
                        worker_id: resp.worker_id,
                        heartbeat,
                        batch_rows,
                    };
                    info!(worker_id = %s.worker_id, campaign = %resp.campaign, threads = self.threads, "registered");
                    self.session = Some(s.clone());
                    return Ok(Some(s));
                }
                Err(status) => match status.code() {
                    tonic::Code::Unauthenticated => {
                        return Err(WorkerError::Unauthenticated(status.message().into()));
                    }
                    tonic::Code::FailedPrecondition => {
                        return Err(WorkerError::Protocol(status.message().into()));
                    }
                    _ if is_transient(&status) => {
                        if !self.back_off("register", &status).await? {
                            return Ok(None);
                        }
                    }
                    _ => return Err(WorkerError::Rpc(status)),
                },
            }
        }
    }

    /// Runs one granted job to its end (committed, failed, lost or abandoned).
    async fn run_grant(&mut self, session: &Session, grant: pb::JobGrant) {
        let key = match key_from_opt(grant.key) {
            Ok(k) => k,
            Err(e) => {
                warn!(cause = %e, "grant without a valid key; ignoring it (the lease will expire)");
                self.stats.jobs_lost += 1;
                return;
            }
        };
        let span = info_span!("job", job = %key, epoch = grant.epoch, attempt = grant.attempt, worker = %session.worker_id);
        let epoch = grant.epoch;
        async move {
            let spec = grant
                .spec
                .ok_or(shearfarm_proto::ProtoError::Missing {
                    field: "grant.spec",
                })
                .and_then(JobSpec::try_from);
            let spec = match spec {
                Ok(s) => Arc::new(s),
                Err(e) => {
                    // Most likely a coordinator of another build: not the job's fault.
                    self.fail(
                        session,
                        key,
                        epoch,
                        pb::FailureClass::Local,
                        format!("invalid job spec (cannot decode it on this worker): {e}"),
                    )
                    .await;
                    return;
                }
            };
            info!(rows = spec.n_rows(), "job started");
            let started = Instant::now();
            let committed_before = self.stats.jobs_committed + self.stats.jobs_duplicate;
            self.run_job(session, key, epoch, spec).await;
            if self.stats.jobs_committed + self.stats.jobs_duplicate > committed_before {
                self.timer.record(started.elapsed());
            }
            debug!(
                elapsed_ms = started.elapsed().as_millis() as u64,
                "job ended"
            );
        }
        .instrument(span)
        .await
    }

    async fn run_job(&mut self, session: &Session, key: JobKey, epoch: u64, spec: Arc<JobSpec>) {
        let progress_slot = Arc::new(Mutex::new(Arc::new(JobProgress::default())));
        let (lease_tx, mut lease_rx) = watch::channel(pb::LeaseStatus::Held);
        let heartbeat = tokio::spawn(
            heartbeat_loop(
                self.client.clone(),
                session.worker_id.clone(),
                key,
                epoch,
                session.heartbeat,
                progress_slot.clone(),
                lease_tx,
            )
            .in_current_span(),
        );
        let plan = UploadPlan {
            key,
            epoch,
            worker_id: session.worker_id.clone(),
            n_rows: spec.n_rows(),
            batch_rows: session.batch_rows,
        };
        let mut drain_deadline: Option<tokio::time::Instant> = None;
        let mut tries = 0u32;
        let mut heartbeat_alive = true;
        loop {
            tries += 1;
            let progress = Arc::new(JobProgress::default());
            *progress_slot.lock().expect("progress lock") = progress.clone();
            let (row_tx, row_rx) = tokio::sync::mpsc::channel(plan.batch_rows.max(16));
            let done = compute::spawn_job(
                &self.pool,
                spec.clone(),
                row_tx,
                progress.clone(),
                self.config.faults.clone(),
            );
            let mut client = self.client.clone();
            // Boxed so that dropping it really cancels the call before a retry.
            let mut up = Box::pin(upload::upload_job(&mut client, &plan, row_rx, done));
            let end = loop {
                let mut sd_drain = self.shutdown.clone();
                let mut sd_now = self.shutdown.clone();
                let deadline = drain_deadline;
                tokio::select! {
                    r = &mut up => break JobEnd::Upload(r),
                    r = lease_rx.changed(), if heartbeat_alive => {
                        let s = *lease_rx.borrow();
                        if r.is_err() {
                            heartbeat_alive = false;
                        } else if s != pb::LeaseStatus::Held {
                            break JobEnd::LeaseEnded(s);
                        }
                    }
                    _ = sd_drain.reached(ShutdownLevel::Drain), if deadline.is_none() => {
                        info!(grace_s = self.config.drain_grace.as_secs_f64(), "draining: finishing the current job within the grace period");
                        drain_deadline = Some(tokio::time::Instant::now() + self.config.drain_grace);
                    }
                    _ = sleep_until_opt(deadline) => break JobEnd::DrainTimeout,
                    _ = sd_now.reached(ShutdownLevel::Immediate) => break JobEnd::Immediate,
                }
            };
            // "Done" can race with our own upload's answer (the job was committed by this very
            // upload, the heartbeat got there first): once every row is sent, hear the answer.
            let end = match end {
                JobEnd::LeaseEnded(pb::LeaseStatus::Done)
                    if progress.rows_done() >= plan.n_rows =>
                {
                    match tokio::time::timeout(Duration::from_secs(5), &mut up).await {
                        Ok(r) => JobEnd::Upload(r),
                        Err(_) => JobEnd::LeaseEnded(pb::LeaseStatus::Done),
                    }
                }
                other => other,
            };
            // Dropping the upload cancels the call and stops the computation.
            progress.cancel();
            drop(up);
            match end {
                JobEnd::Upload(Ok(Committed::Committed { rows })) => {
                    info!(rows, "job committed");
                    self.local_failures = (0, String::new());
                    self.stats.jobs_committed += 1;
                    self.stats.rows_committed += rows;
                    if let Some(dir) = &self.config.write_meds {
                        self.write_meds(&spec, dir).await;
                    }
                }
                JobEnd::Upload(Ok(Committed::Duplicate)) => {
                    info!("job was already committed (duplicate upload)");
                    self.stats.jobs_duplicate += 1;
                }
                JobEnd::Upload(Err(UploadError::Compute(e @ ComputeError::Measurement { .. }))) => {
                    warn!(cause = %e, "job failed");
                    self.fail(
                        session,
                        key,
                        epoch,
                        pb::FailureClass::JobError,
                        e.to_string(),
                    )
                    .await;
                }
                JobEnd::Upload(Err(UploadError::Compute(e @ ComputeError::Local { .. }))) => {
                    warn!(cause = %e, "job failed locally (not charged to the job)");
                    self.fail(session, key, epoch, pb::FailureClass::Local, e.to_string())
                        .await;
                }
                JobEnd::Upload(Err(UploadError::Compute(ComputeError::Cancelled))) => {
                    self.abandon(
                        session,
                        key,
                        epoch,
                        "computation cancelled",
                        Duration::from_secs(2),
                    )
                    .await;
                }
                JobEnd::Upload(Err(UploadError::Rejected(status))) => {
                    warn!(code = ?status.code(), message = status.message(), "upload rejected; dropping the job");
                    self.stats.jobs_lost += 1;
                }
                JobEnd::Upload(Err(UploadError::Transient(status)))
                    if drain_deadline.is_none() && upload::retry_hint(&status).is_some() =>
                {
                    // The coordinator is at its upload limit: wait as hinted (jittered), then
                    // start over; this does not count as a failed try.
                    let hint = upload::retry_hint(&status).unwrap_or(Duration::from_secs(1));
                    let wait = hint.mul_f64(0.5) + self.backoff.next_delay().min(hint);
                    self.stats.uploads_deferred += 1;
                    debug!(
                        wait_ms = wait.as_millis() as u64,
                        "coordinator busy; upload deferred"
                    );
                    tries -= 1;
                    if self.sleep(wait).await {
                        continue;
                    }
                    self.abandon(
                        session,
                        key,
                        epoch,
                        "worker shutting down",
                        Duration::from_secs(5),
                    )
                    .await;
                }
                JobEnd::Upload(Err(UploadError::Transient(status))) => {
                    if tries < self.config.max_upload_tries
                        && drain_deadline.is_none()
                        && self.back_off("upload", &status).await.unwrap_or(false)
                    {
                        continue;
                    }
                    warn!(tries, "upload failed repeatedly; giving the job back");
                    self.abandon(session, key, epoch, "upload failed", Duration::from_secs(2))
                        .await;
                }
                JobEnd::LeaseEnded(status) => {
                    warn!(?status, "lease ended; stopping the job");
                    self.stats.jobs_lost += 1;
                }
                JobEnd::DrainTimeout => {
                    self.abandon(
                        session,
                        key,
                        epoch,
                        "worker shutting down",
                        Duration::from_secs(5),
                    )
                    .await;
                }
                JobEnd::Immediate => {
                    self.abandon(
                        session,
                        key,
                        epoch,
                        "worker stopped",
                        Duration::from_secs(1),
                    )
                    .await;
                }
            }
            break;
        }
        heartbeat.abort();
    }

    /// `--write-meds`: writes the committed job's region as MEDS files, one per variant, on
    /// the compute pool. A failure is logged and changes nothing else (the rows are committed).
    async fn write_meds(&self, spec: &Arc<JobSpec>, dir: &std::path::Path) {
        if spec.meds.is_some() {
            return; // the job read MEDS files: nothing simulated to write
        }
        let (tx, rx) = tokio::sync::oneshot::channel();
        let (spec, dir) = (spec.clone(), dir.to_path_buf());
        self.pool.spawn(move || {
            let out: Vec<_> = (0..spec.variants.len())
                .map(|v| shearfarm::meds::region::write_region(&spec, v, &dir))
                .collect();
            let _ = tx.send(out);
        });
        match rx.await {
            Ok(results) => {
                for r in results {
                    match r {
                        Ok(paths) => {
                            for p in paths {
                                info!(file = %p.display(), "wrote MEDS file");
                            }
                        }
                        Err(e) => warn!(cause = %e, "writing the MEDS file failed"),
                    }
                }
            }
            Err(_) => warn!("writing the MEDS files was interrupted"),
        }
    }

    async fn fail(
        &mut self,
        session: &Session,
        key: JobKey,
        epoch: u64,
        class: pb::FailureClass,
        message: String,
    ) {
        self.stats.jobs_failed += 1;
        if class == pb::FailureClass::Local {
            self.local_failures.0 += 1;
            self.local_failures.1 = message.clone();
        }
        let req = pb::FailRequest {
            worker_id: session.worker_id.clone(),
            key: Some(key.into()),
            epoch,
            class: class as i32,
            message,
        };
        for _ in 0..5 {
            let mut client = self.client.clone();
            match tokio::time::timeout(Duration::from_secs(10), client.fail(req.clone())).await {
                Ok(Ok(resp)) => {
                    self.contact();
                    let state = pb::JobState::try_from(resp.into_inner().state)
                        .unwrap_or(pb::JobState::Unspecified);
                    info!(?state, "failure reported");
                    return;
                }
                Ok(Err(status)) if !is_transient(&status) => {
                    warn!(code = ?status.code(), message = status.message(), "failure report rejected");
                    return;
                }
                Ok(Err(status)) => {
                    if !self.back_off("fail", &status).await.unwrap_or(false) {
                        return;
                    }
                }
                Err(_) => {
                    if !self
                        .back_off("fail", &tonic::Status::deadline_exceeded("fail timed out"))
                        .await
                        .unwrap_or(false)
                    {
                        return;
                    }
                }
            }
        }
        warn!("could not report the failure; the lease will expire");
    }

    /// Gives a job back, best effort within `limit` (the lease expires anyway otherwise).
    async fn abandon(
        &mut self,
        session: &Session,
        key: JobKey,
        epoch: u64,
        reason: &str,
        limit: Duration,
    ) {
        self.stats.jobs_abandoned += 1;
        let req = pb::AbandonRequest {
            worker_id: session.worker_id.clone(),
            key: Some(key.into()),
            epoch,
            reason: reason.to_string(),
        };
        let mut client = self.client.clone();
        match tokio::time::timeout(limit, client.abandon(req)).await {
            Ok(Ok(_)) => info!(reason, "job abandoned"),
            Ok(Err(status)) => {
                warn!(code = ?status.code(), message = status.message(), "abandon failed; the lease will expire")
            }
            Err(_) => warn!("abandon timed out; the lease will expire"),
        }
    }
}

async fn sleep_until_opt(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

/// Heartbeats one held lease until aborted, or until the coordinator says it is no longer held
/// (then publishes the status and returns).
async fn heartbeat_loop(
    mut client: Client,
    worker_id: String,
    key: JobKey,
    epoch: u64,
    interval: Duration,
    progress: Arc<Mutex<Arc<JobProgress>>>,
    status_tx: watch::Sender<pb::LeaseStatus>,
) {
    let mut ticker = tokio::time::interval(interval);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ticker.tick().await; // the first tick is immediate: the grant itself is fresh
    loop {
        ticker.tick().await;
        let rows_done = progress.lock().map(|p| p.rows_done()).unwrap_or(0);
        let req = pb::HeartbeatRequest {
            worker_id: worker_id.clone(),
            key: Some(key.into()),
            epoch,
            rows_done,
        };
        match tokio::time::timeout(interval.max(Duration::from_secs(1)), client.heartbeat(req))
            .await
        {
            Ok(Ok(resp)) => {
                let s = pb::LeaseStatus::try_from(resp.into_inner().status)
                    .unwrap_or(pb::LeaseStatus::Unspecified);
                match s {
                    pb::LeaseStatus::Held | pb::LeaseStatus::Unspecified => {}
                    other => {
                        let _ = status_tx.send(other);
                        return;
                    }
                }
            }
            // A stale epoch is a lost lease.
            Ok(Err(status)) if status.code() == tonic::Code::FailedPrecondition => {
                debug!(
                    message = status.message(),
                    "heartbeat: lease no longer held"
                );
                let _ = status_tx.send(pb::LeaseStatus::Lost);
                return;
            }
            Ok(Err(status)) => {
                debug!(code = ?status.code(), message = status.message(), "heartbeat failed")
            }
            Err(_) => debug!("heartbeat timed out"),
        }
    }
}
