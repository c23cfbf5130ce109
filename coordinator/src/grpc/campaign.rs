//! The `Campaign` service: campaign info, progress (snapshot and watch), summary, job list,
//! cancel, retry failed.

use super::{AggMsg, Coordinator, lock};
use crate::book::{JobRecord, JobState};
use crate::error::Result;
use crate::outputs::{self, Summary, VariantReport};
use shearfarm_proto::pb;
use std::pin::Pin;
use std::time::Duration;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

/// The wire state of a job state.
pub fn state_to_pb(s: JobState) -> pb::JobState {
    match s {
        JobState::Pending => pb::JobState::Pending,
        JobState::Leased => pb::JobState::Leased,
        JobState::Done => pb::JobState::Done,
        JobState::Failed => pb::JobState::Failed,
        JobState::Cancelled => pb::JobState::Cancelled,
    }
}

fn job_info(r: &JobRecord) -> pb::JobInfo {
    pb::JobInfo {
        key: Some(r.key().into()),
        state: state_to_pb(r.state) as i32,
        attempt: r.attempt(),
        epoch: r.epoch,
        worker_id: r.worker.clone().unwrap_or_default(),
        deadline_unix_ms: if r.state == JobState::Leased {
            r.deadline_ms
        } else {
            0
        },
        last_error: r.last_error.clone().unwrap_or_default(),
        requeues: r.requeues + r.lost,
        rows: r.rows,
        note: String::new(),
    }
}

impl Coordinator {
    /// The final summary if written, else a live one from the latest live estimates.
    pub fn current_summary(&self) -> Summary {
        if let Some(s) = lock(&self.shared.summary).clone() {
            return s;
        }
        let c = &self.shared.campaign.campaign;
        let counts = self.counts();
        let jobs = (counts.total(), counts.done, counts.failed);
        let agg = lock(&self.shared.agg);
        Summary {
            campaign: c.name.clone(),
            seed: c.seed,
            bootstrap_replicates: c.output.live_replicates,
            bootstrap_seed: super::live_seed(c.seed),
            is_final: false,
            paired: Vec::new(),
            variants: agg
                .variants
                .iter()
                .zip(agg.live())
                .map(|(v, l)| VariantReport::new(&v.name, v.shear, l.as_ref(), jobs))
                .collect(),
        }
    }

    fn do_cancel(&self) -> Result<u64> {
        let n = {
            let mut book = lock(&self.shared.book);
            let recs = book.cancel();
            self.persist(&recs)?;
            recs.len() as u64
        };
        self.shared.store.flush()?;
        tracing::warn!(jobs = n, "campaign cancelled");
        self.wake_leasers();
        self.bump();
        let _ = self.shared.agg_tx.send(AggMsg::CheckFinished);
        Ok(n)
    }

    fn do_retry_failed(&self) -> Result<u64> {
        let n = {
            let mut book = lock(&self.shared.book);
            let recs = book.retry_failed();
            self.persist(&recs)?;
            recs.len() as u64
        };
        self.shared.store.flush()?;
        if n > 0 {
            // The campaign is open again: a new final summary will be written.
            *lock(&self.shared.summary) = None;
            self.shared
                .reopened
                .fetch_add(1, std::sync::atomic::Ordering::AcqRel);
            self.shared.finished.send_replace(false);
        }
        tracing::info!(jobs = n, "failed jobs requeued");
        self.wake_leasers();
        self.bump();
        Ok(n)
    }
}

type ProgressStream = Pin<Box<dyn Stream<Item = std::result::Result<pb::Progress, Status>> + Send>>;

#[tonic::async_trait]
impl pb::campaign_server::Campaign for Coordinator {
    async fn get_campaign(
        &self,
        _: Request<pb::GetCampaignRequest>,
    ) -> Result<Response<pb::GetCampaignResponse>, Status> {
        let rc = &self.shared.campaign;
        let c = &rc.campaign;
        Ok(Response::new(pb::GetCampaignResponse {
            name: c.name.clone(),
            campaign_toml: self.shared.campaign_toml.clone(),
            campaign_seed: c.seed,
            n_regions: rc.regions.len() as u64,
            n_realisations: c.realisations as u32,
            objects_per_region: c.objects_per_region,
            variants: rc.variants.iter().map(|v| v.name.clone()).collect(),
            jobs_total: self.counts().total(),
            output_dir: self.shared.out_dir.display().to_string(),
            protocol_version: shearfarm_proto::PROTOCOL_VERSION,
        }))
    }

    async fn get_progress(
        &self,
        _: Request<pb::GetProgressRequest>,
    ) -> Result<Response<pb::Progress>, Status> {
        Ok(Response::new(self.progress()))
    }

    type WatchProgressStream = ProgressStream;

    async fn watch_progress(
        &self,
        req: Request<pb::WatchProgressRequest>,
    ) -> Result<Response<Self::WatchProgressStream>, Status> {
        let ms = req.into_inner().interval_ms;
        let interval = Duration::from_millis(if ms == 0 { 1000 } else { ms.clamp(50, 60_000) });
        let (tx, rx) = tokio::sync::mpsc::channel(2);
        let c = self.clone();
        tokio::spawn(async move {
            let mut stop = c.shared.shutting_down.subscribe();
            loop {
                let p = c.progress();
                let done = p.finished && *c.shared.finished.borrow();
                if tx.send(Ok(p)).await.is_err() || done {
                    return;
                }
                // One snapshot per interval (slow clients skip states instead of queueing).
                tokio::select! {
                    _ = tokio::time::sleep(interval) => {}
                    _ = stop.wait_for(|s| *s) => return,
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn get_summary(
        &self,
        _: Request<pb::GetSummaryRequest>,
    ) -> Result<Response<pb::GetSummaryResponse>, Status> {
        let s = self.current_summary();
        Ok(Response::new(pb::GetSummaryResponse {
            variants: s.variants.iter().map(VariantReport::to_pb).collect(),
            is_final: s.is_final,
            table_markdown: outputs::table_markdown(&s),
        }))
    }

    async fn list_jobs(
        &self,
        req: Request<pb::ListJobsRequest>,
    ) -> Result<Response<pb::ListJobsResponse>, Status> {
        let r = req.into_inner();
        let want = match pb::JobState::try_from(r.state) {
            Ok(pb::JobState::Unspecified) => None,
            Ok(s) => Some(s),
            Err(_) => {
                return Err(Status::invalid_argument(format!(
                    "unknown job state {}",
                    r.state
                )));
            }
        };
        let limit = if r.limit == 0 {
            usize::MAX
        } else {
            r.limit as usize
        };
        // Notes of all-flagged jobs (from the aggregator; taken before the book's lock).
        let notes = lock(&self.shared.agg).notes().clone();
        let book = lock(&self.shared.book);
        // The leases come from the book's index (O(leases)); other states scan the table.
        let records: Box<dyn Iterator<Item = &crate::book::JobRecord>> =
            if want == Some(pb::JobState::Leased) {
                Box::new(book.leased_records())
            } else {
                Box::new(book.records())
            };
        let jobs = records
            .filter(|rec| want.is_none_or(|w| state_to_pb(rec.state) == w))
            .take(limit)
            .map(|rec| pb::JobInfo {
                note: notes.get(&rec.key()).cloned().unwrap_or_default(),
                ..job_info(rec)
            })
            .collect();
        Ok(Response::new(pb::ListJobsResponse { jobs }))
    }

    async fn cancel(
        &self,
        _: Request<pb::CancelRequest>,
    ) -> Result<Response<pb::CancelResponse>, Status> {
        Ok(Response::new(pb::CancelResponse {
            jobs_cancelled: self.do_cancel()?,
        }))
    }

    async fn retry_failed(
        &self,
        _: Request<pb::RetryFailedRequest>,
    ) -> Result<Response<pb::RetryFailedResponse>, Status> {
        Ok(Response::new(pb::RetryFailedResponse {
            jobs_requeued: self.do_retry_failed()?,
        }))
    }
}
