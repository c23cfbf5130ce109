//! The `Worker` service: register, long-poll lease, heartbeat, abandon, fail, upload.

use super::{AggMsg, Coordinator, WorkerInfo, lock, now_ms};
use crate::book::{FailureKind, HeartbeatOutcome, UploadCheck};
use crate::error::{CoordinatorError, Result};
use crate::metrics::RejectReason;
use crate::rowfile::{self, RowFileWriter};
use crate::store::ResultEntry;
use shearfarm_proto::convert::job::key_from_opt;
use shearfarm_proto::convert::rows::{batch_to_rows, first_nonfinite};
use shearfarm_proto::pb::{self, upload_message::Msg};
use shearfarm_proto::{JobKey, MAX_MESSAGE_BYTES, PROTOCOL_VERSION};
use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status};
use tracing::Instrument;

/// Longest a LeaseJob call is held open, ms.
pub const MAX_LEASE_WAIT_MS: u64 = 30_000;

/// Clears a job's in-flight upload mark unless the upload reached its commit.
struct UploadGuard<'a> {
    c: &'a Coordinator,
    key: JobKey,
    epoch: u64,
    armed: bool,
}

impl Drop for UploadGuard<'_> {
    fn drop(&mut self) {
        if self.armed {
            lock(&self.c.shared.book).end_upload(self.key, self.epoch);
        }
    }
}

impl Coordinator {
    fn do_register(&self, r: pb::RegisterRequest) -> Result<pb::RegisterResponse> {
        if r.protocol_version != PROTOCOL_VERSION {
            return Err(CoordinatorError::ProtocolVersion {
                worker: r.protocol_version,
                coordinator: PROTOCOL_VERSION,
            });
        }
        use shearfarm_proto::build_info::BUILD;
        let expected = self.shared.expected_spec_schema.load(Relaxed);
        let mut build = r.build.clone();
        cap_text(&mut build);
        if r.spec_schema != expected {
            let e = CoordinatorError::SpecSchema {
                worker_schema: r.spec_schema,
                worker_build: if build.is_empty() {
                    "unknown".into()
                } else {
                    build
                },
                coordinator_schema: expected,
                coordinator_build: BUILD,
            };
            tracing::error!(host = %r.hostname, cause = %e, "worker refused at registration");
            return Err(e);
        }
        if build != BUILD {
            tracing::warn!(host = %r.hostname, worker_build = %build, coordinator_build = BUILD, "worker of another build (same spec schema and protocol): accepted; its rows record its build");
        }
        let id = self.new_worker_id();
        lock(&self.shared.workers).insert(
            id.clone(),
            WorkerInfo {
                hostname: r.hostname.clone(),
                threads: r.threads,
                last_seen: Instant::now(),
                jobs_done: 0,
                build: build.clone(),
                local_failures: 0,
            },
        );
        tracing::info!(worker = %id, host = %r.hostname, threads = r.threads, version = %r.software_version, build = %build, "worker registered");
        self.bump();
        let l = &self.shared.campaign.campaign.lease;
        Ok(pb::RegisterResponse {
            worker_id: id,
            protocol_version: PROTOCOL_VERSION,
            campaign: self.shared.campaign.campaign.name.clone(),
            heartbeat_interval_ms: (l.heartbeat_s * 1000.0) as u64,
            lease_ttl_ms: (l.ttl_s * 1000.0) as u64,
            max_batch_rows: shearfarm_proto::DEFAULT_BATCH_ROWS as u32,
            max_message_bytes: MAX_MESSAGE_BYTES as u64,
        })
    }

    fn try_lease(&self, worker: &str) -> Result<(Option<crate::book::Grant>, bool)> {
        // Expiry is left to the reaper (every min(ttl/4, 1 s)): scanning every lease here
        // would make each grant O(jobs).
        let now = now_ms();
        let mut book = lock(&self.shared.book);
        if self.storage_fault().is_some() {
            return Ok((None, false));
        }
        // The book changes only once the grant is stored: a failed write (disk full) leaves
        // the job pending, not leased to a worker that never hears of it.
        let got = match book.lease_with(worker, now, |rec| self.persist(std::slice::from_ref(rec)))
        {
            Ok(g) => g,
            Err(e) if super::storage::classify(&e).is_some() => None,
            Err(e) => return Err(e),
        };
        // "Finished" for workers (who exit on it) only once the summary is written (until
        // then a row file found corrupt at summary time can still requeue its job), or at
        // once for a cancelled campaign.
        let finished =
            book.is_finished() && (*self.shared.finished.borrow() || book.counts().cancelled > 0);
        Ok((got.map(|g| g.0), finished))
    }

    async fn do_lease(&self, r: pb::LeaseJobRequest) -> Result<pb::LeaseJobResponse> {
        if r.worker_id.is_empty() {
            return Err(CoordinatorError::Invalid {
                what: "lease",
                reason: "empty worker_id".into(),
            });
        }
        self.touch(&r.worker_id);
        let local = lock(&self.shared.workers)
            .get(&r.worker_id)
            .map_or(0, |w| w.local_failures);
        if local >= super::MAX_LOCAL_FAILURES {
            return Err(CoordinatorError::WorkerRefused {
                worker: r.worker_id.clone(),
                reason: format!(
                    "{local} local failures in a row (job spec or input files unusable on this worker); fix its environment and restart it"
                ),
            });
        }
        let deadline =
            tokio::time::Instant::now() + Duration::from_millis(r.wait_ms.min(MAX_LEASE_WAIT_MS));
        let mut stop = self.shared.shutting_down.subscribe();
        let none = |finished| {
            self.shared.metrics.lease_empty.fetch_add(1, Relaxed);
            pb::LeaseJobResponse {
                grant: None,
                campaign_finished: finished,
                retry_after_ms: 1000,
            }
        };
        let faulted = || {
            self.shared.metrics.lease_empty.fetch_add(1, Relaxed);
            pb::LeaseJobResponse {
                grant: None,
                campaign_finished: false,
                retry_after_ms: super::storage::FAULT_RETRY_MS,
            }
        };
        loop {
            // A storage fault stops leasing; workers wait as hinted (not an error: they do
            // not give up on a coordinator that answers).
            if self.storage_fault().is_some() {
                return Ok(faulted());
            }
            let notified = self.shared.jobs_changed.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            let (grant, finished) = self.try_lease(&r.worker_id)?;
            if let Some(g) = grant {
                tracing::info!(worker = %r.worker_id, job = %g.key, epoch = g.epoch, attempt = g.attempt, "lease granted");
                self.shared.metrics.lease_granted.fetch_add(1, Relaxed);
                self.bump();
                let spec = self.shared.campaign.job_spec(g.key);
                return Ok(pb::LeaseJobResponse {
                    grant: Some(pb::JobGrant {
                        key: Some(g.key.into()),
                        attempt: g.attempt,
                        epoch: g.epoch,
                        deadline_unix_ms: g.deadline_ms,
                        spec: Some((&spec).into()),
                    }),
                    campaign_finished: false,
                    retry_after_ms: 0,
                });
            }
            if finished || *stop.borrow() || tokio::time::Instant::now() >= deadline {
                return Ok(none(finished));
            }
            // Woken for a requeued job (abandon, failure, expiry by the reaper), the wait
            // deadline or shutdown.
            tokio::select! {
                _ = &mut notified => {}
                _ = tokio::time::sleep_until(deadline) => {}
                _ = stop.wait_for(|s| *s) => {
                    let finished = lock(&self.shared.book).is_finished() && *self.shared.finished.borrow();
                    return Ok(none(finished));
                }
            }
        }
    }

    fn do_heartbeat(&self, r: pb::HeartbeatRequest) -> Result<pb::HeartbeatResponse> {
        self.touch(&r.worker_id);
        self.shared.metrics.heartbeats.fetch_add(1, Relaxed);
        let Some(k) = r.key else {
            return Ok(pb::HeartbeatResponse {
                status: pb::LeaseStatus::Unspecified as i32,
                deadline_unix_ms: 0,
            });
        };
        let key = JobKey::try_from(k)?;
        let now = now_ms();
        let (out, stalled) = {
            let mut book = lock(&self.shared.book);
            let out = book.heartbeat_progress(&r.worker_id, key, r.epoch, Some(r.rows_done), now);
            (out, book.stalled_reason(key, now))
        };
        if let Some(why) = stalled {
            tracing::warn!(worker = %r.worker_id, job = %key, epoch = r.epoch, reason = %why, "lease not extended");
        }
        let (status, deadline) = match out {
            HeartbeatOutcome::Held(d) => (pb::LeaseStatus::Held, d),
            HeartbeatOutcome::Lost => (pb::LeaseStatus::Lost, 0),
            HeartbeatOutcome::Cancelled => (pb::LeaseStatus::Cancelled, 0),
            HeartbeatOutcome::Done => (pb::LeaseStatus::Done, 0),
        };
        if status != pb::LeaseStatus::Held {
            tracing::debug!(worker = %r.worker_id, job = %key, epoch = r.epoch, ?status, "heartbeat for a lease not held");
        }
        Ok(pb::HeartbeatResponse {
            status: status as i32,
            deadline_unix_ms: deadline,
        })
    }

    fn do_abandon(&self, mut r: pb::AbandonRequest) -> Result<pb::AbandonResponse> {
        self.touch(&r.worker_id);
        cap_text(&mut r.reason);
        let key = key_from_opt(r.key)?;
        {
            let mut book = lock(&self.shared.book);
            let rec = book.abandon(&r.worker_id, key, r.epoch, &r.reason)?;
            self.persist(&[rec])?;
        }
        tracing::info!(worker = %r.worker_id, job = %key, epoch = r.epoch, reason = %r.reason, "job abandoned");
        self.shared.metrics.abandoned.fetch_add(1, Relaxed);
        self.wake_leasers();
        self.bump();
        Ok(pb::AbandonResponse {})
    }

    fn do_fail(&self, mut r: pb::FailRequest) -> Result<pb::FailResponse> {
        self.touch(&r.worker_id);
        cap_text(&mut r.message);
        let key = key_from_opt(r.key)?;
        let kind = match pb::FailureClass::try_from(r.class) {
            Ok(pb::FailureClass::JobError) => FailureKind::JobError,
            Ok(pb::FailureClass::WorkerError) => FailureKind::WorkerError,
            Ok(pb::FailureClass::Local) => FailureKind::Local,
            _ => {
                return Err(shearfarm_proto::ProtoError::UnknownEnum {
                    field: "class",
                    value: r.class,
                }
                .into());
            }
        };
        self.shared.metrics.failed_reports.fetch_add(1, Relaxed);
        let (rec, finished) = {
            let mut book = lock(&self.shared.book);
            let rec = book.fail(&r.worker_id, key, r.epoch, kind, &r.message)?;
            self.persist(std::slice::from_ref(&rec))?;
            (rec, book.is_finished())
        };
        if kind == FailureKind::Local
            && let Some(w) = lock(&self.shared.workers).get_mut(&r.worker_id)
        {
            w.local_failures += 1;
        }
        if rec.state == crate::book::JobState::Failed {
            if let Err(e) = self.shared.store.flush() {
                let e = CoordinatorError::from(e);
                self.note_storage_error("flushing a failed job", &e);
                return Err(e);
            }
            tracing::error!(worker = %r.worker_id, job = %key, failures = rec.failures, message = %r.message, "job failed permanently");
        } else {
            tracing::warn!(worker = %r.worker_id, job = %key, ?kind, message = %r.message, "job failed; requeued");
        }
        self.wake_leasers();
        self.bump();
        if finished {
            let _ = self.shared.agg_tx.send(AggMsg::CheckFinished);
        }
        Ok(pb::FailResponse {
            state: crate::grpc::campaign::state_to_pb(rec.state) as i32,
        })
    }

    /// The upload handler over any stream of messages (the gRPC method passes its
    /// `Streaming`; tests pass an iterator). See the `Upload` RPC documentation for the
    /// protocol; any failure stores nothing.
    pub async fn upload_stream<S>(
        &self,
        req: Request<S>,
    ) -> Result<Response<pb::UploadResponse>, Status>
    where
        S: Stream<Item = std::result::Result<pb::UploadMessage, Status>> + Unpin + Send,
    {
        let metrics = &self.shared.metrics;
        let mut stream = req.into_inner();
        // The header first, within a bounded wait, and only then an upload slot: a stream
        // that never sends its header cannot hold a slot.
        let wait = Duration::from_millis(self.shared.upload_header_wait_ms.load(Relaxed));
        let first = match tokio::time::timeout(wait, stream.next()).await {
            Ok(m) => m,
            Err(_) => {
                metrics.reject(RejectReason::Stream);
                return Err(CoordinatorError::upload(format!(
                    "stream sent no header within {} s",
                    wait.as_secs_f64()
                ))
                .into());
            }
        };
        let header = match first {
            Some(Ok(pb::UploadMessage {
                msg: Some(Msg::Header(h)),
            })) => h,
            Some(Err(s)) => {
                metrics.reject(RejectReason::Stream);
                return Err(s);
            }
            None => {
                metrics.reject(RejectReason::Stream);
                return Err(CoordinatorError::upload("empty stream").into());
            }
            Some(Ok(_)) => {
                metrics.reject(RejectReason::Invalid);
                return Err(
                    CoordinatorError::upload("the first message must be the header").into(),
                );
            }
        };
        if let Some(f) = self.storage_fault() {
            metrics.reject(RejectReason::Busy);
            return Err(self.fault_status(&f));
        }
        let Some(_slot) = metrics.try_upload_slot() else {
            metrics.reject(RejectReason::Busy);
            return Err(busy_status(metrics.upload_limit.load(Relaxed)));
        };
        let key = key_from_opt(header.key).map_err(|e| {
            metrics.reject(RejectReason::Invalid);
            CoordinatorError::from(e)
        })?;
        let span = tracing::info_span!("upload", job = %key, worker = %header.worker_id, epoch = header.epoch);
        self.ingest(key, header.worker_id, header.epoch, header.n_rows, stream)
            .instrument(span)
            .await
            .map(|r| {
                let counter = if r.outcome == pb::UploadOutcome::Committed as i32 {
                    &metrics.uploads_committed
                } else {
                    &metrics.uploads_duplicate
                };
                counter.fetch_add(1, Relaxed);
                Response::new(r)
            })
            .map_err(|e| {
                metrics.reject(RejectReason::of(&e));
                // A failed write (disk full...) is not the upload's fault: the worker keeps
                // its lease and uploads again once the fault clears.
                if self.note_storage_error("writing an upload", &e)
                    && let Some(f) = self.storage_fault()
                {
                    tracing::warn!(cause = %e, "upload not stored: storage fault");
                    return self.fault_status(&f);
                }
                tracing::warn!(cause = %e, "upload rejected");
                Status::from(e)
            })
    }

    async fn ingest<S>(
        &self,
        key: JobKey,
        worker: String,
        epoch: u64,
        n_rows: u64,
        mut stream: S,
    ) -> Result<pb::UploadResponse>
    where
        S: Stream<Item = std::result::Result<pb::UploadMessage, Status>> + Unpin + Send,
    {
        self.touch(&worker);
        let camp = &self.shared.campaign;
        let attempt = {
            let mut book = lock(&self.shared.book);
            match book.begin_upload(&worker, key, epoch)? {
                UploadCheck::Duplicate => {
                    let rows = book.get(key).map_or(0, |r| r.rows);
                    tracing::info!("duplicate upload of a committed job acknowledged");
                    return Ok(pb::UploadResponse {
                        outcome: pb::UploadOutcome::Duplicate as i32,
                        rows,
                    });
                }
                UploadCheck::Accept => book.get(key).map_or(1, |r| r.attempt()),
            }
        };
        let mut guard = UploadGuard {
            c: self,
            key,
            epoch,
            armed: true,
        };
        let expected = camp.rows_per_job();
        if n_rows != expected {
            return Err(CoordinatorError::upload(format!(
                "header announces {n_rows} rows, the job has {expected}"
            )));
        }
        let n_obj = camp.campaign.objects_per_region as usize;
        let n_var = camp.variants.len();
        let mut seen = vec![false; n_obj * n_var];
        // The row file records the build of the worker that computed the rows (from its
        // Register); "unknown" for a worker that registered before a coordinator restart and
        // has not registered again.
        let build = match self.worker_build(&worker) {
            b if b.is_empty() => "unknown".to_string(),
            b => b,
        };
        let mut writer = RowFileWriter::create_with(
            &self.shared.rows_dir,
            key,
            rowfile::Provenance {
                attempt,
                epoch,
                campaign_seed: camp.campaign.seed,
                build: &build,
                spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
            },
        )?;
        let mut rows = Vec::new();
        let trailer = loop {
            let msg = match self.next_message(&mut stream, &worker, key, epoch).await? {
                None => return Err(CoordinatorError::upload("stream ended before the trailer")),
                Some(Err(s)) => {
                    return Err(CoordinatorError::upload(format!(
                        "stream failed: {}",
                        s.message()
                    )));
                }
                Some(Ok(m)) => m,
            };
            match msg.msg {
                Some(Msg::Batch(b)) => {
                    rows.clear();
                    batch_to_rows(&b, &mut rows)?;
                    for (i, r) in rows.iter().enumerate() {
                        let bad = |why: String| {
                            CoordinatorError::upload(format!("row {} of the batch: {why}", i))
                        };
                        if r.region != key.region || r.realisation != key.realisation {
                            return Err(bad(format!(
                                "belongs to job {}/{}",
                                r.region, r.realisation
                            )));
                        }
                        if r.variant as usize >= n_var || r.object as usize >= n_obj {
                            return Err(bad(format!(
                                "object {} variant {} out of range",
                                r.object, r.variant
                            )));
                        }
                        let slot = &mut seen[r.variant as usize * n_obj + r.object as usize];
                        if *slot {
                            return Err(bad(format!(
                                "object {} variant {} sent twice",
                                r.object, r.variant
                            )));
                        }
                        *slot = true;
                        if let Some((t, field)) = first_nonfinite(r) {
                            return Err(bad(format!(
                                "object {} variant {} has a non-finite {} in metacal type {} (unflagged)",
                                r.object,
                                r.variant,
                                field,
                                shearfarm::row::MetacalType::ALL[t].name()
                            )));
                        }
                        writer.push(r)?;
                    }
                }
                Some(Msg::Trailer(t)) => break t,
                Some(Msg::Header(_)) => return Err(CoordinatorError::upload("a second header")),
                None => return Err(CoordinatorError::upload("an empty message")),
            }
        };
        if trailer.count != writer.count() || writer.count() != expected {
            return Err(CoordinatorError::upload(format!(
                "trailer count {}, rows received {}, job has {expected}",
                trailer.count,
                writer.count()
            )));
        }
        if trailer.digest != writer.digest() {
            return Err(CoordinatorError::upload(format!(
                "digest mismatch: trailer {:08x}, rows received {:08x}",
                trailer.digest,
                writer.digest()
            )));
        }
        // Commit: re-check the lease, then file + one transaction + flush in a task that
        // finishes even if this call is dropped.
        let done_rec = {
            let mut book = lock(&self.shared.book);
            match book.begin_commit(&worker, key, epoch)? {
                UploadCheck::Duplicate => {
                    return Ok(pb::UploadResponse {
                        outcome: pb::UploadOutcome::Duplicate as i32,
                        rows: expected,
                    });
                }
                UploadCheck::Accept => book.done_record(key, expected)?,
            }
        };
        guard.armed = false;
        drop(guard);
        let c = self.clone();
        let worker2 = worker.clone();
        let committed =
            tokio::spawn(async move { c.commit(key, epoch, worker2, writer, done_rec).await });
        committed
            .await
            .map_err(|e| CoordinatorError::Task(e.to_string()))??;
        Ok(pb::UploadResponse {
            outcome: pb::UploadOutcome::Committed as i32,
            rows: expected,
        })
    }

    /// The next message of an upload. The wait is unbounded only while the lease stays live:
    /// after each idle period (the lease TTL, 0.1 to 60 s) without a message, the stream is
    /// dropped if the lease is no longer held and current (the worker died or hung without
    /// heartbeats), so an idle stream cannot keep its upload slot.
    async fn next_message<S>(
        &self,
        stream: &mut S,
        worker: &str,
        key: JobKey,
        epoch: u64,
    ) -> Result<Option<std::result::Result<pb::UploadMessage, Status>>>
    where
        S: Stream<Item = std::result::Result<pb::UploadMessage, Status>> + Unpin + Send,
    {
        let idle =
            Duration::from_secs_f64(self.shared.campaign.campaign.lease.ttl_s.clamp(0.1, 60.0));
        let mut waited = Duration::ZERO;
        loop {
            match tokio::time::timeout(idle, stream.next()).await {
                Ok(m) => return Ok(m),
                Err(_) => {
                    waited += idle;
                    let live = lock(&self.shared.book).get(key).is_some_and(|r| {
                        r.state == crate::book::JobState::Leased
                            && r.epoch == epoch
                            && r.worker.as_deref() == Some(worker)
                            && r.deadline_ms > now_ms()
                    });
                    if !live {
                        return Err(CoordinatorError::upload(format!(
                            "stream idle for {:.1} s and its lease is no longer live",
                            waited.as_secs_f64()
                        )));
                    }
                }
            }
        }
    }

    async fn commit(
        &self,
        key: JobKey,
        epoch: u64,
        worker: String,
        writer: RowFileWriter,
        done_rec: crate::book::JobRecord,
    ) -> Result<()> {
        let rows = done_rec.rows;
        // The file is written, fsynced and renamed here (in parallel with other uploads); the
        // directory fsync, the state transaction and its flush and the commit log are done
        // for a group of commits at once (`super::commit`), which answers on `rx`.
        let (tx, rx) = tokio::sync::oneshot::channel();
        let c = self.clone();
        // The blocking task returns once this commit is made (it may lead groups until then,
        // never after), so no task outlives the upload and holds the state.
        let task = tokio::task::spawn_blocking(move || {
            let (h, path) = match writer.finish_unsynced_dir() {
                Ok(x) => x,
                Err(e) => {
                    let _ = tx.send(Err(e.into()));
                    return;
                }
            };
            let entry = ResultEntry {
                region: key.region,
                realisation: key.realisation,
                attempt: h.attempt,
                epoch: h.epoch,
                rows: h.count,
                digest: h.digest,
                file: rowfile::file_name(key),
                committed_ms: now_ms(),
            };
            let pending = super::commit::PendingCommit {
                record: done_rec,
                entry,
                path,
                reply: tx,
            };
            let shared = &c.shared;
            shared
                .commits
                .submit(pending, shared.store.as_ref(), &shared.rows_dir);
        });
        let joined = task.await;
        // A panic in the blocking task drops `tx`: the commit fails and the job uploads again.
        let res = rx
            .await
            .map_err(|_| match joined {
                Err(e) => CoordinatorError::Task(e.to_string()),
                Ok(()) => CoordinatorError::Task("the group commit was dropped".into()),
            })
            .and_then(|r| r);
        let path = match res {
            Ok(p) => p,
            Err(e) => {
                lock(&self.shared.book).abort_commit(key, epoch);
                tracing::error!(cause = %e, "commit failed");
                return Err(e);
            }
        };
        let finished = {
            let mut book = lock(&self.shared.book);
            book.complete(key, epoch, rows)?;
            book.is_finished()
        };
        if let Some(w) = lock(&self.shared.workers).get_mut(&worker) {
            w.jobs_done += 1;
            w.local_failures = 0;
        }
        self.record_commit(rows);
        tracing::info!(rows, "job committed");
        let _ = self.shared.agg_tx.send(AggMsg::Committed(key, path));
        if finished {
            self.wake_leasers();
            let _ = self.shared.agg_tx.send(AggMsg::CheckFinished);
        }
        self.bump();
        Ok(())
    }
}

/// Longest Fail message or Abandon reason kept (bytes); longer texts are cut at a character
/// boundary and marked, so a hostile or broken worker cannot bloat the job table.
pub const MAX_REASON_BYTES: usize = 4096;

/// Cuts `s` to [`MAX_REASON_BYTES`] (plus a marker saying how much was cut).
pub fn cap_text(s: &mut String) {
    if s.len() <= MAX_REASON_BYTES {
        return;
    }
    let mut end = MAX_REASON_BYTES;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    let cut = s.len() - end;
    s.truncate(end);
    s.push_str(&format!("… ({cut} bytes cut)"));
}

/// Metadata key of the retry hint on a RESOURCE_EXHAUSTED upload (milliseconds).
pub const RETRY_AFTER_MS: &str = "retry-after-ms";

/// The answer to an upload beyond the concurrency limit: RESOURCE_EXHAUSTED with a retry hint.
fn busy_status(limit: usize) -> Status {
    let hint_ms = 1000u64;
    let mut s = Status::resource_exhausted(format!(
        "upload limit reached ({limit} concurrent uploads); retry in about {hint_ms} ms"
    ));
    s.metadata_mut().insert(
        RETRY_AFTER_MS,
        hint_ms.to_string().parse().expect("ascii digits"),
    );
    s
}

#[tonic::async_trait]
impl pb::worker_server::Worker for Coordinator {
    async fn register(
        &self,
        req: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterResponse>, Status> {
        Ok(Response::new(self.do_register(req.into_inner())?))
    }

    async fn lease_job(
        &self,
        req: Request<pb::LeaseJobRequest>,
    ) -> Result<Response<pb::LeaseJobResponse>, Status> {
        let r = req.into_inner();
        let span = tracing::debug_span!("lease", worker = %r.worker_id);
        Ok(Response::new(self.do_lease(r).instrument(span).await?))
    }

    async fn heartbeat(
        &self,
        req: Request<pb::HeartbeatRequest>,
    ) -> Result<Response<pb::HeartbeatResponse>, Status> {
        Ok(Response::new(self.do_heartbeat(req.into_inner())?))
    }

    async fn abandon(
        &self,
        req: Request<pb::AbandonRequest>,
    ) -> Result<Response<pb::AbandonResponse>, Status> {
        Ok(Response::new(self.do_abandon(req.into_inner())?))
    }

    async fn fail(
        &self,
        req: Request<pb::FailRequest>,
    ) -> Result<Response<pb::FailResponse>, Status> {
        Ok(Response::new(self.do_fail(req.into_inner())?))
    }

    async fn upload(
        &self,
        req: Request<tonic::Streaming<pb::UploadMessage>>,
    ) -> Result<Response<pb::UploadResponse>, Status> {
        self.upload_stream(req).await
    }
}
