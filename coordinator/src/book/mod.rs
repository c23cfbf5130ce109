//! The job state machine: pure, synchronous, time injected (Unix ms), no I/O.
//!
//! ```text
//!            lease                    commit
//!  Pending ─────────▶ Leased ───────────────────▶ Done
//!     ▲  ▲              │ │
//!     │  └──────────────┘ │ abandon / worker error (no charge)
//!     │    expire (lost)  │ job error (charged; Failed after max_attempts)
//!     └───────────────────┘ ──────────────────────▶ Failed ──retry_failed──▶ Pending
//!  cancel: Pending/Leased ─▶ Cancelled
//! ```
//!
//! Every grant increments the job's lease epoch (the fencing token). Calls about a lease carry
//! (worker, key, epoch) and are refused when the epoch is not the job's latest. An upload whose
//! lease expired is still accepted while nobody else has been granted the job (the result is
//! identical: jobs are deterministic). Mutating methods return the changed records so the
//! caller can persist them; the book itself never touches the store.

mod grant;
mod recovery;

use shearfarm_proto::JobKey;
use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// State of one job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Waiting for a worker.
    Pending,
    /// Leased to a worker until its deadline.
    Leased,
    /// Rows committed.
    Done,
    /// Failed permanently (job errors or lost leases beyond the limits).
    Failed,
    /// Cancelled by a user.
    Cancelled,
}

/// The persisted record of one job.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JobRecord {
    /// Region.
    pub region: u64,
    /// Realisation.
    pub realisation: u8,
    /// Current state.
    pub state: JobState,
    /// Latest lease epoch granted (0 = never leased).
    pub epoch: u64,
    /// Holder of the lease (Leased) or the last holder.
    pub worker: Option<String>,
    /// Lease deadline, Unix ms (meaningful when Leased).
    pub deadline_ms: i64,
    /// Charged failures (job errors).
    pub failures: u32,
    /// Lost leases (worker died).
    pub lost: u32,
    /// Abandons and worker errors (no charge).
    pub requeues: u32,
    /// Last error message (job error, worker error, lost lease).
    pub last_error: Option<String>,
    /// Rows committed (Done).
    pub rows: u64,
}

impl JobRecord {
    /// A fresh pending record.
    pub fn new(key: JobKey) -> Self {
        JobRecord {
            region: key.region,
            realisation: key.realisation,
            state: JobState::Pending,
            epoch: 0,
            worker: None,
            deadline_ms: 0,
            failures: 0,
            lost: 0,
            requeues: 0,
            last_error: None,
            rows: 0,
        }
    }

    /// The job's key.
    pub fn key(&self) -> JobKey {
        JobKey {
            region: self.region,
            realisation: self.realisation,
        }
    }

    /// 1-based attempt number of the current or next grant (charged failures + 1).
    pub fn attempt(&self) -> u32 {
        self.failures + 1
    }
}

/// Limits and timing of leases.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LeasePolicy {
    /// Lease time-to-live, ms.
    pub ttl_ms: i64,
    /// Job errors before Failed.
    pub max_attempts: u32,
    /// Lost leases before Failed.
    pub max_lost: u32,
    /// A heartbeat extends the lease only if rows done advanced within this long, ms (0: off).
    pub stall_ms: i64,
    /// Wall-time limit of one grant, ms: no extension past it (0: none).
    pub max_job_ms: i64,
}

/// A granted lease.
#[derive(Clone, Debug, PartialEq)]
pub struct Grant {
    /// The job.
    pub key: JobKey,
    /// 1-based attempt.
    pub attempt: u32,
    /// Lease epoch.
    pub epoch: u64,
    /// Deadline, Unix ms.
    pub deadline_ms: i64,
}

/// Why a lease-bound call was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BookError {
    /// No such job in the campaign.
    #[error("job {key} is not part of this campaign")]
    UnknownJob {
        /// The key.
        key: JobKey,
    },
    /// The epoch is not the job's latest (the job was re-leased), or was never granted.
    #[error("stale lease epoch {epoch} for job {key} (current {current})")]
    StaleEpoch {
        /// The key.
        key: JobKey,
        /// Epoch sent.
        epoch: u64,
        /// The job's latest epoch.
        current: u64,
    },
    /// The caller is not the worker the lease was granted to.
    #[error("job {key} epoch {epoch} is not held by worker {worker}")]
    NotHolder {
        /// The key.
        key: JobKey,
        /// Epoch sent.
        epoch: u64,
        /// Caller.
        worker: String,
    },
    /// The job is in a state where the call makes no sense (Failed, Cancelled, Done...).
    #[error("job {key} is {state:?}")]
    WrongState {
        /// The key.
        key: JobKey,
        /// Its state.
        state: JobState,
    },
    /// Another upload for this job is being received or committed.
    #[error("an upload for job {key} is already in progress")]
    UploadInProgress {
        /// The key.
        key: JobKey,
    },
    /// The job's upload passed its checks and is being committed: it cannot be abandoned or
    /// failed any more (it will be Done in a moment).
    #[error("job {key} is being committed; it cannot be abandoned or failed")]
    CommitInProgress {
        /// The key.
        key: JobKey,
    },
}

/// Outcome of a heartbeat.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeartbeatOutcome {
    /// Still held; new deadline (Unix ms).
    Held(i64),
    /// Lost (re-leased, failed, or never held).
    Lost,
    /// Campaign cancelled.
    Cancelled,
    /// Already committed.
    Done,
}

/// What an upload may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UploadCheck {
    /// Accept the rows.
    Accept,
    /// The job is already committed: acknowledge as duplicate, store nothing.
    Duplicate,
}

/// Class of a reported failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailureKind {
    /// The job itself failed: charged.
    JobError,
    /// The worker's environment failed: requeued without charge.
    WorkerError,
    /// Something local to the worker failed before the job ran (spec does not decode, input
    /// file cannot be opened): requeued at the back without charge, so another worker takes
    /// it first.
    Local,
}

/// Jobs per state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StateCounts {
    /// Pending.
    pub pending: u64,
    /// Leased.
    pub leased: u64,
    /// Done.
    pub done: u64,
    /// Failed.
    pub failed: u64,
    /// Cancelled.
    pub cancelled: u64,
}

impl StateCounts {
    /// All jobs.
    pub fn total(&self) -> u64 {
        self.pending + self.leased + self.done + self.failed + self.cancelled
    }
}

/// `epoch` is the job's current lease epoch (0 is never valid) and `worker` holds it.
fn check_holder(e: &Entry, key: JobKey, worker: &str, epoch: u64) -> Result<(), BookError> {
    if epoch == 0 || epoch != e.rec.epoch {
        return Err(BookError::StaleEpoch {
            key,
            epoch,
            current: e.rec.epoch,
        });
    }
    if e.rec.worker.as_deref() != Some(worker) {
        return Err(BookError::NotHolder {
            key,
            epoch,
            worker: worker.to_owned(),
        });
    }
    Ok(())
}

#[derive(Clone, Debug)]
struct Entry {
    rec: JobRecord,
    queued: bool,
    /// Epoch of an upload being received (not persisted).
    uploading: Option<u64>,
    /// The upload passed its checks and is being written and committed: not expirable.
    committing: bool,
    /// Highest rows-done a heartbeat reported for the current grant, and when it last
    /// changed (Unix ms; not persisted: a restart starts the clock again).
    progress: (u64, i64),
    /// When the current grant was made (Unix ms; a restart counts from the restart).
    granted_ms: i64,
}

/// The job table and queue.
#[derive(Clone, Debug)]
pub struct JobBook {
    jobs: BTreeMap<JobKey, Entry>,
    queue: VecDeque<JobKey>,
    policy: LeasePolicy,
    counts: StateCounts,
    /// The Leased jobs (kept by `set_state`): expiry, the next deadline and per-worker
    /// counts scan these, not the whole table (O(leases), not O(jobs), under the lock).
    leased: BTreeSet<JobKey>,
}

fn count_mut(c: &mut StateCounts, s: JobState) -> &mut u64 {
    match s {
        JobState::Pending => &mut c.pending,
        JobState::Leased => &mut c.leased,
        JobState::Done => &mut c.done,
        JobState::Failed => &mut c.failed,
        JobState::Cancelled => &mut c.cancelled,
    }
}

impl JobBook {
    /// A book of fresh pending jobs, queued in the given order.
    pub fn new(keys: impl IntoIterator<Item = JobKey>, policy: LeasePolicy) -> Self {
        Self::from_records(keys.into_iter().map(JobRecord::new), policy)
    }

    /// A book restored from persisted records (queue order: pending jobs in key order).
    pub fn from_records(records: impl IntoIterator<Item = JobRecord>, policy: LeasePolicy) -> Self {
        let mut book = JobBook {
            jobs: BTreeMap::new(),
            queue: VecDeque::new(),
            policy,
            counts: StateCounts::default(),
            leased: BTreeSet::new(),
        };
        let mut order = Vec::new();
        for rec in records {
            let key = rec.key();
            *count_mut(&mut book.counts, rec.state) += 1;
            if rec.state == JobState::Pending {
                order.push(key);
            }
            if rec.state == JobState::Leased {
                book.leased.insert(key);
            }
            book.jobs.insert(
                key,
                Entry {
                    rec,
                    queued: false,
                    uploading: None,
                    committing: false,
                    progress: (0, 0),
                    granted_ms: 0,
                },
            );
        }
        for k in order {
            book.enqueue_back(k);
        }
        book
    }

    /// The policy.
    pub fn policy(&self) -> LeasePolicy {
        self.policy
    }

    fn enqueue_back(&mut self, k: JobKey) {
        let e = self.jobs.get_mut(&k).expect("enqueue of a known job");
        if !e.queued {
            e.queued = true;
            self.queue.push_back(k);
        }
    }

    fn enqueue_front(&mut self, k: JobKey) {
        let e = self.jobs.get_mut(&k).expect("enqueue of a known job");
        if !e.queued {
            e.queued = true;
            self.queue.push_front(k);
        }
    }

    fn set_state(&mut self, k: JobKey, s: JobState) {
        let e = self.jobs.get_mut(&k).expect("known job");
        *count_mut(&mut self.counts, e.rec.state) -= 1;
        *count_mut(&mut self.counts, s) += 1;
        e.rec.state = s;
        if s == JobState::Leased {
            self.leased.insert(k);
        } else {
            self.leased.remove(&k);
        }
    }

    fn entry(&self, key: JobKey) -> Result<&Entry, BookError> {
        self.jobs.get(&key).ok_or(BookError::UnknownJob { key })
    }

    /// Checks that (worker, key, epoch) is the live lease of a Leased job.
    fn check_lease(&self, worker: &str, key: JobKey, epoch: u64) -> Result<(), BookError> {
        let e = self.entry(key)?;
        if e.rec.state != JobState::Leased {
            return Err(BookError::WrongState {
                key,
                state: e.rec.state,
            });
        }
        check_holder(e, key, worker, epoch)
    }

    /// Refuses calls that would take a job away from its commit in progress.
    fn check_not_committing(&self, key: JobKey) -> Result<(), BookError> {
        if self.entry(key)?.committing {
            return Err(BookError::CommitInProgress { key });
        }
        Ok(())
    }

    /// Extends a held lease to `now + ttl` (no progress information: always extended,
    /// within the wall-time limit).
    pub fn heartbeat(
        &mut self,
        worker: &str,
        key: JobKey,
        epoch: u64,
        now_ms: i64,
    ) -> HeartbeatOutcome {
        self.heartbeat_progress(worker, key, epoch, None, now_ms)
    }

    /// Extends a held lease to `now + ttl`, if it makes progress: with `rows_done`, the lease
    /// is extended only while rows done changed within `stall_ms` (a lower value — the worker
    /// restarted the computation for a new upload try — counts as a change), and never past
    /// `max_job_ms` after the grant. An unextended lease keeps its deadline and expires
    /// (counted as lost) unless progress resumes; the answer is still `Held(deadline)`.
    pub fn heartbeat_progress(
        &mut self,
        worker: &str,
        key: JobKey,
        epoch: u64,
        rows_done: Option<u64>,
        now_ms: i64,
    ) -> HeartbeatOutcome {
        let Some(e) = self.jobs.get(&key) else {
            return HeartbeatOutcome::Lost;
        };
        match e.rec.state {
            JobState::Done => return HeartbeatOutcome::Done,
            JobState::Cancelled => return HeartbeatOutcome::Cancelled,
            _ => {}
        }
        if self.check_lease(worker, key, epoch).is_err() {
            return HeartbeatOutcome::Lost;
        }
        let p = self.policy;
        let e = self.jobs.get_mut(&key).expect("checked");
        if let Some(rows) = rows_done
            && rows != e.progress.0
        {
            e.progress = (rows, now_ms);
        }
        let stalled = p.stall_ms > 0 && now_ms.saturating_sub(e.progress.1) > p.stall_ms;
        let over_time = p.max_job_ms > 0 && now_ms.saturating_sub(e.granted_ms) > p.max_job_ms;
        if !(stalled || over_time) {
            e.rec.deadline_ms = e.rec.deadline_ms.max(now_ms.saturating_add(p.ttl_ms));
        }
        HeartbeatOutcome::Held(e.rec.deadline_ms)
    }

    /// Whether a held lease is no longer extended: `Some(reason)` when stalled or over its
    /// wall-time limit (for the log and the job's last error when it expires).
    pub fn stalled_reason(&self, key: JobKey, now_ms: i64) -> Option<String> {
        let e = self.jobs.get(&key)?;
        let p = self.policy;
        if e.rec.state != JobState::Leased {
            return None;
        }
        if p.max_job_ms > 0 && now_ms.saturating_sub(e.granted_ms) > p.max_job_ms {
            return Some(format!(
                "over the wall-time limit of {} s",
                p.max_job_ms as f64 / 1000.0
            ));
        }
        if p.stall_ms > 0 && now_ms.saturating_sub(e.progress.1) > p.stall_ms {
            return Some(format!(
                "no progress for {} s (rows done stuck at {})",
                now_ms.saturating_sub(e.progress.1) as f64 / 1000.0,
                e.progress.0
            ));
        }
        None
    }

    /// Gives a held job back without charge; it is requeued at the front.
    pub fn abandon(
        &mut self,
        worker: &str,
        key: JobKey,
        epoch: u64,
        reason: &str,
    ) -> Result<JobRecord, BookError> {
        self.check_lease(worker, key, epoch)?;
        self.check_not_committing(key)?;
        let e = self.jobs.get_mut(&key).expect("checked");
        e.rec.requeues += 1;
        if !reason.is_empty() {
            e.rec.last_error = Some(format!("abandoned by {worker}: {reason}"));
        }
        e.uploading = None;
        self.set_state(key, JobState::Pending);
        self.enqueue_front(key);
        Ok(self.jobs[&key].rec.clone())
    }

    /// Records a failure of a held job. A job error is charged and fails the job after
    /// `max_attempts`; a worker error requeues without charge. The message is kept.
    pub fn fail(
        &mut self,
        worker: &str,
        key: JobKey,
        epoch: u64,
        kind: FailureKind,
        message: &str,
    ) -> Result<JobRecord, BookError> {
        self.check_lease(worker, key, epoch)?;
        self.check_not_committing(key)?;
        let max = self.policy.max_attempts;
        let e = self.jobs.get_mut(&key).expect("checked");
        e.uploading = None;
        let next = match kind {
            FailureKind::JobError => {
                e.rec.failures += 1;
                e.rec.last_error =
                    Some(format!("job error (attempt {}): {message}", e.rec.failures));
                if e.rec.failures >= max {
                    JobState::Failed
                } else {
                    JobState::Pending
                }
            }
            FailureKind::WorkerError => {
                e.rec.requeues += 1;
                e.rec.last_error = Some(format!("worker error on {worker}: {message}"));
                JobState::Pending
            }
            FailureKind::Local => {
                e.rec.requeues += 1;
                e.rec.last_error = Some(format!("local failure on {worker}: {message}"));
                JobState::Pending
            }
        };
        self.set_state(key, next);
        if next == JobState::Pending {
            self.enqueue_back(key);
        }
        Ok(self.jobs[&key].rec.clone())
    }

    /// Requeues every lease whose deadline has passed (worker lost), except those whose upload
    /// is being committed. A job that lost more than `max_lost` leases fails.
    pub fn expire(&mut self, now_ms: i64) -> Vec<JobRecord> {
        let expired: Vec<JobKey> = self
            .leased
            .iter()
            .filter(|k| {
                let e = &self.jobs[k];
                e.rec.state == JobState::Leased && e.rec.deadline_ms <= now_ms && !e.committing
            })
            .copied()
            .collect();
        let mut out = Vec::with_capacity(expired.len());
        for k in expired {
            let max_lost = self.policy.max_lost;
            let why = self
                .stalled_reason(k, now_ms)
                .map(|r| format!(" (not extended: {r})"))
                .unwrap_or_default();
            let e = self.jobs.get_mut(&k).expect("listed");
            e.rec.lost += 1;
            e.rec.last_error = Some(format!(
                "worker lost: lease epoch {} of {} expired{why}",
                e.rec.epoch,
                e.rec.worker.as_deref().unwrap_or("?")
            ));
            let next = if e.rec.lost > max_lost {
                JobState::Failed
            } else {
                JobState::Pending
            };
            self.set_state(k, next);
            if next == JobState::Pending {
                self.enqueue_front(k);
            }
            out.push(self.jobs[&k].rec.clone());
        }
        out
    }

    /// The earliest deadline of a lease that [`expire`](Self::expire) could act on.
    pub fn next_deadline(&self) -> Option<i64> {
        self.leased
            .iter()
            .map(|k| &self.jobs[k])
            .filter(|e| e.rec.state == JobState::Leased && !e.committing)
            .map(|e| e.rec.deadline_ms)
            .min()
    }

    /// After a restart: every outstanding lease gets a deadline of at least `now + grace`.
    pub fn grant_restart_grace(&mut self, now_ms: i64, grace_ms: i64) -> Vec<JobRecord> {
        let mut out = Vec::new();
        for e in self.jobs.values_mut() {
            if e.rec.state == JobState::Leased {
                e.progress = (0, now_ms);
                e.granted_ms = now_ms;
                e.rec.deadline_ms = e.rec.deadline_ms.max(now_ms.saturating_add(grace_ms));
                out.push(e.rec.clone());
            }
        }
        out
    }

    /// Starts receiving an upload: Accept when (worker, key, epoch) is the job's latest lease —
    /// held, or expired with nobody granted since —, Duplicate when the job is already done.
    pub fn begin_upload(
        &mut self,
        worker: &str,
        key: JobKey,
        epoch: u64,
    ) -> Result<UploadCheck, BookError> {
        let e = self.entry(key)?;
        match e.rec.state {
            JobState::Done => return Ok(UploadCheck::Duplicate),
            JobState::Failed | JobState::Cancelled => {
                return Err(BookError::WrongState {
                    key,
                    state: e.rec.state,
                });
            }
            JobState::Pending | JobState::Leased => {}
        }
        check_holder(e, key, worker, epoch)?;
        if e.uploading.is_some() || e.committing {
            return Err(BookError::UploadInProgress { key });
        }
        self.jobs.get_mut(&key).expect("checked").uploading = Some(epoch);
        Ok(UploadCheck::Accept)
    }

    /// Ends an upload that will not commit (stream error, validation failure).
    pub fn end_upload(&mut self, key: JobKey, epoch: u64) {
        if let Some(e) = self.jobs.get_mut(&key)
            && e.uploading == Some(epoch)
        {
            e.uploading = None;
            e.committing = false;
        }
    }

    /// The upload was received and verified: re-checks that it is still the job's latest lease
    /// and marks the job as committing (not expirable, not grantable: a pending job is taken
    /// off the queue by becoming Leased again under the same epoch).
    pub fn begin_commit(
        &mut self,
        worker: &str,
        key: JobKey,
        epoch: u64,
    ) -> Result<UploadCheck, BookError> {
        let e = self.entry(key)?;
        if e.rec.state == JobState::Done {
            return Ok(UploadCheck::Duplicate);
        }
        if e.uploading != Some(epoch) {
            return Err(BookError::StaleEpoch {
                key,
                epoch,
                current: e.rec.epoch,
            });
        }
        if !matches!(e.rec.state, JobState::Pending | JobState::Leased) {
            return Err(BookError::WrongState {
                key,
                state: e.rec.state,
            });
        }
        if e.rec.epoch != epoch {
            return Err(BookError::StaleEpoch {
                key,
                epoch,
                current: e.rec.epoch,
            });
        }
        if e.rec.worker.as_deref() != Some(worker) {
            return Err(BookError::NotHolder {
                key,
                epoch,
                worker: worker.to_owned(),
            });
        }
        if e.rec.state == JobState::Pending {
            // Expired but not re-granted: take it back (the queue skips non-pending entries).
            self.set_state(key, JobState::Leased);
        }
        self.jobs.get_mut(&key).expect("checked").committing = true;
        Ok(UploadCheck::Accept)
    }

    /// The record the job will have once committed with `rows` rows (to persist before
    /// [`complete`](Self::complete)).
    pub fn done_record(&self, key: JobKey, rows: u64) -> Result<JobRecord, BookError> {
        let mut rec = self.entry(key)?.rec.clone();
        rec.state = JobState::Done;
        rec.rows = rows;
        Ok(rec)
    }

    /// The commit was persisted: the job is Done. Only a commit in progress under `epoch` can
    /// complete; once it is durable the book follows the store whatever else happened.
    pub fn complete(&mut self, key: JobKey, epoch: u64, rows: u64) -> Result<JobRecord, BookError> {
        let e = self.entry(key)?;
        if !e.committing || e.rec.epoch != epoch {
            return Err(BookError::StaleEpoch {
                key,
                epoch,
                current: e.rec.epoch,
            });
        }
        let e = self.jobs.get_mut(&key).expect("checked");
        e.committing = false;
        e.uploading = None;
        e.rec.rows = rows;
        self.set_state(key, JobState::Done);
        Ok(self.jobs[&key].rec.clone())
    }

    /// The commit failed to persist: the job goes back to its lease (it may expire again).
    pub fn abort_commit(&mut self, key: JobKey, epoch: u64) {
        self.end_upload(key, epoch);
    }

    /// Cancels the campaign: pending and leased jobs become Cancelled.
    pub fn cancel(&mut self) -> Vec<JobRecord> {
        let keys: Vec<JobKey> = self
            .jobs
            .iter()
            .filter(|(_, e)| {
                matches!(e.rec.state, JobState::Pending | JobState::Leased) && !e.committing
            })
            .map(|(k, _)| *k)
            .collect();
        for &k in &keys {
            self.set_state(k, JobState::Cancelled);
        }
        keys.iter().map(|k| self.jobs[k].rec.clone()).collect()
    }

    /// Requeues every Failed job with a fresh budget.
    pub fn retry_failed(&mut self) -> Vec<JobRecord> {
        let keys: Vec<JobKey> = self
            .jobs
            .iter()
            .filter(|(_, e)| e.rec.state == JobState::Failed)
            .map(|(k, _)| *k)
            .collect();
        for &k in &keys {
            let e = self.jobs.get_mut(&k).expect("listed");
            e.rec.failures = 0;
            e.rec.lost = 0;
            self.set_state(k, JobState::Pending);
            self.enqueue_back(k);
        }
        keys.iter().map(|k| self.jobs[k].rec.clone()).collect()
    }

    /// Jobs per state (kept incrementally, O(1)).
    pub fn counts(&self) -> StateCounts {
        self.counts
    }

    /// Whether no job is pending or leased (done, failed or cancelled: nothing left to grant).
    pub fn is_finished(&self) -> bool {
        self.counts.pending == 0 && self.counts.leased == 0
    }

    /// One job's record.
    pub fn get(&self, key: JobKey) -> Option<&JobRecord> {
        self.jobs.get(&key).map(|e| &e.rec)
    }

    /// All records in key order.
    pub fn records(&self) -> impl Iterator<Item = &JobRecord> {
        self.jobs.values().map(|e| &e.rec)
    }

    /// The records of the Leased jobs, in key order (O(leases), not O(jobs)).
    pub fn leased_records(&self) -> impl Iterator<Item = &JobRecord> {
        self.leased.iter().map(|k| &self.jobs[k].rec)
    }
}

#[cfg(test)]
mod fault_tests;
#[cfg(test)]
mod tests;
