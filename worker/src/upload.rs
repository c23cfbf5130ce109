//! Streaming a job's rows to the coordinator while they are being measured.
//!
//! Rows arrive from the compute pool through a bounded channel; they are grouped into columnar
//! batches of `batch_rows` and fed to the client-streaming `Upload` call through a second
//! bounded channel of two messages. HTTP/2 flow control therefore throttles the whole pipeline
//! when the coordinator is slow: the worker holds at most `rows channel + batch under
//! construction + 2 batches in flight` rows, whatever the size of the region.
//!
//! The stream is `UploadHeader`, `RowBatch`..., `UploadTrailer { count, digest }`, the digest
//! being [`shearfarm_proto::digest::RowDigest`] over the rows in the order sent. The trailer is
//! sent only after the computation reported success; on a measurement error the call is
//! dropped (the stream is reset, the coordinator stores nothing) and the error returned.

use crate::compute::ComputeError;
use crate::conn::{Client, is_transient};
use shearfarm::ShapeRow;
use shearfarm_proto::JobKey;
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::RowDigest;
use shearfarm_proto::pb;
use tokio::sync::{mpsc, oneshot};
use tokio_stream::wrappers::ReceiverStream;

/// What the upload is for.
#[derive(Clone, Debug)]
pub struct UploadPlan {
    /// The job.
    pub key: JobKey,
    /// The lease epoch it was granted with.
    pub epoch: u64,
    /// This worker's id.
    pub worker_id: String,
    /// Rows the job will produce.
    pub n_rows: u64,
    /// Rows per batch message.
    pub batch_rows: usize,
}

/// How an upload ended well.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Committed {
    /// This upload committed the job's rows.
    Committed {
        /// Rows committed.
        rows: u64,
    },
    /// Another attempt had already committed the job; nothing was stored.
    Duplicate,
}

/// Why an upload did not commit.
#[derive(Debug, thiserror::Error)]
pub enum UploadError {
    /// The measurement failed: report it with `Fail`.
    #[error(transparent)]
    Compute(#[from] ComputeError),
    /// The coordinator refused the upload (lease lost, stale epoch, invalid rows...): the job
    /// is no longer this worker's; do not retry.
    #[error("upload rejected: {0}")]
    Rejected(tonic::Status),
    /// The connection failed or the coordinator is away: the job may be recomputed and the
    /// upload retried while the lease is held.
    #[error("upload interrupted: {0}")]
    Transient(tonic::Status),
}

/// Metadata key of the coordinator's retry hint on a RESOURCE_EXHAUSTED upload (ms).
pub const RETRY_AFTER_MS: &str = "retry-after-ms";

/// The retry hint of a "coordinator busy" answer: RESOURCE_EXHAUSTED carrying
/// `retry-after-ms` (capped at 60 s). Other statuses (including a RESOURCE_EXHAUSTED without
/// the hint, e.g. a message-size limit) give `None`.
pub fn retry_hint(status: &tonic::Status) -> Option<std::time::Duration> {
    if status.code() != tonic::Code::ResourceExhausted {
        return None;
    }
    let ms: u64 = status
        .metadata()
        .get(RETRY_AFTER_MS)?
        .to_str()
        .ok()?
        .trim()
        .parse()
        .ok()?;
    Some(std::time::Duration::from_millis(ms.clamp(10, 60_000)))
}

enum ProduceEnd {
    /// All rows and the trailer were handed to the stream.
    Done,
    /// The call ended first (its result tells why).
    StreamClosed,
}

/// Streams the rows of one job: runs until the coordinator answers, the computation fails or
/// the call fails.
///
/// `rows` is the compute side's row channel; `computed` its completion signal (see
/// [`crate::compute::spawn_job`]). Dropping the returned future cancels the call and drops
/// `rows`, which stops the computation.
///
/// # Errors
/// See [`UploadError`].
pub async fn upload_job(
    client: &mut Client,
    plan: &UploadPlan,
    rows: mpsc::Receiver<ShapeRow>,
    computed: oneshot::Receiver<Result<(), ComputeError>>,
) -> Result<Committed, UploadError> {
    let (tx, rx) = mpsc::channel::<pb::UploadMessage>(2);
    let mut call = client.clone();
    let rpc = call.upload(ReceiverStream::new(rx));
    let produce = produce(plan, rows, computed, tx);
    tokio::pin!(rpc, produce);
    let mut produced = false;
    loop {
        tokio::select! {
            r = &mut produce, if !produced => match r {
                Ok(_) => produced = true,
                // Returning drops the call: the stream is reset and nothing is stored.
                Err(e) => return Err(UploadError::Compute(e)),
            },
            r = &mut rpc => {
                return match r {
                    Ok(resp) => interpret(resp.into_inner(), produced),
                    Err(status) if is_transient(&status) => Err(UploadError::Transient(status)),
                    Err(status) => Err(UploadError::Rejected(status)),
                };
            }
        }
    }
}

fn interpret(resp: pb::UploadResponse, produced: bool) -> Result<Committed, UploadError> {
    match pb::UploadOutcome::try_from(resp.outcome) {
        Ok(pb::UploadOutcome::Committed) if produced => {
            Ok(Committed::Committed { rows: resp.rows })
        }
        Ok(pb::UploadOutcome::Duplicate) => Ok(Committed::Duplicate),
        _ => Err(UploadError::Rejected(tonic::Status::internal(format!(
            "unexpected upload response {resp:?} (all rows sent: {produced})"
        )))),
    }
}

async fn produce(
    plan: &UploadPlan,
    mut rows: mpsc::Receiver<ShapeRow>,
    computed: oneshot::Receiver<Result<(), ComputeError>>,
    tx: mpsc::Sender<pb::UploadMessage>,
) -> Result<ProduceEnd, ComputeError> {
    use pb::upload_message::Msg;
    let send = |m: Msg| {
        let tx = tx.clone();
        async move { tx.send(pb::UploadMessage { msg: Some(m) }).await.is_ok() }
    };
    let header = pb::UploadHeader {
        key: Some(plan.key.into()),
        epoch: plan.epoch,
        worker_id: plan.worker_id.clone(),
        n_rows: plan.n_rows,
    };
    if !send(Msg::Header(header)).await {
        return Ok(ProduceEnd::StreamClosed);
    }
    let batch_rows = plan.batch_rows.max(1);
    let mut digest = RowDigest::new();
    let mut buf: Vec<ShapeRow> = Vec::with_capacity(batch_rows);
    loop {
        let next = rows.recv().await;
        if let Some(row) = &next {
            digest.update(row);
            buf.push(*row);
        }
        if (next.is_none() && !buf.is_empty()) || buf.len() >= batch_rows {
            let batch = rows_to_batch(&buf);
            buf.clear();
            if !send(Msg::Batch(batch)).await {
                return Ok(ProduceEnd::StreamClosed);
            }
        }
        if next.is_none() {
            break;
        }
    }
    // The row channel closed: the computation ended; only a success gets a trailer.
    computed.await.unwrap_or(Err(ComputeError::Cancelled))?;
    let trailer = pb::UploadTrailer {
        count: digest.count(),
        digest: digest.finish(),
    };
    if !send(Msg::Trailer(trailer)).await {
        return Ok(ProduceEnd::StreamClosed);
    }
    Ok(ProduceEnd::Done)
}
