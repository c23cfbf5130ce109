//! Acceptance 2: a worker process SIGKILLed in the middle of a job. Its lease expires, the job
//! is leased again (next epoch) and the campaign completes with no missing or duplicate rows.

use super::harness::*;
use shearfarm_proto::{JobKey, pb};
use std::process::Stdio;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_workers_job_is_leased_again_and_the_campaign_completes() {
    let dir = temp_dir();
    let mut shape = Shape::new(2, 30);
    shape.ttl_s = 1.5;
    shape.heartbeat_s = 0.3;
    let co = InProc::start(serve_config(&shape, dir.path())).await;
    let rc = co.coord.shared.campaign.clone();

    // The victim: a real worker process, slow enough (30 objects × 50 ms) to be killed mid-job.
    let mut victim = tokio::process::Command::new(WORKER_BIN)
        .args([
            "--coordinator",
            &co.url,
            "--threads",
            "1",
            "--fault-delay-ms",
            "50",
            "--batch-rows",
            "4",
        ])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .expect("spawn the worker binary");
    let mut client = campaign_client(&co.url, None).await;
    let held = poll_for(Duration::from_secs(30), "the victim to lease a job", || {
        let mut c = client.clone();
        async move {
            jobs_in(&mut c, pb::JobState::Leased)
                .await
                .into_iter()
                .next()
        }
    })
    .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    victim.start_kill().expect("SIGKILL");
    let status = within(Duration::from_secs(10), "victim exit", victim.wait())
        .await
        .unwrap();
    assert!(!status.success(), "the victim was killed: {status}");
    let done = jobs_in(&mut client, pb::JobState::Done).await;
    assert!(
        !done.iter().any(|j| j.key == held.key),
        "the job finished before the kill: the test proves nothing"
    );

    // A healthy worker finishes the campaign, including the victim's job once its lease expires.
    let w = spawn_worker(worker_config(&co.url, 2));
    co.wait_finished(Duration::from_secs(60)).await;
    let stats = within(Duration::from_secs(20), "worker exit", w)
        .await
        .unwrap()
        .expect("worker");
    assert_eq!(stats.jobs_committed, 8, "{stats:?}");

    let done = jobs_in(&mut client, pb::JobState::Done).await;
    assert_eq!(done.len(), 8);
    let again = done
        .iter()
        .find(|j| j.key == held.key)
        .expect("the killed job is done");
    assert!(
        again.epoch > held.epoch,
        "re-leased with a newer epoch: {again:?} vs {held:?}"
    );
    assert!(again.requeues >= 1, "the lost lease is counted: {again:?}");
    assert_ne!(again.worker_id, held.worker_id);
    drop(client);

    let outcome = co.stop().await;
    assert!(outcome.finished);
    let rows = read_rows(&dir.path().join("out"));
    assert_rows_exactly_once(&rows, &rc.regions, 4, 30, rc.variants.len() as u16);
    assert_rows_match_science(&rows, |region, realisation| {
        rc.job_spec(JobKey {
            region,
            realisation,
        })
    });
}
