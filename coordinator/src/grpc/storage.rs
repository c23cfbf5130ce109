//! Storage faults (issue 17, defect 5): a write of a row file or of the state database failed
//! (a full disk, `ENOSPC`; a quota; a read-only or vanished directory). Until a write
//! succeeds again the coordinator
//!
//! * grants no lease (workers get an empty answer with a 5 s retry hint and keep waiting),
//! * refuses uploads at their header with RESOURCE_EXHAUSTED and the `retry-after-ms` hint
//!   (a worker keeps its lease, heartbeats, and uploads again later; nothing is charged),
//! * does not expire leases (nobody can upload, so nobody should lose a lease for it),
//! * reports NOT_SERVING on `grpc.health.v1` (`""` and `shearfarm.v1.Worker`), shows the
//!   error in `status` and `/metrics`, and logs it (once at the start, then every minute);
//! * keeps everything committed: nothing is removed, the failed upload leaves no file.
//!
//! A probe ([`Coordinator::probe_storage`], every [`Shared::storage_probe_ms`]) writes, fsyncs
//! and removes a file the size of one job's row file in the rows directory, and makes a small
//! durable write to the state database. When both succeed the fault clears by itself:
//! outstanding leases get a fresh TTL (their holders could not upload meanwhile), leasing
//! resumes and health is SERVING again.
//!
//! sled 0.34 keeps the first I/O error of its log and returns it from every later write until
//! the process restarts: after a failed state write the probe keeps failing whatever the disk
//! does, and the status says so: free space, then restart the coordinator (the committed jobs
//! are in the database and the row files; outstanding leases get the restart grace).

use super::{Coordinator, lock, now_ms};
use crate::error::{CoordinatorError, StoreError};
use crate::rowfile::RowFileError;
use std::io::Write;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// Default period of the storage probe while a fault lasts, ms.
pub const DEFAULT_STORAGE_PROBE_MS: u64 = 5_000;

/// The retry hint given to workers while a fault lasts (leases and uploads), ms.
pub const FAULT_RETRY_MS: u64 = 5_000;

/// What failed to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultSource {
    /// A row file in `<out>/rows`.
    Rows,
    /// The state database.
    State,
}

/// A storage fault in progress.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StorageFault {
    /// What failed.
    pub source: FaultSource,
    /// The first error, as logged.
    pub cause: String,
    /// Whether the error says the disk (or a quota) is full.
    pub disk_full: bool,
    /// When it started, Unix ms.
    pub since_ms: i64,
}

impl StorageFault {
    /// The one-line explanation shown by `status`, the log and refused calls.
    pub fn message(&self) -> String {
        let what = match self.source {
            FaultSource::Rows => "writing row files failed",
            FaultSource::State => "writing the state database failed",
        };
        let full = if self.disk_full { " (disk full)" } else { "" };
        let todo = match self.source {
            FaultSource::Rows => {
                "free space (or fix the output directory); leasing resumes by itself once a probe write succeeds"
            }
            FaultSource::State => {
                "free space, then restart the coordinator: the state database keeps its first I/O error until restarted; committed jobs are safe"
            }
        };
        format!(
            "storage fault{full}: {what}: {}; not leasing or accepting uploads; {todo}",
            self.cause
        )
    }
}

fn io_is_full(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
    ) || matches!(e.raw_os_error(), Some(28) | Some(122))
}

/// Whether `e` is a failed write of storage (a row file or the state database): `Some((what,
/// disk full))`. Other errors (bad uploads, refused leases, corrupt data) are not faults.
pub fn classify(e: &CoordinatorError) -> Option<(FaultSource, bool)> {
    match e {
        CoordinatorError::RowFile(RowFileError::Io { source, .. }) => {
            Some((FaultSource::Rows, io_is_full(source)))
        }
        CoordinatorError::Store(StoreError::Sled(s)) => {
            let full = matches!(s, sled::Error::Io(io) if io_is_full(io));
            Some((FaultSource::State, full))
        }
        CoordinatorError::Store(StoreError::Transaction(t)) => Some((
            FaultSource::State,
            t.contains("StorageFull") || t.contains("os error 28"),
        )),
        _ => None,
    }
}

impl Coordinator {
    /// The storage fault in progress, if any.
    pub fn storage_fault(&self) -> Option<StorageFault> {
        self.shared.storage_fault.borrow().clone()
    }

    /// Records `e` as a storage fault if it is a failed write (see [`classify`]); returns
    /// whether it is one. The first fault is kept until a probe succeeds.
    pub(crate) fn note_storage_error(&self, doing: &str, e: &CoordinatorError) -> bool {
        let Some((source, disk_full)) = classify(e) else {
            return false;
        };
        let fresh = StorageFault {
            source,
            cause: format!("{doing}: {e}"),
            disk_full,
            since_ms: now_ms(),
        };
        let started = self.shared.storage_fault.send_if_modified(|f| match f {
            None => {
                *f = Some(fresh.clone());
                true
            }
            // A state fault is the more serious one (it needs a restart): it replaces a
            // rows fault.
            Some(old) if old.source == FaultSource::Rows && source == FaultSource::State => {
                *f = Some(fresh.clone());
                true
            }
            Some(_) => false,
        });
        if started {
            self.shared
                .metrics
                .storage_faults
                .fetch_add(1, Ordering::Relaxed);
            tracing::error!(fault = %fresh.message(), "storage fault: leasing stopped, health NOT_SERVING");
            self.bump();
        }
        true
    }

    /// The error a worker gets for a call refused because of the storage fault:
    /// RESOURCE_EXHAUSTED with the `retry-after-ms` hint (workers wait, keep their leases and
    /// retry without counting a failed try).
    pub(crate) fn fault_status(&self, f: &StorageFault) -> tonic::Status {
        let mut s = tonic::Status::resource_exhausted(format!(
            "{}; retry in about {FAULT_RETRY_MS} ms",
            f.message()
        ));
        s.metadata_mut().insert(
            super::worker::RETRY_AFTER_MS,
            FAULT_RETRY_MS.to_string().parse().expect("ascii digits"),
        );
        s
    }

    /// Tries a write of each kind: a file of one job's row-file size in the rows directory
    /// (written, fsynced, removed) and a small durable write to the state database.
    ///
    /// # Errors
    /// The first write that fails.
    pub fn probe_storage(&self) -> crate::Result<()> {
        let s = &self.shared;
        let bytes = s.campaign.rows_per_job() as usize * shearfarm_proto::digest::ROW_BYTES
            + crate::rowfile::HEADER_BYTES;
        std::fs::create_dir_all(&s.rows_dir).map_err(|source| probe_err(&s.rows_dir, source))?;
        let path = s
            .rows_dir
            .join(format!(".tmp-probe-{}", std::process::id()));
        let res = (|| {
            let mut f = std::fs::File::create(&path)?;
            let chunk = vec![0u8; 64 * 1024];
            let mut left = bytes;
            while left > 0 {
                let n = left.min(chunk.len());
                f.write_all(&chunk[..n])?;
                left -= n;
            }
            f.sync_all()
        })();
        let _ = std::fs::remove_file(&path);
        res.map_err(|source| probe_err(&path, source))?;
        s.store.probe()?;
        Ok(())
    }

    /// Clears the fault after a successful probe: leases held across it get a fresh TTL
    /// (persisted), leasing resumes.
    fn clear_storage_fault(&self) {
        let Some(f) = self.shared.storage_fault.send_replace(None) else {
            return;
        };
        let ttl = lock(&self.shared.book).policy().ttl_ms;
        let renewed = {
            let mut book = lock(&self.shared.book);
            let recs = book.grant_restart_grace(now_ms(), ttl);
            if let Err(e) = self.persist(&recs) {
                tracing::warn!(cause = %e, "renewing the leases after the storage fault failed");
            }
            recs.len()
        };
        tracing::info!(
            lasted_s = (now_ms() - f.since_ms) as f64 / 1000.0,
            leases_renewed = renewed,
            "storage fault cleared: a probe write succeeded; leasing resumed, health SERVING"
        );
        self.wake_leasers();
        self.bump();
    }

    /// While a fault lasts: probes every `storage_probe_ms`, logs every minute, clears it when
    /// a probe succeeds. Ends at shutdown.
    pub(crate) async fn storage_probe_task(self) {
        let mut faults = self.shared.storage_fault.subscribe();
        let mut stop = self.shared.shutting_down.subscribe();
        loop {
            tokio::select! {
                r = faults.wait_for(|f| f.is_some()) => if r.is_err() { return },
                _ = stop.wait_for(|s| *s) => return,
            }
            let mut last_log = std::time::Instant::now();
            while self.storage_fault().is_some() {
                let period =
                    Duration::from_millis(self.shared.storage_probe_ms.load(Ordering::Relaxed));
                tokio::select! {
                    _ = tokio::time::sleep(period) => {}
                    _ = stop.wait_for(|s| *s) => return,
                }
                let c = self.clone();
                let probe = tokio::task::spawn_blocking(move || c.probe_storage()).await;
                match probe {
                    Ok(Ok(())) => self.clear_storage_fault(),
                    Ok(Err(e)) => {
                        if last_log.elapsed() >= Duration::from_secs(60) {
                            last_log = std::time::Instant::now();
                            let f = self.storage_fault().map(|f| f.message());
                            tracing::error!(probe = %e, fault = f.as_deref().unwrap_or(""), "storage fault continues");
                        }
                    }
                    Err(e) => tracing::error!(cause = %e, "storage probe task failed"),
                }
            }
        }
    }
}

fn probe_err(path: &std::path::Path, source: std::io::Error) -> CoordinatorError {
    CoordinatorError::RowFile(RowFileError::Io {
        path: path.to_owned(),
        source,
    })
}
