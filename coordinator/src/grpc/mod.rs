//! The gRPC adapter: [`Coordinator`] holds the shared state and implements the generated
//! `Worker` and `Campaign` services as thin handlers — decode, lock the [`JobBook`], call the
//! state machine, persist (sled writes are synchronous, nothing awaits under the lock), reply.
//! Errors become `Status` through the one `From<CoordinatorError>` impl.
//!
//! Background tasks ([`Coordinator::spawn_background`]): the lease reaper, the aggregator
//! (folds committed jobs, writes the final summary) and the live estimator.

mod campaign;
pub mod commit;
pub mod storage;
pub mod worker;

use crate::aggregate::{self, Aggregator};
use crate::book::{JobBook, JobRecord, StateCounts};
use crate::campaign::ResolvedCampaign;
use crate::error::{CoordinatorError, Result};
use crate::outputs::{self, Summary};
use crate::rowfile;
use crate::store::JobStore;
use shearfarm_proto::JobKey;
use shearfarm_proto::pb;
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::sync::{Notify, mpsc, watch};

/// Default longest wait for the header of an upload stream, ms.
pub const DEFAULT_UPLOAD_HEADER_WAIT_MS: u64 = 10_000;

/// Seed of the live Poisson bootstrap (derived from the campaign seed).
pub fn live_seed(campaign_seed: u64) -> u64 {
    campaign_seed ^ 0x5EED_0000_11FE
}

/// Current time, Unix ms (the only clock the coordinator uses for leases).
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// What the coordinator knows about a worker (in memory only: workers re-appear by calling).
#[derive(Clone, Debug)]
pub struct WorkerInfo {
    /// Host name sent at registration ("?" for a worker known only from later calls).
    pub hostname: String,
    /// Threads it reported.
    pub threads: u32,
    /// Last call.
    pub last_seen: Instant,
    /// Jobs it committed since this coordinator started.
    pub jobs_done: u64,
    /// Build identity sent at registration (empty: unknown, e.g. known only from later calls
    /// after a coordinator restart, or a worker older than the field). Row provenance.
    pub build: String,
    /// "local" failures reported since its last commit (see [`MAX_LOCAL_FAILURES`]).
    pub local_failures: u32,
}

/// A worker that reported this many "local" failures in a row gets no more leases (it would
/// only spin through the queue): FAILED_PRECONDITION until it commits or registers again.
pub const MAX_LOCAL_FAILURES: u32 = 5;

/// Messages to the aggregator task.
#[derive(Debug)]
pub(crate) enum AggMsg {
    /// A job was committed; fold its row file.
    Committed(JobKey, PathBuf),
    /// The book may have finished (fail, cancel, startup): write the summary if so.
    CheckFinished,
}

/// Locks a std mutex, continuing after a panic elsewhere (every critical section leaves the
/// data consistent between statements that can panic).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// State shared by all handlers and background tasks.
pub struct Shared {
    /// The campaign.
    pub campaign: ResolvedCampaign,
    /// The campaign file text.
    pub campaign_toml: String,
    /// Output directory.
    pub out_dir: PathBuf,
    /// Row files directory (`<out>/rows`).
    pub rows_dir: PathBuf,
    /// Persistent state.
    pub store: Arc<dyn JobStore>,
    /// The group-commit queue of uploads' commits ([`commit`]).
    pub commits: commit::GroupCommit,
    /// The job state machine. A std mutex: sections are short and never span an `.await`.
    pub book: Mutex<JobBook>,
    /// Known workers.
    pub workers: Mutex<HashMap<String, WorkerInfo>>,
    /// Running estimators.
    pub agg: Mutex<Aggregator>,
    /// The final summary once written.
    pub summary: Mutex<Option<Summary>>,
    /// Woken when a job becomes pending or the campaign finishes (long-polling leases wait on it).
    pub jobs_changed: Notify,
    /// Bumped on every state change (progress watchers).
    pub version: watch::Sender<u64>,
    /// True once shutdown started (ends watch streams and long polls).
    pub shutting_down: watch::Sender<bool>,
    /// True once the final summary is written for a finished campaign.
    pub finished: watch::Sender<bool>,
    pub(crate) agg_tx: mpsc::UnboundedSender<AggMsg>,
    agg_rx: Mutex<Option<mpsc::UnboundedReceiver<AggMsg>>>,
    /// Rows committed (including those restored at startup).
    pub rows_committed: AtomicU64,
    rate: Mutex<VecDeque<(Instant, u64)>>,
    /// When this coordinator started.
    pub started: Instant,
    /// Event counters and the upload gate (`/metrics`).
    pub metrics: crate::metrics::Metrics,
    /// Bumped whenever a settled campaign is reopened (RetryFailed, a corrupt row file
    /// requeued): the aggregator finalises each settlement once.
    pub reopened: AtomicU64,
    /// Times the final summary was attempted (tests and logs).
    pub finalize_attempts: AtomicU64,
    /// Times writing the final summary failed (it is retried).
    pub finalize_failures: AtomicU64,
    /// Longest wait for an upload's header, ms ([`DEFAULT_UPLOAD_HEADER_WAIT_MS`]).
    pub upload_header_wait_ms: AtomicU64,
    /// The job-spec schema workers must announce at Register
    /// (`shearfarm_proto::build_info::SPEC_SCHEMA`; tests change it to play another build).
    pub expected_spec_schema: std::sync::atomic::AtomicU32,
    /// The storage fault in progress (see [`storage`]): no leases, no uploads, NOT_SERVING.
    pub storage_fault: watch::Sender<Option<storage::StorageFault>>,
    /// Period of the storage probe while a fault lasts, ms
    /// ([`storage::DEFAULT_STORAGE_PROBE_MS`]).
    pub storage_probe_ms: AtomicU64,
    boot_tag: u32,
    worker_seq: AtomicU64,
}

/// The coordinator: cheap to clone, implements both services.
#[derive(Clone)]
pub struct Coordinator {
    /// Shared state.
    pub shared: Arc<Shared>,
}

impl Coordinator {
    /// Builds a coordinator around restored state (see `startup::open_state`).
    pub(crate) fn new(
        campaign: ResolvedCampaign,
        campaign_toml: String,
        out_dir: PathBuf,
        store: Arc<dyn JobStore>,
        book: JobBook,
    ) -> Coordinator {
        let (agg_tx, agg_rx) = mpsc::unbounded_channel();
        let rows_committed = book.records().map(|r| r.rows).sum();
        let o = &campaign.campaign.output;
        let agg = Aggregator::new(
            &campaign.variants,
            o.live_replicates,
            live_seed(campaign.campaign.seed),
        );
        let boot_tag = (now_ms() as u64 ^ std::process::id() as u64)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15) as u32;
        let shared = Shared {
            rows_dir: out_dir.join("rows"),
            out_dir,
            campaign,
            campaign_toml,
            store,
            commits: Default::default(),
            book: Mutex::new(book),
            workers: Mutex::new(HashMap::new()),
            agg: Mutex::new(agg),
            summary: Mutex::new(None),
            jobs_changed: Notify::new(),
            version: watch::Sender::new(0),
            shutting_down: watch::Sender::new(false),
            finished: watch::Sender::new(false),
            agg_tx,
            agg_rx: Mutex::new(Some(agg_rx)),
            rows_committed: AtomicU64::new(rows_committed),
            // The start is the rate's first anchor (see `rows_per_second`).
            rate: Mutex::new(VecDeque::from([(Instant::now(), rows_committed)])),
            started: Instant::now(),
            metrics: Default::default(),
            reopened: AtomicU64::new(0),
            finalize_attempts: AtomicU64::new(0),
            finalize_failures: AtomicU64::new(0),
            upload_header_wait_ms: AtomicU64::new(DEFAULT_UPLOAD_HEADER_WAIT_MS),
            expected_spec_schema: std::sync::atomic::AtomicU32::new(
                shearfarm_proto::build_info::SPEC_SCHEMA,
            ),
            storage_fault: watch::Sender::new(None),
            storage_probe_ms: AtomicU64::new(storage::DEFAULT_STORAGE_PROBE_MS),
            boot_tag,
            worker_seq: AtomicU64::new(0),
        };
        Coordinator {
            shared: Arc::new(shared),
        }
    }

    /// A new worker id, unique across coordinator restarts (boot tag + sequence).
    pub(crate) fn new_worker_id(&self) -> String {
        let n = self.shared.worker_seq.fetch_add(1, Ordering::Relaxed) + 1;
        format!("w{:08x}-{n}", self.shared.boot_tag)
    }

    /// Marks a worker alive (registering it implicitly if unknown, e.g. after a restart).
    pub(crate) fn touch(&self, worker: &str) {
        let mut w = lock(&self.shared.workers);
        w.entry(worker.to_owned())
            .or_insert_with(|| WorkerInfo {
                hostname: "?".into(),
                threads: 0,
                last_seen: Instant::now(),
                jobs_done: 0,
                build: String::new(),
                local_failures: 0,
            })
            .last_seen = Instant::now();
    }

    /// The build a worker registered with (empty when unknown): for row provenance.
    pub fn worker_build(&self, worker: &str) -> String {
        lock(&self.shared.workers)
            .get(worker)
            .map(|w| w.build.clone())
            .unwrap_or_default()
    }

    /// Persists changed records while the book lock is held (keeps store order = book order).
    pub(crate) fn persist(&self, recs: &[JobRecord]) -> Result<()> {
        if !recs.is_empty()
            && let Err(e) = self.shared.store.put_jobs(recs)
        {
            let e = CoordinatorError::from(e);
            self.note_storage_error("saving job records", &e);
            return Err(e);
        }
        Ok(())
    }

    /// Signals watchers that something changed.
    pub(crate) fn bump(&self) {
        self.shared.version.send_modify(|v| *v += 1);
    }

    /// Wakes long-polling leases.
    pub(crate) fn wake_leasers(&self) {
        self.shared.jobs_changed.notify_waiters();
    }

    /// Expires overdue leases now; returns how many.
    pub fn expire_now(&self) -> Result<usize> {
        // Nobody can upload during a storage fault: no lease is lost for it (the fault's end
        // renews every lease).
        if self.storage_fault().is_some() {
            return Ok(0);
        }
        let now = now_ms();
        let (n, finished) = {
            let mut book = lock(&self.shared.book);
            let expired = book.expire(now);
            self.persist(&expired)?;
            for r in &expired {
                tracing::warn!(job = %r.key(), worker = r.worker.as_deref().unwrap_or("?"), epoch = r.epoch, state = ?r.state, "lease expired");
            }
            (expired.len(), book.is_finished())
        };
        if n > 0 {
            self.shared
                .metrics
                .lease_expired
                .fetch_add(n as u64, Ordering::Relaxed);
            self.wake_leasers();
            self.bump();
            if finished {
                let _ = self.shared.agg_tx.send(AggMsg::CheckFinished);
            }
        }
        Ok(n)
    }

    pub(crate) fn record_commit(&self, rows: u64) {
        let total = self
            .shared
            .rows_committed
            .fetch_add(rows, Ordering::Relaxed)
            + rows;
        let mut w = lock(&self.shared.rate);
        let now = Instant::now();
        w.push_back((now, total));
        // Keep one anchor at least a minute old (or the start), so that sparse commits (HLIS
        // jobs take minutes) are not read as a burst.
        while w.len() > 2 && now.duration_since(w[1].0) > Duration::from_secs(60) {
            w.pop_front();
        }
    }

    /// Rows per second from the oldest anchor kept (about a minute ago, or the coordinator's
    /// start) to now (0 before the first commit). Measured to now rather than to the last
    /// commit: two commits a second apart after minutes of work are not a rate of a job per
    /// second (the ETA of slow HLIS jobs read seconds while they took minutes).
    pub fn rows_per_second(&self) -> f64 {
        let w = lock(&self.shared.rate);
        match (w.front(), w.back()) {
            (Some(a), Some(b)) if b.1 > a.1 => {
                let dt = a.0.elapsed().as_secs_f64();
                if dt > 0.0 {
                    (b.1 - a.1) as f64 / dt
                } else {
                    0.0
                }
            }
            _ => 0.0,
        }
    }

    /// Job counts.
    pub fn counts(&self) -> StateCounts {
        lock(&self.shared.book).counts()
    }

    /// Starts the reaper, aggregator and live-estimator tasks (once). They stop at shutdown.
    pub fn spawn_background(&self) {
        let Some(rx) = lock(&self.shared.agg_rx).take() else {
            return;
        };
        let c = self.clone();
        tokio::spawn(async move { c.aggregator_task(rx).await });
        let c = self.clone();
        tokio::spawn(async move { c.reaper_task().await });
        let c = self.clone();
        tokio::spawn(async move { c.storage_probe_task().await });
        // Fold everything committed before a restart, then check for completion.
        let results = self.shared.store.results().unwrap_or_default();
        for r in results {
            let _ = self.shared.agg_tx.send(AggMsg::Committed(
                r.key(),
                self.shared.rows_dir.join(&r.file),
            ));
        }
        let _ = self.shared.agg_tx.send(AggMsg::CheckFinished);
    }

    async fn reaper_task(self) {
        let ttl = self.shared.campaign.campaign.lease.ttl_s;
        let period = Duration::from_secs_f64((ttl / 4.0).clamp(0.05, 1.0));
        let mut stop = self.shared.shutting_down.subscribe();
        loop {
            tokio::select! {
                _ = tokio::time::sleep(period) => {}
                _ = stop.wait_for(|s| *s) => return,
            }
            if let Err(e) = self.expire_now() {
                tracing::error!(cause = %e, "expiring leases failed");
            }
        }
    }

    async fn aggregator_task(self, mut rx: mpsc::UnboundedReceiver<AggMsg>) {
        // The settlement (generation of `reopened`) the summary was last written for: a
        // RetryFailed or a requeued corrupt file reopens the campaign, and a failed finalize
        // leaves it unwritten, so the next settlement is finalised whatever its done count.
        let mut finalized_gen: Option<u64> = None;
        let mut retry_delay = Duration::from_millis(500);
        // Jobs whose rows could not be folded (logged): they must not block the summary.
        let mut unfoldable: std::collections::HashSet<JobKey> = Default::default();
        // Ends with the server: otherwise this task (whose sender lives in the shared state)
        // would keep the state, and the sled directory's lock, alive after `serve` returns.
        // Commits not folded yet are durable and are folded again on the next start.
        let mut stop = self.shared.shutting_down.subscribe();
        loop {
            let msg = tokio::select! {
                m = rx.recv() => match m {
                    Some(m) => m,
                    None => break,
                },
                _ = stop.wait_for(|s| *s) => break,
            };
            match msg {
                AggMsg::Committed(key, path) => {
                    let shared = self.shared.clone();
                    let res = tokio::task::spawn_blocking(move || {
                        // Read outside the lock; fold under it (CPU only).
                        if lock(&shared.agg).has(key) {
                            return Ok(false);
                        }
                        let (_, rows) = rowfile::read_all(&path)?;
                        // A job that completes its region: the region's other realisations
                        // are read back from their files (the aggregator keeps only paths).
                        let files = lock(&shared.agg).files_completing(key);
                        let others = aggregate::read_rows(&files)
                            .inspect_err(|(k, e)| {
                                tracing::warn!(job = %k, cause = %e, "rereading a committed row file for the live estimate failed; its region stays out of the live estimate");
                            })
                            .ok();
                        Ok::<_, CoordinatorError>(
                            lock(&shared.agg).fold_committed(key, &path, &rows, others),
                        )
                    })
                    .await;
                    match res {
                        Ok(Ok(_)) => {
                            unfoldable.remove(&key);
                        }
                        Ok(Err(e)) => {
                            unfoldable.insert(key);
                            tracing::error!(job = %key, cause = %e, "folding committed rows failed")
                        }
                        Err(e) => {
                            unfoldable.insert(key);
                            tracing::error!(job = %key, cause = %e, "aggregation task panicked")
                        }
                    }
                }
                AggMsg::CheckFinished => {}
            }
            // Finalise when every job is settled and every committed job folded.
            let (finished, counts) = {
                let b = lock(&self.shared.book);
                (b.is_finished(), b.counts())
            };
            let gen_now = self.shared.reopened.load(Ordering::Acquire);
            let folded = {
                let agg = lock(&self.shared.agg);
                agg.jobs_folded() as u64
                    + unfoldable.iter().filter(|k| !agg.has(**k)).count() as u64
            };
            if finished && folded >= counts.done && finalized_gen != Some(gen_now) && rx.is_empty()
            {
                self.shared
                    .finalize_attempts
                    .fetch_add(1, Ordering::Relaxed);
                match self.finalize(counts).await {
                    Ok(true) => {
                        finalized_gen = Some(gen_now);
                        retry_delay = Duration::from_millis(500);
                    }
                    Ok(false) => {
                        // Corrupt row files were requeued: the campaign is open again.
                        unfoldable.clear();
                    }
                    Err(e) => {
                        self.shared
                            .finalize_failures
                            .fetch_add(1, Ordering::Relaxed);
                        tracing::error!(cause = %e, retry_in_s = retry_delay.as_secs_f64(), "writing the final summary failed; will retry");
                        let tx = self.shared.agg_tx.clone();
                        let d = retry_delay;
                        tokio::spawn(async move {
                            tokio::time::sleep(d).await;
                            let _ = tx.send(AggMsg::CheckFinished);
                        });
                        retry_delay = (retry_delay * 2).min(Duration::from_secs(30));
                    }
                }
            }
        }
    }

    /// Final estimate from the committed row files (see [`aggregate::final_estimates`]),
    /// `summary.json` + `summary.md`, then marks the campaign finished (`Ok(true)`). Every
    /// row file is verified (header, length, digest) first; a file that fails is moved to
    /// `rows/rejected/` and its job requeued ([`Coordinator::requeue_lost_results`]), and no
    /// summary is written while the campaign is open again (`Ok(false)`): a summary never
    /// claims rows it could not read.
    async fn finalize(&self, counts: StateCounts) -> Result<bool> {
        let rc = &self.shared.campaign;
        let fs = crate::batch::final_settings(rc);
        let keys: Vec<JobKey> = lock(&self.shared.book)
            .records()
            .filter(|r| r.state == crate::book::JobState::Done)
            .map(|r| JobKey {
                region: r.region,
                realisation: r.realisation,
            })
            .collect();
        tracing::info!(
            replicates = fs.replicates,
            jobs = keys.len(),
            "campaign settled: computing the final estimate from the row files"
        );
        let (variants, rows_dir) = (rc.variants.clone(), self.shared.rows_dir.clone());
        let report = tokio::task::spawn_blocking(move || {
            aggregate::final_estimates(&variants, &rows_dir, &keys, fs)
        })
        .await
        .map_err(|e| CoordinatorError::Task(e.to_string()))?;
        let mut counts = counts;
        if !report.unreadable.is_empty() {
            let lost: Vec<(JobKey, String)> = report
                .unreadable
                .iter()
                .map(|(k, e)| (*k, e.to_string()))
                .collect();
            self.requeue_lost_results(&lost)?;
            let b = lock(&self.shared.book);
            if !b.is_finished() {
                return Ok(false);
            }
            // Every such job failed permanently (lost too often): the summary reports them as
            // failed jobs and is computed without them.
            counts = b.counts();
        }
        let jobs = (counts.total(), counts.done, counts.failed);
        // The one summary constructor of both modes (batch `finalize` gives the same bytes).
        let summary = crate::batch::final_summary(rc, &report, jobs, counts.cancelled == 0);
        let dir = self.shared.out_dir.clone();
        let (s2, rc) = (summary.clone(), self.shared.campaign.clone());
        tokio::task::spawn_blocking(move || outputs::write_outputs(&dir, &s2, &rc))
            .await
            .map_err(|e| CoordinatorError::Task(e.to_string()))??;
        tracing::info!(dir = %self.shared.out_dir.display(), "wrote summary.json and summary.md");
        *lock(&self.shared.summary) = Some(summary);
        self.shared.finished.send_replace(true);
        // Long-polling workers learn at once that the campaign is finished.
        self.wake_leasers();
        self.bump();
        Ok(true)
    }

    /// Committed jobs whose row files are missing or corrupt: each file is moved to
    /// `rows/rejected/` (kept for inspection), its result entry removed and the job requeued
    /// (or failed after `lease.max_worker_lost` such losses), durably. Returns the records.
    pub fn requeue_lost_results(&self, lost: &[(JobKey, String)]) -> Result<Vec<JobRecord>> {
        let mut out = Vec::new();
        for (key, reason) in lost {
            let path = rowfile::path_for(&self.shared.rows_dir, *key);
            crate::startup::move_aside(&self.shared.rows_dir, &path, "rejected");
            let rec = {
                let mut book = lock(&self.shared.book);
                let rows = book.get(*key).map_or(0, |r| r.rows);
                let rec = match book.requeue_lost_result(*key, reason) {
                    Ok(r) => r,
                    Err(e) => {
                        tracing::warn!(job = %key, cause = %e, "lost result not requeued");
                        continue;
                    }
                };
                if let Err(e) = self.shared.store.uncommit(&rec) {
                    let e = CoordinatorError::from(e);
                    self.note_storage_error("requeueing a lost result", &e);
                    return Err(e);
                }
                if let Err(e) = rowfile::append_commit_log(
                    &self.shared.rows_dir,
                    &rowfile::file_name(*key),
                    false,
                ) {
                    tracing::warn!(cause = %e, "appending to the commit log failed");
                }
                self.shared.rows_committed.fetch_sub(
                    rows.min(self.shared.rows_committed.load(Ordering::Relaxed)),
                    Ordering::Relaxed,
                );
                rec
            };
            tracing::error!(job = %key, cause = %reason, state = ?rec.state, "committed row file is missing or corrupt: moved to rows/rejected, the job runs again");
            out.push(rec);
        }
        if !out.is_empty() {
            self.shared.reopened.fetch_add(1, Ordering::AcqRel);
            self.wake_leasers();
            self.bump();
        }
        Ok(out)
    }

    /// A progress snapshot.
    pub fn progress(&self) -> pb::Progress {
        let s = &self.shared;
        let (counts, held) = {
            let b = lock(&s.book);
            let mut held: HashMap<String, u32> = HashMap::new();
            for r in b.leased_records() {
                if let Some(w) = &r.worker {
                    *held.entry(w.clone()).or_default() += 1;
                }
            }
            (b.counts(), held)
        };
        let rows_committed = s.rows_committed.load(Ordering::Relaxed);
        let rows_total = counts.total() * s.campaign.rows_per_job();
        let rate = self.rows_per_second();
        let remaining_rows = (counts.pending + counts.leased) * s.campaign.rows_per_job();
        let eta = if remaining_rows == 0 {
            0.0
        } else if rate > 0.0 {
            remaining_rows as f64 / rate
        } else {
            -1.0
        };
        let mut workers: Vec<pb::WorkerStatus> = lock(&s.workers)
            .iter()
            .map(|(id, w)| pb::WorkerStatus {
                worker_id: id.clone(),
                hostname: w.hostname.clone(),
                last_seen_age_s: w.last_seen.elapsed().as_secs_f64(),
                jobs_held: held.get(id).copied().unwrap_or(0),
                jobs_done: w.jobs_done,
                threads: w.threads,
            })
            .collect();
        workers.sort_by(|a, b| a.worker_id.cmp(&b.worker_id));
        // Complete regions and job notes of the live estimate (see aggregate.rs).
        let (regions_complete, jobs_with_notes, job_notes) = {
            let agg = lock(&s.agg);
            let notes = agg.notes();
            let first = notes.iter().take(5);
            let first = first.map(|(k, n)| format!("{}/{}: {n}", k.region, k.realisation));
            (agg.regions_complete(), notes.len() as u64, first.collect())
        };
        let variants = {
            let agg = lock(&s.agg);
            agg.variants
                .iter()
                .zip(agg.live())
                .map(|(v, l)| {
                    let mut p = pb::VariantProgress {
                        name: v.name.clone(),
                        ..Default::default()
                    };
                    if let Some(b) = l {
                        p.has_estimate = true;
                        p.n_objects = b.n_objects;
                        (p.m1, p.m1_err, p.m2, p.m2_err) = (b.m1, b.m1_err, b.m2, b.m2_err);
                        (p.c1, p.c1_err, p.c2, p.c2_err) = (b.c1, b.c1_err, b.c2, b.c2_err);
                    }
                    p
                })
                .collect()
        };
        let nv = s.campaign.variants.len().max(1) as u64;
        pb::Progress {
            campaign: s.campaign.campaign.name.clone(),
            jobs_total: counts.total(),
            jobs_pending: counts.pending,
            jobs_leased: counts.leased,
            jobs_done: counts.done,
            jobs_failed: counts.failed,
            jobs_cancelled: counts.cancelled,
            objects_committed: rows_committed / nv,
            rows_committed,
            rows_total,
            rows_per_second: rate,
            eta_seconds: eta,
            elapsed_seconds: s.started.elapsed().as_secs_f64(),
            workers,
            variants,
            finished: counts.pending == 0 && counts.leased == 0,
            now_unix_ms: now_ms(),
            regions_complete,
            regions_total: s.campaign.regions.len() as u64,
            job_notes,
            jobs_with_notes,
            storage_fault: self
                .storage_fault()
                .map(|f| f.message())
                .unwrap_or_default(),
        }
    }
}

#[cfg(test)]
mod fault_tests;
#[cfg(test)]
mod register_tests;
#[cfg(test)]
mod storage_tests;
#[cfg(test)]
mod stream_tests;
#[cfg(test)]
mod test_support;
#[cfg(test)]
mod tests;
