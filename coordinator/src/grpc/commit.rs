//! Group commit: the durable part of several uploads' commits done together.
//!
//! A commit makes a job's row file durable under its final name, then marks the job done and
//! indexes its result in the state database, durably, then appends the file to the commit log.
//! Done one job at a time that is three fsyncs per job (the file, the rows directory, the sled
//! flush); under load the uploads' blocking tasks mostly wait on each other's fsyncs. Here each
//! upload still writes and fsyncs its own file and renames it (in parallel), but the rest is
//! done for everything queued at that moment by one of them, the leader: one directory fsync,
//! one sled transaction per job, one sled flush, one append to the commit log. No job's
//! commit is acknowledged before the flush that covers it returns, so a crash loses only
//! unacknowledged commits, whose renamed files the restart moves aside (`startup::reconcile`)
//! and whose jobs run again: the same guarantee as a single commit.
//!
//! There is no thread of its own (the classic write queue): every upload's blocking task
//! waits until its own commit is done; one that finds no leader takes the oldest pending
//! commits as one group, commits them, gives up the lead and wakes the others, one of which
//! leads the next group. No task outlives its upload, and none waits for later commits.

use super::lock;
use crate::book::JobRecord;
use crate::error::{CoordinatorError, StoreError};
use crate::rowfile;
use crate::store::{JobStore, ResultEntry};
use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex};
use tokio::sync::oneshot;

/// Most commits one group makes (bounds the leader's turn and the log write).
pub const MAX_GROUP: usize = 256;

/// One upload's commit waiting for its group.
pub(crate) struct PendingCommit {
    /// The job's Done record.
    pub record: JobRecord,
    /// Its result index entry.
    pub entry: ResultEntry,
    /// The row file, already fsynced and renamed to its final name.
    pub path: PathBuf,
    /// Where the outcome goes.
    pub reply: oneshot::Sender<Result<PathBuf, CoordinatorError>>,
}

#[derive(Default)]
struct Queue {
    /// Commits waiting for a group, in submission order, with their sequence numbers.
    pending: Vec<(u64, PendingCommit)>,
    /// The sequence number the next submission gets.
    next_seq: u64,
    /// Every commit with a smaller sequence number has been made (or failed) and answered.
    done_below: u64,
    leader: bool,
}

/// The commit queue ([`Shared::commits`](super::Shared)).
#[derive(Default)]
pub struct GroupCommit {
    queue: Mutex<Queue>,
    /// Woken when a group is done (waiting submitters check whether theirs was in it, or lead).
    turn: Condvar,
    /// Groups committed and commits in them (metrics, tests).
    stats: Mutex<(u64, u64)>,
}

impl GroupCommit {
    /// Queues a commit and returns once it has been made (or has failed) and answered on its
    /// `reply`. Whoever finds no leader leads: it commits the oldest pending commits as one
    /// group, then gives up the lead; so a submitter leads only until its own commit is done
    /// and never waits for later ones. Blocking (fsyncs): call from a blocking task.
    pub(crate) fn submit(&self, p: PendingCommit, store: &dyn JobStore, rows_dir: &Path) {
        let mut q = lock(&self.queue);
        let seq = q.next_seq;
        q.next_seq += 1;
        q.pending.push((seq, p));
        loop {
            if q.done_below > seq {
                return;
            }
            if q.leader {
                q = self.turn.wait(q).unwrap_or_else(|e| e.into_inner());
                continue;
            }
            q.leader = true;
            let n = q.pending.len().min(MAX_GROUP);
            let group: Vec<(u64, PendingCommit)> = q.pending.drain(..n).collect();
            drop(q);
            let last = group.last().map_or(0, |g| g.0);
            {
                let mut s = lock(&self.stats);
                s.0 += 1;
                s.1 += group.len() as u64;
            }
            commit_group(group.into_iter().map(|g| g.1).collect(), store, rows_dir);
            q = lock(&self.queue);
            q.done_below = last + 1;
            q.leader = false;
            self.turn.notify_all();
        }
    }

    /// (groups, commits) made so far.
    pub fn stats(&self) -> (u64, u64) {
        *lock(&self.stats)
    }
}

/// Makes one group durable and answers each of its commits.
fn commit_group(group: Vec<PendingCommit>, store: &dyn JobStore, rows_dir: &Path) {
    // The renames first: the index must never name a file that a crash can take back.
    if let Err(e) = rowfile::sync_dir(rows_dir) {
        return fail_all(group, rows_dir, &CoordinatorError::from(e));
    }
    let mut staged = Vec::with_capacity(group.len());
    for p in group {
        match store.commit_unflushed(&p.record, &p.entry) {
            Ok(()) => staged.push(p),
            Err(e) => {
                // Not indexed: the job uploads again. Keep the file out of rows/, which
                // export and report list (a restart would move it aside too).
                crate::startup::move_aside(rows_dir, &p.path, "orphaned");
                let _ = p.reply.send(Err(e.into()));
            }
        }
    }
    if staged.is_empty() {
        return;
    }
    if let Err(e) = store.flush() {
        return fail_all(staged, rows_dir, &CoordinatorError::from(e));
    }
    // The commit log that export and report read (the index is the authority; a failed
    // append only hides the files from them until the next start rewrites it).
    let names: Vec<&str> = staged.iter().map(|p| p.entry.file.as_str()).collect();
    if let Err(e) = rowfile::append_commit_log_many(rows_dir, &names, true) {
        tracing::warn!(cause = %e, "appending to the commit log failed");
    }
    for p in staged {
        let _ = p.reply.send(Ok(p.path));
    }
}

/// Answers every commit of a group with the error, its files moved aside.
fn fail_all(group: Vec<PendingCommit>, rows_dir: &Path, e: &CoordinatorError) {
    tracing::error!(cause = %e, commits = group.len(), "group commit failed");
    for p in group {
        crate::startup::move_aside(rows_dir, &p.path, "orphaned");
        let _ = p.reply.send(Err(copy_error(e)));
    }
}

/// A copy of a commit error for each commit of the group, keeping what the storage-fault
/// classifier reads (`storage::classify`: the variant and the I/O error kind and OS code).
fn copy_error(e: &CoordinatorError) -> CoordinatorError {
    let io = |s: &std::io::Error| match s.raw_os_error() {
        Some(code) => std::io::Error::from_raw_os_error(code),
        None => std::io::Error::new(s.kind(), s.to_string()),
    };
    match e {
        CoordinatorError::RowFile(rowfile::RowFileError::Io { path, source }) => {
            CoordinatorError::RowFile(rowfile::RowFileError::Io {
                path: path.clone(),
                source: io(source),
            })
        }
        CoordinatorError::Store(StoreError::Sled(s)) => {
            CoordinatorError::Store(StoreError::Sled(s.clone()))
        }
        CoordinatorError::Store(StoreError::Transaction(t)) => {
            CoordinatorError::Store(StoreError::Transaction(t.clone()))
        }
        other => CoordinatorError::Task(format!("group commit: {other}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::MemoryStore;
    use shearfarm_proto::JobKey;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::SeqCst};

    /// A memory store that counts flushes, can take a while per transaction (so that commits
    /// submitted together queue behind a leader) and can fail its flushes as a full disk does.
    #[derive(Default)]
    struct TestStore {
        inner: MemoryStore,
        commit_ms: u64,
        flushes: AtomicU64,
        /// Flushes fail with ENOSPC (as a sled I/O error, what a full disk gives).
        full: AtomicBool,
    }

    impl JobStore for TestStore {
        fn campaign(&self) -> Result<Option<crate::store::StoredCampaign>, StoreError> {
            self.inner.campaign()
        }
        fn init(
            &self,
            c: &crate::store::StoredCampaign,
            jobs: &[JobRecord],
        ) -> Result<(), StoreError> {
            self.inner.init(c, jobs)
        }
        fn jobs(&self) -> Result<Vec<JobRecord>, StoreError> {
            self.inner.jobs()
        }
        fn put_jobs(&self, r: &[JobRecord]) -> Result<(), StoreError> {
            self.inner.put_jobs(r)
        }
        fn commit(&self, r: &JobRecord, e: &ResultEntry) -> Result<(), StoreError> {
            std::thread::sleep(std::time::Duration::from_millis(self.commit_ms));
            self.inner.commit(r, e)
        }
        fn uncommit(&self, r: &JobRecord) -> Result<(), StoreError> {
            self.inner.uncommit(r)
        }
        fn results(&self) -> Result<Vec<ResultEntry>, StoreError> {
            self.inner.results()
        }
        fn flush(&self) -> Result<(), StoreError> {
            self.flushes.fetch_add(1, SeqCst);
            if self.full.load(SeqCst) {
                return Err(StoreError::Sled(sled::Error::Io(
                    std::io::Error::from_raw_os_error(28),
                )));
            }
            self.inner.flush()
        }
        fn clear(&self) -> Result<(), StoreError> {
            self.inner.clear()
        }
    }

    /// A pending commit of job (region, 0) whose "row file" exists in `dir`.
    fn pending(
        dir: &Path,
        region: u64,
    ) -> (
        PendingCommit,
        oneshot::Receiver<Result<PathBuf, CoordinatorError>>,
    ) {
        let key = JobKey {
            region,
            realisation: 0,
        };
        let file = rowfile::file_name(key);
        let path = dir.join(&file);
        std::fs::write(&path, b"rows").unwrap();
        let mut record = JobRecord::new(key);
        record.state = crate::book::JobState::Done;
        record.rows = 1;
        let entry = ResultEntry {
            region,
            realisation: 0,
            attempt: 1,
            epoch: 1,
            rows: 1,
            digest: 7,
            file,
            committed_ms: 0,
        };
        let (tx, rx) = oneshot::channel();
        (
            PendingCommit {
                record,
                entry,
                path,
                reply: tx,
            },
            rx,
        )
    }

    #[test]
    fn commits_submitted_together_share_groups_and_every_one_is_durable() {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(TestStore {
            commit_ms: 2,
            ..Default::default()
        });
        let gc = Arc::new(GroupCommit::default());
        let n = 64u64;
        let barrier = Arc::new(std::sync::Barrier::new(n as usize));
        let handles: Vec<_> = (0..n)
            .map(|r| {
                let (p, rx) = pending(dir.path(), r);
                let (gc, store, barrier, d) = (
                    gc.clone(),
                    store.clone(),
                    barrier.clone(),
                    dir.path().to_owned(),
                );
                std::thread::spawn(move || {
                    barrier.wait();
                    gc.submit(p, store.as_ref(), &d);
                    rx.blocking_recv().unwrap()
                })
            })
            .collect();
        for h in handles {
            let path = h.join().unwrap().expect("committed");
            assert!(path.exists());
        }
        let (groups, commits) = gc.stats();
        assert_eq!(commits, n);
        // 64 threads each taking 2 ms in the store: they cannot all have led alone.
        assert!(groups < n, "{groups} groups for {n} commits");
        assert_eq!(store.flushes.load(SeqCst), groups, "one flush per group");
        assert_eq!(store.results().unwrap().len(), n as usize);
        let logged = rowfile::committed_files(dir.path()).unwrap().unwrap();
        assert_eq!(logged.len(), n as usize);
    }

    #[test]
    fn a_failed_flush_fails_every_commit_of_its_group_as_a_disk_full_fault() {
        let dir = tempfile::tempdir().unwrap();
        // Transactions pass, the flush fails: the failure comes after the group is staged.
        let store = Arc::new(TestStore::default());
        store.full.store(true, SeqCst);
        let gc = Arc::new(GroupCommit::default());
        // Three commits queued behind a (simulated) busy leader, then the leader's turn.
        let d = dir.path().to_owned();
        let mut rxs = Vec::new();
        lock(&gc.queue).leader = true;
        let waiting: Vec<_> = (0..3)
            .map(|r| {
                let (p, rx) = pending(dir.path(), r);
                rxs.push(rx);
                let (gc, store, d) = (gc.clone(), store.clone(), d.clone());
                std::thread::spawn(move || gc.submit(p, store.as_ref(), &d))
            })
            .collect();
        while lock(&gc.queue).pending.len() < 3 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        lock(&gc.queue).leader = false;
        let (p, rx) = pending(dir.path(), 3);
        gc.submit(p, store.as_ref(), dir.path());
        rxs.push(rx);
        for t in waiting {
            t.join().unwrap();
        }
        assert_eq!(gc.stats(), (1, 4), "one group of all four");
        for (r, rx) in rxs.into_iter().enumerate() {
            let e = rx.blocking_recv().unwrap().expect_err("the flush failed");
            assert_eq!(
                crate::grpc::storage::classify(&e),
                Some((crate::grpc::storage::FaultSource::State, true)),
                "commit {r}: {e}"
            );
            let name = rowfile::file_name(JobKey {
                region: r as u64,
                realisation: 0,
            });
            assert!(!dir.path().join(&name).exists(), "{name} left in rows/");
        }
        // Moved aside, not lost, and none listed as committed.
        assert_eq!(
            std::fs::read_dir(dir.path().join("orphaned"))
                .unwrap()
                .count(),
            4
        );
        assert!(rowfile::committed_files(dir.path()).unwrap().is_none());
    }

    #[test]
    fn copies_of_a_row_file_error_keep_the_disk_full_code() {
        let e = CoordinatorError::RowFile(rowfile::RowFileError::Io {
            path: "rows/x".into(),
            source: std::io::Error::from_raw_os_error(28),
        });
        let c = copy_error(&e);
        assert_eq!(
            crate::grpc::storage::classify(&c),
            crate::grpc::storage::classify(&e)
        );
        assert!(crate::grpc::storage::classify(&c).unwrap().1);
    }
}
