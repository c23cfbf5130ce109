//! Upload streams that stall, and oversized Fail/Abandon texts (issue 17, defect 7). Virtual
//! time (`start_paused`) where a wait is involved, so nothing here depends on the clock speed.

use super::*;
use crate::{Campaign, ServeConfig, StoreKind};
use pb::worker_server::Worker as _;
use shearfarm::row::ShapeRow;
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::upload_message::Msg;
use shearfarm_proto::testing::sample_row;
use tokio_stream::StreamExt as _;
use tonic::{Request, Status};

const N_OBJ: u32 = 3;

fn coordinator(dir: &std::path::Path) -> Coordinator {
    let toml = format!(
        "name = \"s\"\npreset = \"basic-0.02\"\nobjects_per_region = {N_OBJ}\n[regions]\npixels = [10, 11]\n[lease]\nttl_s = 2\nheartbeat_s = 1\n[output]\nlive_replicates = 0\n"
    );
    let c = Campaign::from_toml(&toml).unwrap();
    let mut cfg = ServeConfig::new(c, toml, dir.join("state"));
    cfg.store = StoreKind::Memory;
    cfg.out_dir = Some(dir.join("out"));
    Coordinator::open(&cfg).unwrap()
}

async fn register(c: &Coordinator) -> String {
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

async fn lease(c: &Coordinator, w: &str) -> pb::JobGrant {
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

type Item = Result<pb::UploadMessage, Status>;

fn header(w: &str, g: &pb::JobGrant) -> Item {
    Ok(pb::UploadMessage {
        msg: Some(Msg::Header(pb::UploadHeader {
            key: g.key,
            epoch: g.epoch,
            worker_id: w.into(),
            n_rows: N_OBJ as u64,
        })),
    })
}

fn full_upload(w: &str, g: &pb::JobGrant) -> Vec<Item> {
    let k = JobKey::try_from(g.key.unwrap()).unwrap();
    let rows: Vec<ShapeRow> = (0..N_OBJ)
        .map(|o| sample_row(k.region, k.realisation, o, 0))
        .collect();
    let m = |msg| Ok(pb::UploadMessage { msg: Some(msg) });
    vec![
        header(w, g),
        m(Msg::Batch(rows_to_batch(&rows))),
        m(Msg::Trailer(pb::UploadTrailer {
            count: N_OBJ as u64,
            digest: digest_rows(&rows),
        })),
    ]
}

/// A stream that never sends its header does not hold one of the upload slots.
#[tokio::test]
async fn a_stream_without_header_holds_no_upload_slot() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    c.shared.metrics.upload_limit.store(1, Ordering::Relaxed);
    let w = register(&c).await;
    let g = lease(&c, &w).await;
    let c2 = c.clone();
    let idle = tokio::spawn(async move {
        c2.upload_stream(Request::new(tokio_stream::pending::<Item>()))
            .await
    });
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(!idle.is_finished());
    let r = c
        .upload_stream(Request::new(tokio_stream::iter(full_upload(&w, &g))))
        .await
        .expect("the upload gets the free slot")
        .into_inner();
    assert_eq!(r.outcome, pb::UploadOutcome::Committed as i32);
    idle.abort();
}

/// The header wait is bounded.
#[tokio::test(start_paused = true)]
async fn the_header_wait_is_bounded() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let e = c
        .upload_stream(Request::new(tokio_stream::pending::<Item>()))
        .await
        .unwrap_err();
    assert!(e.message().contains("no header"), "{e}");
}

/// After the header, a stream may wait as long as its lease stays live (the worker is still
/// computing and heartbeating); once the lease is gone an idle stream is dropped and stores
/// nothing.
#[tokio::test(start_paused = true)]
async fn an_idle_stream_is_dropped_once_its_lease_is_gone() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w = register(&c).await;
    let g = lease(&c, &w).await;
    let key = JobKey::try_from(g.key.unwrap()).unwrap();
    // Keep the lease live far into the future (as heartbeats would).
    lock(&c.shared.book).heartbeat(&w, key, g.epoch, now_ms() + 3_600_000);
    let s = tokio_stream::iter(vec![header(&w, &g)]).chain(tokio_stream::pending());
    let c2 = c.clone();
    let up = tokio::spawn(async move { c2.upload_stream(Request::new(s)).await });
    // Many idle periods of virtual time: still waiting, the lease is live.
    tokio::time::sleep(Duration::from_secs(600)).await;
    assert!(!up.is_finished());
    // The lease is lost (expired and requeued): the stream is dropped at the next check.
    lock(&c.shared.book).expire(now_ms() + 7_200_000);
    let e = up.await.unwrap().unwrap_err();
    assert!(e.message().contains("no longer live"), "{e}");
    assert!(c.shared.store.results().unwrap().is_empty());
    assert_eq!(
        c.shared.metrics.uploads_in_flight.load(Ordering::Relaxed),
        0
    );
    assert_eq!(
        lock(&c.shared.book).get(key).unwrap().state,
        crate::book::JobState::Pending
    );
}

/// A megabyte of Fail message or Abandon reason is cut before it reaches the job table.
#[tokio::test]
async fn fail_and_abandon_texts_are_capped() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w = register(&c).await;
    let g = lease(&c, &w).await;
    let key = JobKey::try_from(g.key.unwrap()).unwrap();
    let huge = "é".repeat(1 << 19);
    c.abandon(Request::new(pb::AbandonRequest {
        worker_id: w.clone(),
        key: g.key,
        epoch: g.epoch,
        reason: huge.clone(),
    }))
    .await
    .unwrap();
    let e = lock(&c.shared.book)
        .get(key)
        .unwrap()
        .last_error
        .clone()
        .unwrap();
    assert!(e.len() < worker::MAX_REASON_BYTES + 200, "{}", e.len());
    assert!(e.contains("bytes cut"));
    let g = lease(&c, &w).await;
    c.fail(Request::new(pb::FailRequest {
        worker_id: w.clone(),
        key: g.key,
        epoch: g.epoch,
        class: pb::FailureClass::JobError as i32,
        message: huge,
    }))
    .await
    .unwrap();
    let e = lock(&c.shared.book)
        .get(key)
        .unwrap()
        .last_error
        .clone()
        .unwrap();
    assert!(e.len() < worker::MAX_REASON_BYTES + 200, "{}", e.len());
}
