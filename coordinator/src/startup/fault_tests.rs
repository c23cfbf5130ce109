//! Restart reconciliation (issue 17, defects 6 and 8): a committed row file that fails its
//! digest, a missing one, and orphan files left by a crash between the rename and the state
//! transaction. sled in a temporary directory, handlers called directly.

use super::tests::{N_OBJ, config, lease, register, upload};
use crate::book::JobState;
use crate::grpc::{Coordinator, lock};
use crate::rowfile::{self, RowFileWriter};
use shearfarm_proto::JobKey;
use shearfarm_proto::pb;
use shearfarm_proto::testing::sample_row;

fn key_of(g: &pb::JobGrant) -> JobKey {
    JobKey::try_from(g.key.unwrap()).unwrap()
}

fn files_in(dir: &std::path::Path) -> usize {
    std::fs::read_dir(dir).map(|d| d.count()).unwrap_or(0)
}

/// A row file that passes the header check but whose rows were altered is found at a restart
/// (full digest check), moved to rows/rejected and its job runs again; a missing committed
/// file does the same instead of refusing to start.
#[tokio::test]
async fn restart_verifies_every_committed_row_file() {
    let d = tempfile::tempdir().unwrap();
    let cfg = config(d.path(), N_OBJ);
    let keys = {
        let c = Coordinator::open(&cfg).unwrap();
        let w = register(&c).await;
        let mut keys = Vec::new();
        for _ in 0..3 {
            let g = lease(&c, &w).await;
            upload(&c, &w, &g).await.unwrap();
            keys.push(key_of(&g));
        }
        keys
    };
    let rows = d.path().join("out/rows");
    let p0 = rowfile::path_for(&rows, keys[0]);
    let mut b = std::fs::read(&p0).unwrap();
    b[rowfile::HEADER_BYTES + 3 * 100] ^= 0x08;
    std::fs::write(&p0, b).unwrap();
    assert!(
        rowfile::read_header(&p0).is_ok(),
        "the header alone still looks fine"
    );
    std::fs::remove_file(rowfile::path_for(&rows, keys[1])).unwrap();

    let c = Coordinator::open(&cfg).unwrap();
    assert_eq!(c.counts().done, 1);
    assert_eq!(c.shared.store.results().unwrap().len(), 1);
    for k in &keys[..2] {
        let r = lock(&c.shared.book).get(*k).unwrap().clone();
        assert_eq!(r.state, JobState::Pending, "{k}");
        assert!(r.last_error.unwrap().contains("committed rows lost"));
    }
    assert_eq!(files_in(&rows.join("rejected")), 1);
    // The requeued jobs are leased first and commit again.
    let w = register(&c).await;
    for _ in 0..2 {
        let g = lease(&c, &w).await;
        assert!(keys[..2].contains(&key_of(&g)));
        upload(&c, &w, &g).await.unwrap();
    }
    assert_eq!(c.counts().done, 3);
    drop(c);
    // And the reconciled state reopens cleanly.
    let c = Coordinator::open(&cfg).unwrap();
    assert_eq!(c.counts().done, 3);
}

fn write_orphan(rows: &std::path::Path, key: JobKey, seed: u64) {
    let mut w = RowFileWriter::create(rows, key, 1, 1, seed).unwrap();
    for o in 0..N_OBJ {
        w.push(&sample_row(key.region, key.realisation, o, 0))
            .unwrap();
    }
    w.finish().unwrap();
}

/// Orphan row files (final name, no result entry): adopted when their job is still pending
/// or leased and the file verifies; moved to rows/orphaned when the job ended Failed (or the
/// file is foreign). Afterwards the rows directory holds exactly the indexed files.
#[tokio::test]
async fn restart_reconciles_orphan_row_files() {
    let d = tempfile::tempdir().unwrap();
    let cfg = config(d.path(), N_OBJ);
    let rows = d.path().join("out/rows");
    let (failed, pending, seed) = {
        let c = Coordinator::open(&cfg).unwrap();
        let w = register(&c).await;
        let g = lease(&c, &w).await;
        upload(&c, &w, &g).await.unwrap();
        // One job ended Failed (its record as the failing attempts left it).
        let g = lease(&c, &w).await;
        let failed = key_of(&g);
        let mut rec = lock(&c.shared.book).get(failed).unwrap().clone();
        rec.state = JobState::Failed;
        rec.failures = 3;
        c.shared.store.put_jobs(&[rec]).unwrap();
        c.shared.store.flush().unwrap();
        let g = lease(&c, &w).await; // leased at the "crash"
        (failed, key_of(&g), c.shared.campaign.campaign.seed)
    };
    write_orphan(&rows, failed, seed);
    write_orphan(&rows, pending, seed);
    let foreign = JobKey {
        region: 20,
        realisation: 3,
    };
    write_orphan(&rows, foreign, seed ^ 1);
    assert_eq!(rowfile::list(&rows).unwrap().len(), 4);
    // Before the restart reconciles them, export and report (which read the commit log) see
    // only the one committed file, not the orphans (defect 8).
    let readable = |rows: &std::path::Path| -> Vec<String> {
        rowfile::readable_files(rows)
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect()
    };
    assert_eq!(readable(&rows).len(), 1);

    let c = Coordinator::open(&cfg).unwrap();
    let b = lock(&c.shared.book).clone();
    assert_eq!(b.get(pending).unwrap().state, JobState::Done);
    assert_eq!(b.get(failed).unwrap().state, JobState::Failed);
    assert_eq!(b.get(foreign).unwrap().state, JobState::Pending);
    drop(b);
    assert_eq!(c.counts().done, 2);
    let indexed: Vec<String> = c
        .shared
        .store
        .results()
        .unwrap()
        .into_iter()
        .map(|r| r.file)
        .collect();
    let listed: Vec<String> = rowfile::list(&rows)
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(listed, indexed);
    assert_eq!(readable(&rows), indexed);
    assert_eq!(files_in(&rows.join("orphaned")), 2);
}
