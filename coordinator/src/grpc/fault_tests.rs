//! Handler tests of the fault cases of issue 17 with the background tasks running (aggregator,
//! reaper): the end of a campaign after RetryFailed, a failing finalize, a corrupt row file at
//! summary time, Abandon/Fail during a commit. No socket; a memory store.
//!
//! The waits on `finished` carry a generous timeout only so that a regression fails instead
//! of hanging the suite; nothing here asserts on timing.

use super::test_support::{HANG_GUARD, key_of, register, try_lease, try_upload, wait_finished};
use super::*;
use crate::{Campaign, ServeConfig, StoreKind};
use pb::campaign_server::Campaign as _;
use pb::worker_server::Worker as _;
use tonic::{Code, Request};

const N_OBJ: u32 = 6;

fn coordinator(dir: &std::path::Path, max_attempts: u32) -> Coordinator {
    let toml = format!(
        "name = \"f\"\npreset = \"basic-0.02\"\nobjects_per_region = {N_OBJ}\n[regions]\npixels = [10, 11]\n[lease]\nttl_s = 60\nheartbeat_s = 10\nmax_attempts = {max_attempts}\nmax_worker_lost = 3\n[output]\nlive_replicates = 0\nbootstrap_replicates = 4\n"
    );
    let c = Campaign::from_toml(&toml).unwrap();
    let mut cfg = ServeConfig::new(c, toml, dir.join("state"));
    cfg.store = StoreKind::Memory;
    cfg.out_dir = Some(dir.join("out"));
    let c = Coordinator::open(&cfg).unwrap();
    c.spawn_background();
    c
}

async fn lease(c: &Coordinator, w: &str) -> Option<pb::JobGrant> {
    try_lease(c, w).await.unwrap().grant
}

async fn upload(c: &Coordinator, w: &str, g: &pb::JobGrant) -> pb::UploadResponse {
    try_upload(c, w, g, N_OBJ).await.unwrap()
}

async fn fail(c: &Coordinator, w: &str, g: &pb::JobGrant) -> pb::FailResponse {
    c.fail(Request::new(pb::FailRequest {
        worker_id: w.into(),
        key: g.key,
        epoch: g.epoch,
        class: pb::FailureClass::JobError as i32,
        message: "measurement failed".into(),
    }))
    .await
    .unwrap()
    .into_inner()
}

/// Commits every job except `skip` (by key); returns the grants of the skipped ones.
async fn commit_all_but(c: &Coordinator, w: &str, skip: &[JobKey]) -> Vec<pb::JobGrant> {
    let mut held = Vec::new();
    while let Some(g) = lease(c, w).await {
        if skip.contains(&key_of(&g)) {
            held.push(g);
        } else {
            let r = upload(c, w, &g).await;
            assert_eq!(r.outcome, pb::UploadOutcome::Committed as i32);
        }
    }
    held
}

fn summary_json(c: &Coordinator) -> serde_json::Value {
    let s = std::fs::read_to_string(c.shared.out_dir.join("summary.json")).unwrap();
    serde_json::from_str(&s).unwrap()
}

/// Defect 3: RetryFailed after the campaign ended, and the retried job fails again: the
/// done count is unchanged, yet the campaign must settle again and write a new summary.
#[tokio::test]
async fn retry_failed_after_the_end_settles_again_when_the_retry_fails() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path(), 1);
    let w = register(&c).await;
    let bad = JobKey {
        region: 11,
        realisation: 2,
    };
    let held = commit_all_but(&c, &w, &[bad]).await;
    assert_eq!(held.len(), 1);
    assert_eq!(
        fail(&c, &w, &held[0]).await.state,
        pb::JobState::Failed as i32
    );
    wait_finished(&c).await;
    assert_eq!(c.counts().failed, 1);
    let first = c.shared.finalize_attempts.load(Ordering::Relaxed);

    let n = c
        .retry_failed(Request::new(pb::RetryFailedRequest {}))
        .await
        .unwrap()
        .into_inner()
        .jobs_requeued;
    assert_eq!(n, 1);
    assert!(!*c.shared.finished.borrow());
    let g = lease(&c, &w).await.expect("the retried job");
    assert_eq!(key_of(&g), bad);
    assert_eq!(fail(&c, &w, &g).await.state, pb::JobState::Failed as i32);
    wait_finished(&c).await;
    assert!(c.shared.finalize_attempts.load(Ordering::Relaxed) > first);
    assert!(lock(&c.shared.summary).is_some());
    let p = c.progress();
    assert!(p.finished && p.jobs_failed == 1 && p.jobs_done == 7);
}

/// Defect 3: a finalize that fails once (here: `summary.json` cannot be replaced) is
/// retried, and the campaign finishes once the obstacle is gone.
#[tokio::test]
async fn a_failed_finalize_is_retried() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path(), 2);
    let w = register(&c).await;
    let blocker = c.shared.out_dir.join("summary.json");
    std::fs::create_dir_all(blocker.join("x")).unwrap();
    assert!(commit_all_but(&c, &w, &[]).await.is_empty());
    // Wait until a finalize was attempted (and failed: summary.json is a directory).
    tokio::time::timeout(HANG_GUARD, async {
        while c.shared.finalize_failures.load(Ordering::Relaxed) == 0 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("no finalize failed");
    assert!(!*c.shared.finished.borrow());
    std::fs::remove_dir_all(&blocker).unwrap();
    wait_finished(&c).await;
    assert!(c.shared.finalize_attempts.load(Ordering::Relaxed) >= 2);
    assert_eq!(summary_json(&c)["is_final"], serde_json::json!(true));
}

/// Defect 6: a committed row file corrupted before the summary is built is not skipped: the
/// job is requeued (file moved to rows/rejected), no summary is written meanwhile, and once it
/// is committed again the summary covers every job.
#[tokio::test]
async fn a_corrupt_row_file_at_summary_time_requeues_its_job() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path(), 2);
    let w = register(&c).await;
    let last = JobKey {
        region: 11,
        realisation: 3,
    };
    let victim = JobKey {
        region: 10,
        realisation: 1,
    };
    let held = commit_all_but(&c, &w, &[last]).await;
    // Flip a byte inside a row of a committed file.
    let p = rowfile::path_for(&c.shared.rows_dir, victim);
    let mut b = std::fs::read(&p).unwrap();
    b[rowfile::HEADER_BYTES + 10] ^= 0x40;
    std::fs::write(&p, b).unwrap();
    upload(&c, &w, &held[0]).await;
    // The aggregator finds the corrupt file when the campaign settles and requeues its job.
    let g = tokio::time::timeout(HANG_GUARD, async {
        loop {
            if let Some(g) = lease(&c, &w).await {
                return g;
            }
            assert!(!*c.shared.finished.borrow(), "finished over a corrupt file");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the corrupt job was never requeued");
    assert_eq!(key_of(&g), victim);
    assert!(!c.shared.out_dir.join("summary.json").exists());
    let rec = lock(&c.shared.book).get(victim).unwrap().clone();
    assert!(rec.last_error.unwrap().contains("committed rows lost"));
    assert_eq!(c.shared.store.results().unwrap().len(), 7);
    let rejected: Vec<_> = std::fs::read_dir(c.shared.rows_dir.join("rejected"))
        .unwrap()
        .flatten()
        .collect();
    assert_eq!(rejected.len(), 1);
    assert_eq!(
        upload(&c, &w, &g).await.outcome,
        pb::UploadOutcome::Committed as i32
    );
    wait_finished(&c).await;
    let s = summary_json(&c);
    assert_eq!(s["is_final"], serde_json::json!(true));
    assert_eq!(c.counts().done, 8);
    assert!(rowfile::verify(&p).is_ok());
}

/// Defect 1 through the handlers: Abandon and Fail during a commit are refused with ABORTED
/// and the commit then completes.
#[tokio::test]
async fn abandon_and_fail_during_a_commit_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path(), 2);
    let w = register(&c).await;
    let g = lease(&c, &w).await.unwrap();
    let k = key_of(&g);
    {
        let mut b = lock(&c.shared.book);
        b.begin_upload(&w, k, g.epoch).unwrap();
        b.begin_commit(&w, k, g.epoch).unwrap();
    }
    let e = c
        .abandon(Request::new(pb::AbandonRequest {
            worker_id: w.clone(),
            key: g.key,
            epoch: g.epoch,
            reason: "drain timeout".into(),
        }))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Aborted, "{e}");
    let e = c
        .fail(Request::new(pb::FailRequest {
            worker_id: w.clone(),
            key: g.key,
            epoch: g.epoch,
            class: pb::FailureClass::WorkerError as i32,
            message: "x".into(),
        }))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Aborted, "{e}");
    let r = lock(&c.shared.book)
        .complete(k, g.epoch, N_OBJ as u64)
        .unwrap();
    assert_eq!(r.state, crate::book::JobState::Done);
}
