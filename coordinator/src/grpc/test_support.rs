//! Helpers shared by the handler test modules (`fault_tests`, `storage_tests`): a registered
//! worker, a lease, an upload of a job's sample rows, waiting for the campaign's end.

use super::*;
use pb::worker_server::Worker as _;
use shearfarm::row::ShapeRow;
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::upload_message::Msg;
use shearfarm_proto::testing::sample_row;
use tonic::Request;

/// Generous bound on the waits, only so that a regression fails instead of hanging the suite.
pub(super) const HANG_GUARD: Duration = Duration::from_secs(120);

/// Registers a worker of this build; its id.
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

/// One lease call that does not wait.
pub(super) async fn try_lease(
    c: &Coordinator,
    w: &str,
) -> Result<pb::LeaseJobResponse, tonic::Status> {
    c.lease_job(Request::new(pb::LeaseJobRequest {
        worker_id: w.into(),
        wait_ms: 0,
    }))
    .await
    .map(|r| r.into_inner())
}

pub(super) fn key_of(g: &pb::JobGrant) -> JobKey {
    JobKey::try_from(g.key.unwrap()).unwrap()
}

/// Uploads `n_obj` sample rows for the job of `g` (header, one batch, trailer).
pub(super) async fn try_upload(
    c: &Coordinator,
    w: &str,
    g: &pb::JobGrant,
    n_obj: u32,
) -> Result<pb::UploadResponse, tonic::Status> {
    let k = key_of(g);
    let rows: Vec<ShapeRow> = (0..n_obj)
        .map(|o| sample_row(k.region, k.realisation, o, 0))
        .collect();
    let m = |msg| Ok(pb::UploadMessage { msg: Some(msg) });
    let msgs = vec![
        m(Msg::Header(pb::UploadHeader {
            key: g.key,
            epoch: g.epoch,
            worker_id: w.into(),
            n_rows: n_obj as u64,
        })),
        m(Msg::Batch(rows_to_batch(&rows))),
        m(Msg::Trailer(pb::UploadTrailer {
            count: n_obj as u64,
            digest: digest_rows(&rows),
        })),
    ];
    c.upload_stream(Request::new(tokio_stream::iter(msgs)))
        .await
        .map(|r| r.into_inner())
}

/// Waits until the campaign reports itself finished.
pub(super) async fn wait_finished(c: &Coordinator) {
    let mut rx = c.shared.finished.subscribe();
    tokio::time::timeout(HANG_GUARD, rx.wait_for(|f| *f))
        .await
        .expect("the campaign never finished (hang)")
        .unwrap();
}
