//! State-machine tests with injected time (ms) and no network.

use super::*;

const TTL: i64 = 10_000;

fn key(r: u64, s: u8) -> JobKey {
    JobKey {
        region: r,
        realisation: s,
    }
}

fn book(n: u64) -> JobBook {
    let keys: Vec<JobKey> = (0..n)
        .flat_map(|r| (0..2).map(move |s| key(r, s)))
        .collect();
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

#[test]
fn leases_in_order_with_increasing_epochs_and_deadline() {
    let mut b = book(2);
    let (g, rec) = b.lease("w1", 1000).unwrap();
    assert_eq!(
        g,
        Grant {
            key: key(0, 0),
            attempt: 1,
            epoch: 1,
            deadline_ms: 1000 + TTL
        }
    );
    assert_eq!(rec.state, JobState::Leased);
    assert_eq!(rec.worker.as_deref(), Some("w1"));
    assert_eq!(b.lease("w2", 1000).unwrap().0.key, key(0, 1));
    assert_eq!(
        b.counts(),
        StateCounts {
            pending: 2,
            leased: 2,
            ..Default::default()
        }
    );
    b.lease("w1", 1000).unwrap();
    b.lease("w1", 1000).unwrap();
    assert!(b.lease("w1", 1000).is_none());
    assert!(!b.is_finished());
}

#[test]
fn heartbeat_extends_and_fences() {
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    assert_eq!(
        b.heartbeat("w1", g.key, g.epoch, 5000),
        HeartbeatOutcome::Held(5000 + TTL)
    );
    // Not expired at the original deadline any more.
    assert!(b.expire(TTL).is_empty());
    assert_eq!(
        b.heartbeat("w2", g.key, g.epoch, 5000),
        HeartbeatOutcome::Lost
    );
    assert_eq!(
        b.heartbeat("w1", g.key, g.epoch + 1, 5000),
        HeartbeatOutcome::Lost
    );
    assert_eq!(
        b.heartbeat("w1", key(9, 0), 1, 5000),
        HeartbeatOutcome::Lost
    );
    // Expires at the extended deadline; the job is requeued at the front with epoch + 1 next.
    let exp = b.expire(5000 + TTL);
    assert_eq!(exp.len(), 1);
    assert_eq!(exp[0].state, JobState::Pending);
    assert_eq!(exp[0].lost, 1);
    assert!(
        exp[0]
            .last_error
            .as_deref()
            .unwrap()
            .contains("worker lost")
    );
    assert_eq!(
        b.heartbeat("w1", g.key, g.epoch, 5000 + TTL),
        HeartbeatOutcome::Lost
    );
    let (g2, _) = b.lease("w2", 20_000).unwrap();
    assert_eq!((g2.key, g2.epoch, g2.attempt), (g.key, 2, 1));
}

#[test]
fn abandon_is_free_and_requeues_first() {
    let mut b = book(2);
    let (g, _) = b.lease("w1", 0).unwrap();
    assert!(matches!(
        b.abandon("w1", g.key, 7, "x"),
        Err(BookError::StaleEpoch { .. })
    ));
    assert!(matches!(
        b.abandon("w9", g.key, g.epoch, "x"),
        Err(BookError::NotHolder { .. })
    ));
    let rec = b.abandon("w1", g.key, g.epoch, "SIGTERM").unwrap();
    assert_eq!(
        (rec.state, rec.failures, rec.requeues, rec.lost),
        (JobState::Pending, 0, 1, 0)
    );
    let (g2, _) = b.lease("w2", 0).unwrap();
    assert_eq!((g2.key, g2.attempt, g2.epoch), (g.key, 1, 2));
    // Abandoning again is refused: not leased by w1 any more.
    assert!(b.abandon("w1", g.key, g.epoch, "").is_err());
}

#[test]
fn job_errors_are_charged_and_fail_after_max_attempts() {
    let mut b = JobBook::new(
        [key(0, 0)],
        LeasePolicy {
            ttl_ms: TTL,
            max_attempts: 2,
            max_lost: 1,
            stall_ms: 0,
            max_job_ms: 0,
        },
    );
    let (g, _) = b.lease("w1", 0).unwrap();
    let r = b
        .fail("w1", g.key, g.epoch, FailureKind::JobError, "boom")
        .unwrap();
    assert_eq!((r.state, r.failures), (JobState::Pending, 1));
    // A worker error is not charged.
    let (g, _) = b.lease("w1", 0).unwrap();
    assert_eq!(g.attempt, 2);
    let r = b
        .fail("w1", g.key, g.epoch, FailureKind::WorkerError, "oom")
        .unwrap();
    assert_eq!((r.state, r.failures, r.requeues), (JobState::Pending, 1, 1));
    assert!(r.last_error.as_deref().unwrap().contains("oom"));
    let (g, _) = b.lease("w1", 0).unwrap();
    let r = b
        .fail("w1", g.key, g.epoch, FailureKind::JobError, "boom again")
        .unwrap();
    assert_eq!((r.state, r.failures), (JobState::Failed, 2));
    assert!(r.last_error.as_deref().unwrap().contains("boom again"));
    assert_eq!(b.counts().failed, 1);
    // retry_failed gives a fresh budget.
    let re = b.retry_failed();
    assert_eq!(re.len(), 1);
    let (g, _) = b.lease("w1", 0).unwrap();
    assert_eq!(g.attempt, 1);
}

#[test]
fn lost_leases_beyond_cap_fail() {
    let mut b = book(1);
    b.lease("w1", 0).unwrap();
    b.expire(TTL);
    b.lease("w1", TTL).unwrap();
    let r = b.expire(2 * TTL);
    assert_eq!((r[0].state, r[0].lost), (JobState::Failed, 2));
}

#[test]
fn upload_accept_duplicate_and_stale() {
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    // unknown lease, wrong worker, stale epoch
    assert!(matches!(
        b.begin_upload("w1", key(0, 1), 1),
        Err(BookError::StaleEpoch { .. })
    ));
    assert!(matches!(
        b.begin_upload("w1", key(5, 0), 1),
        Err(BookError::UnknownJob { .. })
    ));
    assert!(matches!(
        b.begin_upload("w2", g.key, g.epoch),
        Err(BookError::NotHolder { .. })
    ));
    assert_eq!(
        b.begin_upload("w1", g.key, g.epoch),
        Ok(UploadCheck::Accept)
    );
    assert!(matches!(
        b.begin_upload("w1", g.key, g.epoch),
        Err(BookError::UploadInProgress { .. })
    ));
    assert_eq!(
        b.begin_commit("w1", g.key, g.epoch),
        Ok(UploadCheck::Accept)
    );
    // Committing jobs do not expire.
    assert!(b.expire(10 * TTL).is_empty());
    assert_eq!(b.done_record(g.key, 30).unwrap().state, JobState::Done);
    let r = b.complete(g.key, g.epoch, 30).unwrap();
    assert_eq!((r.state, r.rows), (JobState::Done, 30));
    assert_eq!(
        b.begin_upload("w1", g.key, g.epoch),
        Ok(UploadCheck::Duplicate)
    );
    assert_eq!(b.begin_upload("w7", g.key, 99), Ok(UploadCheck::Duplicate));
    assert_eq!(b.heartbeat("w1", g.key, g.epoch, 0), HeartbeatOutcome::Done);
}

#[test]
fn expired_lease_may_upload_until_regranted() {
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    b.expire(TTL);
    // Nobody re-leased it: the late upload is accepted and takes the job off the queue.
    assert_eq!(
        b.begin_upload("w1", g.key, g.epoch),
        Ok(UploadCheck::Accept)
    );
    assert_eq!(
        b.begin_commit("w1", g.key, g.epoch),
        Ok(UploadCheck::Accept)
    );
    assert_eq!(b.counts().leased, 1);
    assert_ne!(b.lease("w2", TTL).map(|g| g.0.key), Some(g.key));
    b.complete(g.key, g.epoch, 1).unwrap();
    assert_eq!(b.counts().done, 1);

    // Re-leased to someone else: the old epoch is stale.
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    b.expire(TTL);
    let (g2, _) = b.lease("w2", TTL).unwrap();
    assert_eq!(g2.key, g.key);
    assert!(matches!(
        b.begin_upload("w1", g.key, g.epoch),
        Err(BookError::StaleEpoch { current: 2, .. })
    ));
}

#[test]
fn regrant_during_upload_makes_commit_stale() {
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    assert_eq!(
        b.begin_upload("w1", g.key, g.epoch),
        Ok(UploadCheck::Accept)
    );
    b.expire(TTL);
    let (g2, _) = b.lease("w2", TTL).unwrap();
    assert!(b.begin_commit("w1", g.key, g.epoch).is_err());
    b.end_upload(g.key, g.epoch);
    // The new holder can upload.
    assert_eq!(
        b.begin_upload("w2", g2.key, g2.epoch),
        Ok(UploadCheck::Accept)
    );
}

#[test]
fn aborted_commit_releases_the_upload() {
    let mut b = book(1);
    let (g, _) = b.lease("w1", 0).unwrap();
    b.begin_upload("w1", g.key, g.epoch).unwrap();
    b.begin_commit("w1", g.key, g.epoch).unwrap();
    b.abort_commit(g.key, g.epoch);
    assert_eq!(b.get(g.key).unwrap().state, JobState::Leased);
    assert_eq!(b.expire(TTL).len(), 1);
}

#[test]
fn cancel_and_finish() {
    let mut b = book(2);
    let (g, _) = b.lease("w1", 0).unwrap();
    let c = b.cancel();
    assert_eq!(c.len(), 4);
    assert!(b.is_finished());
    assert_eq!(
        b.heartbeat("w1", g.key, g.epoch, 1),
        HeartbeatOutcome::Cancelled
    );
    assert!(b.lease("w1", 1).is_none());
    assert!(matches!(
        b.begin_upload("w1", g.key, g.epoch),
        Err(BookError::WrongState { .. })
    ));
}

#[test]
fn restore_from_records_and_restart_grace() {
    let mut b = book(2);
    let (g, _) = b.lease("w1", 0).unwrap();
    b.begin_upload("w1", g.key, g.epoch).unwrap();
    b.begin_commit("w1", g.key, g.epoch).unwrap();
    b.complete(g.key, g.epoch, 3).unwrap();
    let (g2, _) = b.lease("w2", 0).unwrap();
    let records: Vec<JobRecord> = b.records().cloned().collect();
    let mut r = JobBook::from_records(records, b.policy());
    assert_eq!(r.counts(), b.counts());
    let graced = r.grant_restart_grace(5000, 60_000);
    assert_eq!(graced.len(), 1);
    assert_eq!(graced[0].deadline_ms, 65_000);
    assert!(r.expire(TTL + 1).is_empty());
    // The worker that kept running heartbeats and uploads under its old epoch.
    assert_eq!(
        r.heartbeat("w2", g2.key, g2.epoch, 6000),
        HeartbeatOutcome::Held(65_000)
    );
    assert_eq!(
        r.begin_upload("w2", g2.key, g2.epoch),
        Ok(UploadCheck::Accept)
    );
    // Pending jobs are granted in key order with their next epoch.
    let (g3, _) = r.lease("w3", 6000).unwrap();
    assert_eq!((g3.key, g3.epoch), (key(1, 0), 1));
    assert_eq!(r.next_deadline(), Some(6000 + TTL));
}
