//! Restart, lost/corrupt state detection and `--rebuild-state`, on sled in a temporary
//! directory (handlers called directly, no socket, no aggregation).

use crate::error::CoordinatorError;
use crate::grpc::{Coordinator, lock, now_ms};
use crate::{Campaign, ServeConfig};
use pb::worker_server::Worker as _;
use shearfarm::row::ShapeRow;
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::{self, upload_message::Msg};
use shearfarm_proto::testing::sample_row;
use std::path::Path;
use tonic::Request;

pub(super) const N_OBJ: u32 = 4;

pub(super) fn config(dir: &Path, objects: u32) -> ServeConfig {
    let toml = format!(
        "name = \"r\"\npreset = \"basic-0.02\"\nobjects_per_region = {objects}\n[regions]\npixels = [20, 21]\n[lease]\nttl_s = 30\nheartbeat_s = 5\nrestart_grace_s = 90\n"
    );
    let mut cfg = ServeConfig::new(Campaign::from_toml(&toml).unwrap(), toml, dir.join("state"));
    cfg.store = crate::StoreKind::Sled {
        cache_bytes: 4 << 20,
    };
    cfg.out_dir = Some(dir.join("out"));
    cfg
}

pub(super) async fn register(c: &Coordinator) -> String {
    c.register(Request::new(pb::RegisterRequest {
        protocol_version: shearfarm_proto::PROTOCOL_VERSION,
        spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
        ..Default::default()
    }))
    .await
    .unwrap()
    .into_inner()
    .worker_id
}

pub(super) async fn lease(c: &Coordinator, w: &str) -> pb::JobGrant {
    c.lease_job(Request::new(pb::LeaseJobRequest {
        worker_id: w.into(),
        wait_ms: 0,
    }))
    .await
    .unwrap()
    .into_inner()
    .grant
    .unwrap()
}

pub(super) async fn upload(
    c: &Coordinator,
    w: &str,
    g: &pb::JobGrant,
) -> Result<pb::UploadResponse, tonic::Status> {
    let k = g.key.unwrap();
    let rows: Vec<ShapeRow> = (0..N_OBJ)
        .map(|o| sample_row(k.region, k.realisation as u8, o, 0))
        .collect();
    let m = |msg| Ok(pb::UploadMessage { msg: Some(msg) });
    let msgs = vec![
        m(Msg::Header(pb::UploadHeader {
            key: g.key,
            epoch: g.epoch,
            worker_id: w.into(),
            n_rows: N_OBJ as u64,
        })),
        m(Msg::Batch(rows_to_batch(&rows))),
        m(Msg::Trailer(pb::UploadTrailer {
            count: N_OBJ as u64,
            digest: digest_rows(&rows),
        })),
    ];
    c.upload_stream(Request::new(tokio_stream::iter(msgs)))
        .await
        .map(|r| r.into_inner())
}

/// `Coordinator::open`, retried for up to 2 s while sled's lock file is still held: a dropped
/// coordinator's sled flusher thread releases the lock a moment after the drop, and a test that
/// reopens at once on a loaded machine saw `could not acquire lock` (WouldBlock) once. A real
/// restart is a new process, whose lock the kernel released with the old one.
fn open_retrying(cfg: &ServeConfig) -> Result<Coordinator, CoordinatorError> {
    let t0 = std::time::Instant::now();
    loop {
        match Coordinator::open(cfg) {
            Err(e)
                if e.to_string().contains("could not acquire lock")
                    && t0.elapsed() < std::time::Duration::from_secs(2) =>
            {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            r => return r,
        }
    }
}

fn state_reason(e: CoordinatorError) -> String {
    match e {
        CoordinatorError::State { reason, .. } => reason,
        e => panic!("expected a state error, got {e}"),
    }
}

#[tokio::test]
async fn restart_resumes_with_grace_and_accepts_running_workers() {
    let d = tempfile::tempdir().unwrap();
    let cfg = config(d.path(), N_OBJ);
    let (w, g_done, g_running) = {
        let c = open_retrying(&cfg).unwrap();
        let w = register(&c).await;
        let g1 = lease(&c, &w).await;
        upload(&c, &w, &g1).await.unwrap();
        let g2 = lease(&c, &w).await;
        (w, g1, g2)
    };
    let c = open_retrying(&cfg).unwrap();
    let counts = c.counts();
    assert_eq!((counts.done, counts.leased, counts.pending), (1, 1, 6));
    // The outstanding lease got the restart grace (90 s > ttl 30 s).
    let key = shearfarm_proto::JobKey::try_from(g_running.key.unwrap()).unwrap();
    let deadline = lock(&c.shared.book).get(key).unwrap().deadline_ms;
    assert!(
        deadline >= now_ms() + 80_000,
        "deadline {deadline} now {}",
        now_ms()
    );
    // The worker that kept running (unknown to this process) heartbeats and uploads.
    let hb = c
        .heartbeat(Request::new(pb::HeartbeatRequest {
            worker_id: w.clone(),
            key: g_running.key,
            epoch: g_running.epoch,
            rows_done: 0,
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(hb.status, pb::LeaseStatus::Held as i32);
    assert_eq!(
        upload(&c, &w, &g_running).await.unwrap().outcome,
        pb::UploadOutcome::Committed as i32
    );
    // The job committed before the restart is a duplicate.
    assert_eq!(
        upload(&c, &w, &g_done).await.unwrap().outcome,
        pb::UploadOutcome::Duplicate as i32
    );
    assert_eq!(c.counts().done, 2);
    assert_eq!(c.shared.store.results().unwrap().len(), 2);
}

#[tokio::test]
async fn lost_state_is_detected_and_rebuilt_from_row_files() {
    let d = tempfile::tempdir().unwrap();
    let mut cfg = config(d.path(), N_OBJ);
    {
        let c = open_retrying(&cfg).unwrap();
        let w = register(&c).await;
        for _ in 0..3 {
            let g = lease(&c, &w).await;
            upload(&c, &w, &g).await.unwrap();
        }
        lease(&c, &w).await; // outstanding at the "crash"
    }
    std::fs::remove_dir_all(d.path().join("state")).unwrap();
    let reason = state_reason(open_retrying(&cfg).err().unwrap());
    assert!(
        reason.contains("--rebuild-state") && reason.contains("3 committed row files"),
        "{reason}"
    );

    // Damage one row file: the rebuild rejects it and the job runs again.
    let rows = d.path().join("out/rows");
    let files = crate::rowfile::list(&rows).unwrap();
    let mut b = std::fs::read(&files[1]).unwrap();
    let n = b.len();
    b[n - 3] ^= 0xff;
    std::fs::write(&files[1], b).unwrap();

    cfg.rebuild_state = true;
    let c = open_retrying(&cfg).unwrap();
    let counts = c.counts();
    assert_eq!((counts.done, counts.pending, counts.leased), (2, 6, 0));
    assert_eq!(c.shared.store.results().unwrap().len(), 2);
    assert!(
        rows.join("rejected")
            .join(files[1].file_name().unwrap())
            .exists()
    );
    drop(c);
    // And the rebuilt state reopens normally.
    cfg.rebuild_state = false;
    let c = open_retrying(&cfg).unwrap();
    assert_eq!(c.counts().done, 2);
}

#[tokio::test]
async fn changed_campaign_and_corrupt_values_are_reported() {
    let d = tempfile::tempdir().unwrap();
    {
        let c = Coordinator::open(&config(d.path(), N_OBJ)).unwrap();
        let w = register(&c).await;
        let g = lease(&c, &w).await;
        upload(&c, &w, &g).await.unwrap();
    }
    let reason = state_reason(
        Coordinator::open(&config(d.path(), N_OBJ + 1))
            .err()
            .unwrap(),
    );
    assert!(reason.contains("different job set"), "{reason}");

    // Garble one stored job record.
    {
        let s = crate::store::SledStore::open(&d.path().join("state/sled"), 4 << 20).unwrap();
        s.put_raw_job(
            shearfarm_proto::JobKey {
                region: 21,
                realisation: 2,
            },
            b"\x01{}garbage",
        )
        .unwrap();
    }
    let reason = state_reason(Coordinator::open(&config(d.path(), N_OBJ)).err().unwrap());
    assert!(
        reason.contains("corrupt") && reason.contains("--rebuild-state"),
        "{reason}"
    );
    let mut cfg = config(d.path(), N_OBJ);
    cfg.rebuild_state = true;
    let c = open_retrying(&cfg).unwrap();
    assert_eq!(c.counts().done, 1);
    // The old database was moved aside, not deleted.
    assert!(
        std::fs::read_dir(d.path().join("state"))
            .unwrap()
            .flatten()
            .any(|e| e
                .file_name()
                .to_string_lossy()
                .starts_with("sled.replaced-"))
    );
}
