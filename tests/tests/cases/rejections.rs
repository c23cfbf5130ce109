//! Acceptance 4: uploads that must store nothing (stale epoch after the lease expired and the
//! job was re-leased; a job the uploader never held; a wrong digest), and unauthenticated
//! clients refused with UNAUTHENTICATED.

use super::harness::*;
use shearfarm::ShapeRow;
use shearfarm::job::JobSpec;
use shearfarm_coordinator::rowfile;
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::{JobKey, PROTOCOL_VERSION, pb};
use shearfarm_worker::conn::{Client, client};
use std::time::Duration;

const TOKEN: &str = "e2e-s3cret";

async fn register(c: &mut Client) -> String {
    c.register(pb::RegisterRequest {
        protocol_version: PROTOCOL_VERSION,
        hostname: "e2e".into(),
        threads: 1,
        software_version: "e2e".into(),
        build: shearfarm_proto::build_info::BUILD.into(),
        spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
    })
    .await
    .expect("register")
    .into_inner()
    .worker_id
}

async fn upload(
    c: &mut Client,
    key: JobKey,
    epoch: u64,
    worker_id: &str,
    rows: &[ShapeRow],
    digest: u32,
) -> Result<pb::UploadResponse, tonic::Status> {
    use pb::upload_message::Msg;
    let msgs = vec![
        Msg::Header(pb::UploadHeader {
            key: Some(key.into()),
            epoch,
            worker_id: worker_id.into(),
            n_rows: rows.len() as u64,
        }),
        Msg::Batch(rows_to_batch(rows)),
        Msg::Trailer(pb::UploadTrailer {
            count: rows.len() as u64,
            digest,
        }),
    ];
    let stream = tokio_stream::iter(msgs.into_iter().map(|m| pb::UploadMessage { msg: Some(m) }));
    c.upload(stream).await.map(|r| r.into_inner())
}

fn assert_rejected(r: Result<pb::UploadResponse, tonic::Status>, what: &str) {
    match r {
        Ok(resp) => panic!("{what}: accepted ({resp:?})"),
        Err(s) => assert!(
            !matches!(
                s.code(),
                tonic::Code::Ok | tonic::Code::Unavailable | tonic::Code::Unknown
            ),
            "{what}: unexpected status {s:?}"
        ),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stale_and_foreign_uploads_store_nothing_and_tokens_are_required() {
    let dir = temp_dir();
    let mut shape = Shape::new(1, 5);
    shape.realisations = 1; // a single job
    shape.ttl_s = 1.0;
    shape.heartbeat_s = 0.25;
    let mut cfg = serve_config(&shape, dir.path());
    cfg.token = Some(TOKEN.into());
    let co = InProc::start(cfg).await;
    let rows_dir = dir.path().join("out").join("rows");
    let stored = || rowfile::list(&rows_dir).map(|v| v.len()).unwrap_or(0);

    // Unauthenticated: no token, a wrong token, on both services.
    for token in [None, Some("wrong")] {
        let mut anon = client(&co.url, token, None).unwrap();
        let e = anon
            .register(pb::RegisterRequest {
                protocol_version: PROTOCOL_VERSION,
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated, "{token:?}: {e:?}");
        let mut user = campaign_client(&co.url, token).await;
        let e = user
            .get_progress(pb::GetProgressRequest {})
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
    }
    let mut cfg = worker_config(&co.url, 1);
    cfg.token = None;
    let r = within(
        Duration::from_secs(10),
        "unauthenticated worker",
        shearfarm_worker::run(cfg, shearfarm_worker::signals::Shutdown::never()),
    )
    .await;
    assert!(
        matches!(r, Err(shearfarm_worker::WorkerError::Unauthenticated(_))),
        "{r:?}"
    );

    // Worker A leases the job and goes silent; its lease expires and worker B gets the job.
    let mut a = client(&co.url, Some(TOKEN), None).unwrap();
    let mut b = client(&co.url, Some(TOKEN), None).unwrap();
    let mut c = client(&co.url, Some(TOKEN), None).unwrap();
    let (wa, wb, wc) = (
        register(&mut a).await,
        register(&mut b).await,
        register(&mut c).await,
    );
    let g1 = a
        .lease_job(pb::LeaseJobRequest {
            worker_id: wa.clone(),
            wait_ms: 2000,
        })
        .await
        .unwrap()
        .into_inner();
    let g1 = g1.grant.expect("A gets the job");
    let key: JobKey = g1.key.unwrap().try_into().unwrap();
    let spec = JobSpec::try_from(g1.spec.clone().unwrap()).unwrap();
    let rows = shearfarm_worker::compute::measure_all_vec(&spec);
    let digest = digest_rows(&rows);
    let g2 = poll_for(
        Duration::from_secs(15),
        "the expired job to be leased to B",
        || {
            let mut b = b.clone();
            let wb = wb.clone();
            async move {
                let r = b
                    .lease_job(pb::LeaseJobRequest {
                        worker_id: wb,
                        wait_ms: 500,
                    })
                    .await
                    .unwrap()
                    .into_inner();
                r.grant
            }
        },
    )
    .await;
    assert_eq!(g2.key, g1.key);
    assert!(g2.epoch > g1.epoch, "re-leased with a newer epoch");

    // A's stale upload (valid rows, old epoch) is rejected and stores nothing.
    assert_rejected(
        upload(&mut a, key, g1.epoch, &wa, &rows, digest).await,
        "stale upload",
    );
    assert_eq!(stored(), 0);
    // C never held the job: neither with the current epoch nor for a job outside the campaign.
    assert_rejected(
        upload(&mut c, key, g2.epoch, &wc, &rows, digest).await,
        "upload by a non-holder",
    );
    let foreign = JobKey {
        region: key.region + 1,
        realisation: 0,
    };
    assert_rejected(
        upload(&mut c, foreign, 1, &wc, &rows, digest).await,
        "upload of an unknown job",
    );
    // B's own upload with a wrong digest or a short count is rejected too.
    assert_rejected(
        upload(&mut b, key, g2.epoch, &wb, &rows, digest ^ 1).await,
        "wrong digest",
    );
    assert_rejected(
        upload(
            &mut b,
            key,
            g2.epoch,
            &wb,
            &rows[..4],
            digest_rows(&rows[..4]),
        )
        .await,
        "missing rows",
    );
    assert_eq!(stored(), 0, "rejected uploads store nothing");
    let mut user = campaign_client(&co.url, Some(TOKEN)).await;
    let leased = jobs_in(&mut user, pb::JobState::Leased).await;
    assert_eq!(leased.len(), 1, "the job is still B's");
    assert_eq!(leased[0].epoch, g2.epoch);

    // B commits; a repeat is a duplicate and changes nothing.
    let ok = upload(&mut b, key, g2.epoch, &wb, &rows, digest)
        .await
        .expect("B's upload");
    assert_eq!(ok.outcome, pb::UploadOutcome::Committed as i32);
    assert_eq!(ok.rows, 5);
    let again = upload(&mut b, key, g2.epoch, &wb, &rows, digest)
        .await
        .expect("repeat upload");
    assert_eq!(again.outcome, pb::UploadOutcome::Duplicate as i32);
    // A's stale upload after the commit is not stored either (rejected or duplicate).
    if let Ok(r) = upload(&mut a, key, g1.epoch, &wa, &rows, digest).await {
        assert_eq!(r.outcome, pb::UploadOutcome::Duplicate as i32);
    }
    let files = rowfile::list(&rows_dir).unwrap();
    assert_eq!(files.len(), 1);
    let (_, back) = rowfile::read_all(&files[0]).unwrap();
    assert_eq!(back, rows, "the committed rows read back bit for bit");
    let done = jobs_in(&mut user, pb::JobState::Done).await;
    assert_eq!((done.len(), done[0].rows), (1, 5));
    drop(user);
    co.stop().await;
}
