//! Handler tests of storage faults (issue 17, defect 5: a full disk). The state database's
//! writes fail through [`crate::store::FaultyStore`] (ENOSPC, raw OS error 28); the row files'
//! writes fail for real, with the rows directory replaced by a plain file (every create in it
//! fails, also for root). No socket; a memory store; the background tasks run.
//!
//! The waits carry a generous timeout only so that a regression fails instead of hanging the
//! suite; nothing here asserts on timing.

use super::test_support::{
    HANG_GUARD, key_of, register, try_lease as lease, try_upload, wait_finished,
};
use super::*;
use crate::store::FaultSwitch;
use crate::{Campaign, ServeConfig, StoreKind};

const N_OBJ: u32 = 5;

fn coordinator(dir: &std::path::Path, switch: &FaultSwitch) -> Coordinator {
    let toml = format!(
        "name = \"s\"\npreset = \"basic-0.02\"\nobjects_per_region = {N_OBJ}\n[regions]\npixels = [10]\n[lease]\nttl_s = 60\nheartbeat_s = 10\nmax_attempts = 2\nmax_worker_lost = 1\n[output]\nlive_replicates = 0\nbootstrap_replicates = 4\n"
    );
    let c = Campaign::from_toml(&toml).unwrap();
    let mut cfg = ServeConfig::new(c, toml, dir.join("state"));
    cfg.store = StoreKind::Memory;
    cfg.out_dir = Some(dir.join("out"));
    cfg.store_faults = Some(switch.clone());
    let c = Coordinator::open(&cfg).unwrap();
    c.shared.storage_probe_ms.store(20, Ordering::Relaxed);
    c.spawn_background();
    c
}

async fn wait_fault_cleared(c: &Coordinator) {
    tokio::time::timeout(HANG_GUARD, async {
        while c.storage_fault().is_some() {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await
    .expect("the storage fault never cleared");
}

/// The refusal every worker call gets during a fault: RESOURCE_EXHAUSTED with a retry hint
/// and the fault's explanation (a worker keeps its lease and waits; not the transient
/// INTERNAL it used to retry at once, forever).
fn assert_fault_refusal(s: &tonic::Status) {
    assert_eq!(s.code(), tonic::Code::ResourceExhausted, "{s:?}");
    assert!(s.message().contains("storage fault"), "{}", s.message());
    assert_eq!(
        s.metadata()
            .get(super::worker::RETRY_AFTER_MS)
            .and_then(|v| v.to_str().ok()),
        Some(storage::FAULT_RETRY_MS.to_string().as_str())
    );
}

/// Leases and commits every remaining job; returns how many.
async fn finish_all(c: &Coordinator, w: &str) -> usize {
    let mut n = 0;
    loop {
        let r = lease(c, w).await.unwrap();
        let Some(g) = r.grant else { break };
        let up = upload(c, w, &g).await.unwrap();
        assert_eq!(up.outcome, pb::UploadOutcome::Committed as i32);
        n += 1;
    }
    n
}

async fn upload(
    c: &Coordinator,
    w: &str,
    g: &pb::JobGrant,
) -> Result<pb::UploadResponse, tonic::Status> {
    try_upload(c, w, g, N_OBJ).await
}

/// A lease call while the state database cannot be written: the grant is not made (nothing
/// changes in the book), so no lease exists that nobody holds — before the fix the book said
/// Leased to a worker that got an error, the lease expired later and counted as lost.
#[tokio::test]
async fn a_lease_that_cannot_be_persisted_leaves_no_unowned_lease() {
    let d = tempfile::tempdir().unwrap();
    let sw = FaultSwitch::new();
    let c = coordinator(d.path(), &sw);
    let w = register(&c).await;
    let first = lock(&c.shared.book).records().next().unwrap().key();
    sw.set(true);
    // Whatever the answer is, it carries no grant.
    if let Ok(r) = lease(&c, &w).await {
        assert!(r.grant.is_none());
    }
    assert!(sw.failed_writes() > 0, "the grant tried to write");
    let rec = lock(&c.shared.book).get(first).unwrap().clone();
    assert_eq!(rec.state, crate::book::JobState::Pending);
    assert_eq!(rec.epoch, 0);
    assert_eq!(c.counts().leased, 0);
    sw.set(false);
    let g = tokio::time::timeout(HANG_GUARD, async {
        loop {
            if let Ok(r) = lease(&c, &w).await
                && let Some(g) = r.grant
            {
                return g;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("leasing never resumed");
    assert_eq!((key_of(&g), g.epoch), (first, 1));
    assert_eq!(c.counts().leased, 1);
}

/// A row file cannot be written (the rows directory is gone: every create fails, as on a full
/// disk): the upload is refused with the fault, nothing is charged, leasing stops, the status
/// and metrics show the fault, leases do not expire; once the directory is back a probe
/// succeeds, leasing resumes by itself and the same lease commits. The campaign then finishes
/// with every job done once. Before the fix the upload got INTERNAL, which workers retried at
/// once, and leasing went on as if nothing happened.
#[tokio::test]
async fn a_row_file_write_fault_stops_leasing_and_clears_by_itself() {
    let d = tempfile::tempdir().unwrap();
    let sw = FaultSwitch::new();
    let c = coordinator(d.path(), &sw);
    let w = register(&c).await;
    let g = lease(&c, &w).await.unwrap().grant.unwrap();
    let rows = c.shared.rows_dir.clone();
    let aside = d.path().join("rows.aside");
    if rows.exists() {
        std::fs::rename(&rows, &aside).unwrap();
    } else {
        std::fs::create_dir_all(&aside).unwrap();
    }
    std::fs::create_dir_all(rows.parent().unwrap()).unwrap();
    std::fs::write(&rows, b"not a directory").unwrap();

    let e = upload(&c, &w, &g).await.unwrap_err();
    assert_fault_refusal(&e);
    let f = c.storage_fault().expect("a storage fault");
    assert_eq!(f.source, storage::FaultSource::Rows);
    let p = c.progress();
    assert!(
        p.storage_fault.contains("writing row files failed"),
        "{}",
        p.storage_fault
    );
    assert!(crate::client::format_progress(&p).contains("STORAGE FAULT"));
    assert!(crate::metrics::render(&c).contains("shearfarm_storage_fault 1"));
    let r = lease(&c, &w).await.unwrap();
    assert!(r.grant.is_none(), "no lease during a storage fault");
    assert_eq!(r.retry_after_ms, storage::FAULT_RETRY_MS);
    assert_fault_refusal(&upload(&c, &w, &g).await.unwrap_err());
    // Nothing charged, the lease still held, no lease expired even when overdue.
    let key = key_of(&g);
    let rec = lock(&c.shared.book).get(key).unwrap().clone();
    assert_eq!(
        (rec.state, rec.epoch, rec.failures, rec.lost),
        (crate::book::JobState::Leased, g.epoch, 0, 0)
    );
    lock(&c.shared.book).grant_restart_grace(0, 0);
    assert_eq!(c.expire_now().unwrap(), 0);
    // The probe keeps failing while the directory is unusable.
    assert!(c.probe_storage().is_err());

    std::fs::remove_file(&rows).unwrap();
    std::fs::rename(&aside, &rows).unwrap();
    wait_fault_cleared(&c).await;
    assert!(c.progress().storage_fault.is_empty());
    assert!(crate::metrics::render(&c).contains("shearfarm_storage_fault 0"));
    // The same lease commits (its deadline was renewed when the fault cleared).
    let up = upload(&c, &w, &g).await.unwrap();
    assert_eq!(up.outcome, pb::UploadOutcome::Committed as i32);
    let total = c.counts().total() as usize;
    assert_eq!(finish_all(&c, &w).await, total - 1);
    wait_finished(&c).await;
    let files = crate::rowfile::list(&rows).unwrap();
    assert_eq!(files.len(), total);
    assert_eq!(c.counts().done as usize, total);
    assert!(
        lock(&c.shared.book)
            .records()
            .all(|r| r.failures == 0 && r.lost == 0)
    );
}

/// The state database's commit fails (ENOSPC from the store): the upload is refused with the
/// fault, the job stays leased and uncharged, the fault says a restart is needed when the
/// database is sled; with writes working again (this store recovers, unlike sled) the probe
/// clears it and the upload commits; the earlier, unindexed row file is replaced.
#[tokio::test]
async fn a_state_write_fault_is_reported_and_the_job_commits_once_writes_work() {
    let d = tempfile::tempdir().unwrap();
    let sw = FaultSwitch::new();
    let c = coordinator(d.path(), &sw);
    let w = register(&c).await;
    let g = lease(&c, &w).await.unwrap().grant.unwrap();
    sw.set(true);
    let e = upload(&c, &w, &g).await.unwrap_err();
    assert_fault_refusal(&e);
    let f = c.storage_fault().expect("a storage fault");
    assert_eq!(f.source, storage::FaultSource::State);
    assert!(f.disk_full, "ENOSPC is reported as a full disk");
    assert!(
        f.message().contains("restart the coordinator"),
        "{}",
        f.message()
    );
    assert!(
        c.shared.store.results().unwrap().is_empty(),
        "nothing indexed"
    );
    // The row file written before the failed state commit is not left in rows/ (export and
    // report list rows/): it is moved to rows/orphaned/.
    assert!(
        crate::rowfile::list(&c.shared.rows_dir).unwrap().is_empty(),
        "an unindexed row file is listed in rows/"
    );
    assert_eq!(
        std::fs::read_dir(c.shared.rows_dir.join("orphaned"))
            .map(|d| d.count())
            .unwrap_or(0),
        1
    );
    let rec = lock(&c.shared.book).get(key_of(&g)).unwrap().clone();
    assert_eq!(
        (rec.state, rec.failures),
        (crate::book::JobState::Leased, 0)
    );
    assert!(lease(&c, &w).await.unwrap().grant.is_none());
    sw.set(false);
    wait_fault_cleared(&c).await;
    let up = upload(&c, &w, &g).await.unwrap();
    assert_eq!(up.outcome, pb::UploadOutcome::Committed as i32);
    assert_eq!(c.shared.store.results().unwrap().len(), 1);
    let total = c.counts().total() as usize;
    assert_eq!(finish_all(&c, &w).await, total - 1);
    wait_finished(&c).await;
    assert_eq!(c.shared.store.results().unwrap().len(), total);
}
