//! State-machine tests of the fault cases of issue 17 (injected time, no I/O).

use super::*;

const TTL: i64 = 10_000;

fn key(r: u64, s: u8) -> JobKey {
    JobKey {
        region: r,
        realisation: s,
    }
}

fn book(n: u64) -> JobBook {
    let keys: Vec<JobKey> = (0..n).map(|r| key(r, 0)).collect();
    JobBook::new(
        keys,
        LeasePolicy {
            ttl_ms: TTL,
            max_attempts: 2,
            max_lost: 1,
            stall_ms: 0,
            max_job_ms: 0,
        },
    )
}

/// Defect 1: an Abandon or Fail that arrives while the job's upload is being committed (the
/// worker's drain timed out, or a second SIGTERM dropped its upload call) must not take the
/// job away from the commit: the commit then completes and the job is Done, not wedged.
#[test]
fn abandon_or_fail_during_a_commit_does_not_wedge_the_job() {
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    b.begin_upload("w1", g.key, g.epoch).unwrap();
    b.begin_commit("w1", g.key, g.epoch).unwrap();
    assert!(matches!(
        b.abandon("w1", g.key, g.epoch, "worker shutting down"),
        Err(BookError::CommitInProgress { .. })
    ));
    for kind in [FailureKind::JobError, FailureKind::WorkerError] {
        assert!(matches!(
            b.fail("w1", g.key, g.epoch, kind, "boom"),
            Err(BookError::CommitInProgress { .. })
        ));
    }
    assert_eq!(b.get(g.key).unwrap().state, JobState::Leased);
    let r = b.complete(g.key, g.epoch, 7).unwrap();
    assert_eq!((r.state, r.rows), (JobState::Done, 7));
    assert!(b.is_finished());
    assert_eq!(b.counts().done, 1);
    assert_eq!(b.counts().pending + b.counts().leased, 0);
    assert!(b.lease("w2", 1).is_none());
}

/// Defect 1, second half: once the store says Done, the book follows even if the upload mark
/// was cleared meanwhile (the commit is durable; the book must not keep `committing`).
#[test]
fn a_durable_commit_always_completes_the_book() {
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    b.begin_upload("w1", g.key, g.epoch).unwrap();
    b.begin_commit("w1", g.key, g.epoch).unwrap();
    // Something cleared the upload mark (a stray end_upload of the same epoch).
    b.jobs.get_mut(&g.key).unwrap().uploading = None;
    let r = b.complete(g.key, g.epoch, 3).unwrap();
    assert_eq!(r.state, JobState::Done);
    assert!(b.is_finished());
    // A complete without a commit in progress is still refused.
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    assert!(b.complete(g.key, g.epoch, 3).is_err());
}

fn book_with(stall_ms: i64, max_job_ms: i64) -> JobBook {
    JobBook::new(
        [key(0, 0)],
        LeasePolicy {
            ttl_ms: TTL,
            max_attempts: 2,
            max_lost: 5,
            stall_ms,
            max_job_ms,
        },
    )
}

/// Defect 4: a computation that hangs while its heartbeat task keeps running loses its lease:
/// heartbeats without progress stop extending it, and it expires as a lost lease.
#[test]
fn heartbeats_without_progress_stop_extending_the_lease() {
    let mut b = book_with(30_000, 0);
    let (g, _) = b.lease("w1", 0).unwrap();
    let hb = |b: &mut JobBook, rows, t| b.heartbeat_progress("w1", g.key, g.epoch, Some(rows), t);
    // Progress keeps the lease alive well past the stall time.
    for (i, t) in (5_000..100_000).step_by(5_000).enumerate() {
        assert_eq!(hb(&mut b, i as u64 + 1, t), HeartbeatOutcome::Held(t + TTL));
    }
    // Then rows done stops at 19: extended until 30 s after the last change (t = 95 s).
    let mut last = 0;
    for t in (100_000..200_000).step_by(5_000) {
        match hb(&mut b, 19, t) {
            HeartbeatOutcome::Held(d) => last = d,
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(last, 125_000 + TTL);
    assert!(
        b.stalled_reason(g.key, 200_000)
            .unwrap()
            .contains("no progress")
    );
    let lost = b.expire(200_000);
    assert_eq!(lost.len(), 1);
    assert!(
        lost[0]
            .last_error
            .as_deref()
            .unwrap()
            .contains("no progress"),
        "{lost:?}"
    );
    assert_eq!(lost[0].state, JobState::Pending);
    // A new grant starts its own progress clock.
    let (g2, _) = b.lease("w2", 200_000).unwrap();
    assert_eq!(
        b.heartbeat_progress("w2", g2.key, g2.epoch, Some(0), 205_000),
        HeartbeatOutcome::Held(205_000 + TTL)
    );
}

/// Defect 4: the per-job wall-time limit: past it heartbeats no longer extend the lease,
/// even with progress.
#[test]
fn the_wall_time_limit_ends_the_extensions() {
    let mut b = book_with(0, 60_000);
    let (g, _) = b.lease("w1", 0).unwrap();
    let mut last = 0;
    for (i, t) in (5_000..120_000).step_by(5_000).enumerate() {
        if let HeartbeatOutcome::Held(d) =
            b.heartbeat_progress("w1", g.key, g.epoch, Some(i as u64), t)
        {
            last = d;
        }
    }
    assert_eq!(last, 60_000 + TTL);
    assert!(
        b.stalled_reason(g.key, 120_000)
            .unwrap()
            .contains("wall-time")
    );
    assert_eq!(b.expire(60_000 + TTL).len(), 1);
}

/// Defect 5: a grant whose record cannot be persisted (disk full) changes nothing: no lease
/// that nobody holds (it would expire and count as lost), the job stays first in the queue
/// under its old epoch and is granted normally once writes succeed.
#[test]
fn a_grant_that_fails_to_persist_changes_nothing() {
    let mut b = book(2);
    let before = b.get(key(0, 0)).unwrap().clone();
    let r = b.lease_with("w1", 5, |rec| {
        assert_eq!(rec.state, JobState::Leased);
        assert_eq!(rec.epoch, 1);
        Err("ENOSPC")
    });
    assert_eq!(r, Err("ENOSPC"));
    assert_eq!(b.get(key(0, 0)).unwrap(), &before);
    assert_eq!(b.counts().leased, 0);
    assert_eq!(b.counts().pending, 2);
    assert!(b.expire(i64::MAX / 2).is_empty(), "no lease to expire");
    let mut stored = None;
    let (g, rec) = b
        .lease_with("w2", 7, |rec| {
            stored = Some(rec.clone());
            Ok::<(), &str>(())
        })
        .unwrap()
        .unwrap();
    assert_eq!((g.key, g.epoch), (key(0, 0), 1));
    assert_eq!(stored.as_ref(), Some(&rec));
    assert_eq!(b.get(key(0, 0)).unwrap(), &rec);
    assert_eq!(rec.worker.as_deref(), Some("w2"));
    assert_eq!(b.counts().leased, 1);
}

/// The index of Leased jobs (what expiry, the next deadline and the per-worker counts scan
/// instead of the whole table) follows every transition: lease, abandon, fail, expire,
/// commit, cancel, retry, restored records.
#[test]
fn the_leased_index_follows_every_transition() {
    fn check(b: &JobBook) {
        let scan: Vec<JobKey> = b
            .records()
            .filter(|r| r.state == JobState::Leased)
            .map(|r| r.key())
            .collect();
        let index: Vec<JobKey> = b.leased_records().map(|r| r.key()).collect();
        assert_eq!(index, scan);
        assert_eq!(index.len() as u64, b.counts().leased);
    }
    let mut b = book(6);
    let g: Vec<Grant> = (0..6).map(|_| b.lease("w", 0).unwrap().0).collect();
    check(&b);
    b.abandon("w", g[0].key, g[0].epoch, "x").unwrap();
    b.fail("w", g[1].key, g[1].epoch, FailureKind::JobError, "x")
        .unwrap();
    b.begin_upload("w", g[2].key, g[2].epoch).unwrap();
    b.begin_commit("w", g[2].key, g[2].epoch).unwrap();
    b.complete(g[2].key, g[2].epoch, 1).unwrap();
    check(&b);
    assert_eq!(b.next_deadline(), Some(TTL));
    b.expire(TTL);
    check(&b);
    let restored = JobBook::from_records(b.records().cloned(), b.policy());
    check(&restored);
    b.lease("w", TTL).unwrap();
    b.cancel();
    check(&b);
    b.retry_failed();
    check(&b);
    assert_eq!(b.next_deadline(), None);
}
