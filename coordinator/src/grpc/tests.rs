//! Handler tests: call the services directly with `Request::new`, no socket. The aggregator
//! task is not started (it needs the stats implementation), so these check leases, uploads and
//! the stored state only.

use super::*;
use crate::{Campaign, ServeConfig, StoreKind};
use pb::campaign_server::Campaign as _;
use pb::worker_server::Worker as _;
use shearfarm::row::ShapeRow;
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::upload_message::Msg;
use shearfarm_proto::testing::sample_row;
use tonic::{Code, Request, Status};

const N_OBJ: u32 = 5;

fn coordinator(dir: &std::path::Path) -> Coordinator {
    let toml = format!(
        "name = \"t\"\npreset = \"basic-0.02\"\nobjects_per_region = {N_OBJ}\n[regions]\npixels = [10, 11]\n[lease]\nttl_s = 60\nheartbeat_s = 10\nmax_attempts = 2\n[output]\nlive_replicates = 0\n"
    );
    let c = Campaign::from_toml(&toml).unwrap();
    let mut cfg = ServeConfig::new(c, toml, dir.join("state"));
    cfg.store = StoreKind::Memory;
    cfg.out_dir = Some(dir.join("out"));
    Coordinator::open(&cfg).unwrap()
}

async fn register(c: &Coordinator) -> String {
    let r = c
        .register(Request::new(pb::RegisterRequest {
            protocol_version: shearfarm_proto::PROTOCOL_VERSION,
            hostname: "h".into(),
            threads: 2,
            software_version: "test".into(),
            build: shearfarm_proto::build_info::BUILD.into(),
            spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.lease_ttl_ms, 60_000);
    assert_eq!(r.heartbeat_interval_ms, 10_000);
    r.worker_id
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
    .expect("a job is available")
}

fn rows_for(g: &pb::JobGrant) -> Vec<ShapeRow> {
    let k = g.key.unwrap();
    (0..N_OBJ)
        .map(|o| sample_row(k.region, k.realisation as u8, o, 0))
        .collect()
}

fn msgs(
    w: &str,
    g: &pb::JobGrant,
    epoch: u64,
    rows: &[ShapeRow],
    digest: u32,
) -> Vec<Result<pb::UploadMessage, Status>> {
    let m = |msg| Ok(pb::UploadMessage { msg: Some(msg) });
    vec![
        m(Msg::Header(pb::UploadHeader {
            key: g.key,
            epoch,
            worker_id: w.into(),
            n_rows: N_OBJ as u64,
        })),
        m(Msg::Batch(rows_to_batch(&rows[..2]))),
        m(Msg::Batch(rows_to_batch(&rows[2..]))),
        m(Msg::Trailer(pb::UploadTrailer {
            count: rows.len() as u64,
            digest,
        })),
    ]
}

async fn upload(
    c: &Coordinator,
    m: Vec<Result<pb::UploadMessage, Status>>,
) -> Result<pb::UploadResponse, Status> {
    c.upload_stream(Request::new(tokio_stream::iter(m)))
        .await
        .map(|r| r.into_inner())
}

/// Nothing stored: no row file (final or temporary) and no result entry.
fn assert_nothing_stored(c: &Coordinator) {
    let files: Vec<_> = std::fs::read_dir(&c.shared.rows_dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name())
                .filter(|n| n != crate::rowfile::COMMIT_LOG)
                .collect()
        })
        .unwrap_or_default();
    assert!(files.is_empty(), "files left: {files:?}");
    assert!(c.shared.store.results().unwrap().is_empty());
    assert_eq!(c.counts().done, 0);
}

#[tokio::test]
async fn good_upload_commits_once_then_duplicate() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w = register(&c).await;
    let g = lease(&c, &w).await;
    assert_eq!((g.epoch, g.attempt), (1, 1));
    let spec = shearfarm::job::JobSpec::try_from(g.spec.clone().unwrap()).unwrap();
    assert_eq!(spec.n_objects, N_OBJ);
    let hb = c
        .heartbeat(Request::new(pb::HeartbeatRequest {
            worker_id: w.clone(),
            key: g.key,
            epoch: g.epoch,
            rows_done: 0,
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(hb.status, pb::LeaseStatus::Held as i32);
    let rows = rows_for(&g);
    let r = upload(&c, msgs(&w, &g, g.epoch, &rows, digest_rows(&rows)))
        .await
        .unwrap();
    assert_eq!(
        (r.outcome, r.rows),
        (pb::UploadOutcome::Committed as i32, N_OBJ as u64)
    );
    let key = JobKey::try_from(g.key.unwrap()).unwrap();
    let (h, back) = rowfile::read_all(&rowfile::path_for(&c.shared.rows_dir, key)).unwrap();
    assert_eq!(back, rows);
    assert_eq!((h.epoch, h.attempt, h.count), (1, 1, N_OBJ as u64));
    let res = c.shared.store.results().unwrap();
    assert_eq!(res.len(), 1);
    assert_eq!(res[0].digest, digest_rows(&rows));
    assert_eq!(c.counts().done, 1);
    assert_eq!(c.progress().rows_committed, N_OBJ as u64);
    // A retried upload after the commit is a duplicate and changes nothing.
    let r = upload(&c, msgs(&w, &g, g.epoch, &rows, digest_rows(&rows)))
        .await
        .unwrap();
    assert_eq!(r.outcome, pb::UploadOutcome::Duplicate as i32);
    assert_eq!(c.shared.store.results().unwrap().len(), 1);
    let hb = c
        .heartbeat(Request::new(pb::HeartbeatRequest {
            worker_id: w.clone(),
            key: g.key,
            epoch: g.epoch,
            rows_done: 0,
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(hb.status, pb::LeaseStatus::Done as i32);
}

#[tokio::test]
async fn stale_epoch_upload_is_rejected_and_stores_nothing() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w1 = register(&c).await;
    let w2 = register(&c).await;
    let g1 = lease(&c, &w1).await;
    // w1's lease expires; the job is granted again to w2 (it is first in the queue).
    lock(&c.shared.book).expire(now_ms() + 120_000);
    let g2 = lease(&c, &w2).await;
    assert_eq!((g2.key, g2.epoch), (g1.key, 2));
    let rows = rows_for(&g1);
    let e = upload(&c, msgs(&w1, &g1, g1.epoch, &rows, digest_rows(&rows)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e}");
    assert!(e.message().contains("stale"), "{e}");
    assert_nothing_stored(&c);
    // The current holder's upload still goes through.
    let r = upload(&c, msgs(&w2, &g2, g2.epoch, &rows, digest_rows(&rows)))
        .await
        .unwrap();
    assert_eq!(r.outcome, pb::UploadOutcome::Committed as i32);
}

#[tokio::test]
async fn upload_for_a_job_never_held_is_rejected() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w1 = register(&c).await;
    let w2 = register(&c).await;
    let g = lease(&c, &w1).await;
    let rows = rows_for(&g);
    // Another worker claims w1's lease.
    let e = upload(&c, msgs(&w2, &g, g.epoch, &rows, digest_rows(&rows)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e}");
    // A job nobody was granted (epoch 0 / never leased).
    let other = pb::JobGrant {
        key: Some(pb::JobKey {
            region: 11,
            realisation: 3,
        }),
        ..g.clone()
    };
    let e = upload(&c, msgs(&w1, &other, 1, &rows_for(&other), 0))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e}");
    // A job that is not in the campaign.
    let alien = pb::JobGrant {
        key: Some(pb::JobKey {
            region: 999,
            realisation: 0,
        }),
        ..g.clone()
    };
    let e = upload(&c, msgs(&w1, &alien, 1, &rows, 0))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound, "{e}");
    assert_nothing_stored(&c);
}

#[tokio::test]
async fn bad_digest_count_or_values_are_rejected_and_the_lease_stays_usable() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w = register(&c).await;
    let g = lease(&c, &w).await;
    let rows = rows_for(&g);
    let good = digest_rows(&rows);

    let e = upload(&c, msgs(&w, &g, g.epoch, &rows, good ^ 1))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("digest"), "{e}");
    assert_nothing_stored(&c);

    let mut m = msgs(&w, &g, g.epoch, &rows, good);
    let _ = m.remove(2); // drop a batch: count mismatch
    let e = upload(&c, m).await.unwrap_err();
    assert!(e.message().contains("count"), "{e}");

    let mut bad = rows.clone();
    bad[3].mcal[2].g[1] = f64::NAN;
    let e = upload(&c, msgs(&w, &g, g.epoch, &bad, digest_rows(&bad)))
        .await
        .unwrap_err();
    assert!(e.message().contains("non-finite"), "{e}");

    let mut dup = rows.clone();
    dup[4] = dup[0];
    let e = upload(&c, msgs(&w, &g, g.epoch, &dup, digest_rows(&dup)))
        .await
        .unwrap_err();
    assert!(e.message().contains("twice"), "{e}");

    let mut alien = rows.clone();
    alien[1].region += 1;
    let e = upload(&c, msgs(&w, &g, g.epoch, &alien, digest_rows(&alien)))
        .await
        .unwrap_err();
    assert!(e.message().contains("belongs to job"), "{e}");

    let mut m = msgs(&w, &g, g.epoch, &rows, good);
    m.pop(); // no trailer
    let e = upload(&c, m).await.unwrap_err();
    assert!(e.message().contains("trailer"), "{e}");

    let mut m = msgs(&w, &g, g.epoch, &rows, good);
    m.push(Err(Status::cancelled("client went away")));
    m.swap(3, 4);
    assert!(upload(&c, m).await.is_err());
    assert_nothing_stored(&c);

    // After all those rejections the lease is intact and a correct upload commits.
    let r = upload(&c, msgs(&w, &g, g.epoch, &rows, good))
        .await
        .unwrap();
    assert_eq!(r.outcome, pb::UploadOutcome::Committed as i32);
}

#[tokio::test]
async fn protocol_version_mismatch_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let e = c
        .register(Request::new(pb::RegisterRequest {
            protocol_version: 0,
            ..Default::default()
        }))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
}

#[tokio::test]
async fn failures_abandon_cancel_and_job_list() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w = register(&c).await;
    let g = lease(&c, &w).await;
    c.abandon(Request::new(pb::AbandonRequest {
        worker_id: w.clone(),
        key: g.key,
        epoch: g.epoch,
        reason: "SIGTERM".into(),
    }))
    .await
    .unwrap();
    // Requeued first, no charge.
    let g = lease(&c, &w).await;
    assert_eq!((g.epoch, g.attempt), (2, 1));
    let fail = |g: &pb::JobGrant| pb::FailRequest {
        worker_id: w.clone(),
        key: g.key,
        epoch: g.epoch,
        class: pb::FailureClass::JobError as i32,
        message: "bad spec".into(),
    };
    let r = c.fail(Request::new(fail(&g))).await.unwrap().into_inner();
    assert_eq!(r.state, pb::JobState::Pending as i32);
    // The retry comes later in the queue: take jobs until it comes back.
    let mut g2 = lease(&c, &w).await;
    while g2.key != g.key {
        g2 = lease(&c, &w).await;
    }
    assert_eq!(g2.attempt, 2);
    let r = c.fail(Request::new(fail(&g2))).await.unwrap().into_inner();
    assert_eq!(r.state, pb::JobState::Failed as i32);
    let jobs = c
        .list_jobs(Request::new(pb::ListJobsRequest {
            state: pb::JobState::Failed as i32,
            limit: 0,
        }))
        .await
        .unwrap()
        .into_inner()
        .jobs;
    assert_eq!(jobs.len(), 1);
    assert!(jobs[0].last_error.contains("bad spec"), "{:?}", jobs[0]);
    // Stale fail is refused.
    let e = c.fail(Request::new(fail(&g))).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    let p = c.progress();
    assert_eq!((p.jobs_total, p.jobs_failed, p.jobs_leased), (8, 1, 7));
    assert_eq!(p.workers.len(), 1);
    assert_eq!(p.workers[0].jobs_held, 7);
    // The Leased filter (served from the book's index of leases) lists exactly those, in key
    // order, and honours the limit.
    let leased = |limit| {
        let c = c.clone();
        async move {
            c.list_jobs(Request::new(pb::ListJobsRequest {
                state: pb::JobState::Leased as i32,
                limit,
            }))
            .await
            .unwrap()
            .into_inner()
            .jobs
        }
    };
    let all = leased(0).await;
    assert_eq!(all.len(), 7);
    assert!(all.iter().all(|j| j.state == pb::JobState::Leased as i32));
    let keys: Vec<(u64, u32)> = all
        .iter()
        .map(|j| {
            let k = j.key.unwrap();
            (k.region, k.realisation)
        })
        .collect();
    assert!(keys.windows(2).all(|w| w[0] < w[1]), "{keys:?}");
    assert_eq!(leased(3).await.len(), 3);

    let n = c
        .cancel(Request::new(pb::CancelRequest {}))
        .await
        .unwrap()
        .into_inner()
        .jobs_cancelled;
    assert_eq!(n, 7);
    let r = c
        .lease_job(Request::new(pb::LeaseJobRequest {
            worker_id: w.clone(),
            wait_ms: 10_000,
        }))
        .await
        .unwrap()
        .into_inner();
    assert!(r.grant.is_none() && r.campaign_finished);
    let n = c
        .retry_failed(Request::new(pb::RetryFailedRequest {}))
        .await
        .unwrap()
        .into_inner()
        .jobs_requeued;
    assert_eq!(n, 1);
}

#[tokio::test]
async fn long_poll_wakes_when_a_job_is_requeued() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w = register(&c).await;
    let mut grants = Vec::new();
    for _ in 0..8 {
        grants.push(lease(&c, &w).await);
    }
    let c2 = c.clone();
    let w2 = w.clone();
    let poll = tokio::spawn(async move {
        c2.lease_job(Request::new(pb::LeaseJobRequest {
            worker_id: w2,
            wait_ms: 20_000,
        }))
        .await
        .unwrap()
        .into_inner()
    });
    tokio::time::sleep(Duration::from_millis(50)).await;
    let g = &grants[3];
    c.abandon(Request::new(pb::AbandonRequest {
        worker_id: w.clone(),
        key: g.key,
        epoch: g.epoch,
        reason: String::new(),
    }))
    .await
    .unwrap();
    let r = tokio::time::timeout(Duration::from_secs(5), poll)
        .await
        .expect("woken well before the 20 s wait")
        .unwrap();
    assert_eq!(r.grant.unwrap().key, g.key);
}

/// The rate behind the ETA runs from an anchor at least a minute old (here the start) to now:
/// two commits in quick succession after a slow start are not read as a burst. 10 rows 0.3 s
/// after the start, then 10 more at once: about 20 rows / 0.3 s, not 10 rows per microsecond.
#[tokio::test]
async fn the_rate_is_measured_from_the_start_to_now() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    assert_eq!(c.rows_per_second(), 0.0, "no commit yet");
    std::thread::sleep(std::time::Duration::from_millis(300));
    c.record_commit(10);
    c.record_commit(10);
    let r = c.rows_per_second();
    // 20 rows over at least 0.3 s (and at most a few seconds on a loaded machine).
    assert!(r > 2.0 && r <= 20.0 / 0.3 + 1e-9, "{r} rows/s");
}
