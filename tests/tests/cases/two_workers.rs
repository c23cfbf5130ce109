//! Acceptance 1: two workers complete a small campaign; every row is present exactly once and
//! the summary has finite m, c and errors.

use super::harness::*;
use shearfarm_proto::{JobKey, pb};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_workers_complete_a_campaign_exactly_once() {
    let dir = temp_dir();
    let shape = Shape::new(8, 30);
    let co = InProc::start(serve_config(&shape, dir.path())).await;
    let rc = co.coord.shared.campaign.clone();
    let wc = worker_config(&co.url, 1);
    let w1 = spawn_worker(wc.clone());
    let w2 = spawn_worker(wc);
    co.wait_finished(Duration::from_secs(90)).await;
    let s1 = within(Duration::from_secs(20), "worker 1 exit", w1)
        .await
        .unwrap()
        .expect("worker 1");
    let s2 = within(Duration::from_secs(20), "worker 2 exit", w2)
        .await
        .unwrap()
        .expect("worker 2");
    // Each job is committed once; a worker that lost a lease under load (or heard "done"
    // first) counts it as lost or duplicate, never as a second commit.
    let committed = s1.jobs_committed + s2.jobs_committed;
    let other = s1.jobs_lost + s2.jobs_lost + s1.jobs_duplicate + s2.jobs_duplicate;
    assert!(committed <= 32 && committed + other >= 32, "{s1:?} {s2:?}");
    assert!(
        s1.jobs_committed > 0 && s2.jobs_committed > 0,
        "both workers should have worked: {s1:?} {s2:?}"
    );
    assert_eq!(s1.rows_committed + s2.rows_committed, committed * 30);

    let mut client = campaign_client(&co.url, None).await;
    let p = client
        .get_progress(pb::GetProgressRequest {})
        .await
        .unwrap()
        .into_inner();
    assert!(p.finished);
    assert_eq!(
        (
            p.jobs_total,
            p.jobs_done,
            p.jobs_pending,
            p.jobs_leased,
            p.jobs_failed
        ),
        (32, 32, 0, 0, 0)
    );
    assert_eq!(p.rows_committed, 8 * 4 * 30);
    let done = jobs_in(&mut client, pb::JobState::Done).await;
    assert_eq!(done.len(), 32);
    drop(client);

    // The client commands against the live coordinator.
    let cli = |args: &[&str]| {
        let mut c = tokio::process::Command::new(COORDINATOR_BIN);
        c.args(args)
            .arg("--addr")
            .arg(&co.url)
            .env("RUST_LOG", "warn")
            .env_remove("SHEARFARM_TOKEN");
        c
    };
    let status = cli(&["status"]).output().await.unwrap();
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(
        status.status.success(),
        "status: {}",
        String::from_utf8_lossy(&status.stderr)
    );
    assert!(
        text.contains("32/32 jobs done (100.0%), finished"),
        "{text}"
    );
    assert!(
        text.contains("pending 0  leased 0  done 32  failed 0"),
        "{text}"
    );
    let watch = cli(&["status", "--watch", "--interval", "0.1"])
        .output()
        .await
        .unwrap();
    assert!(
        watch.status.success()
            && String::from_utf8_lossy(&watch.stdout).contains("32/32 jobs done")
    );
    let summary_out = cli(&["summary"]).output().await.unwrap();
    let text = String::from_utf8_lossy(&summary_out.stdout);
    assert!(
        summary_out.status.success() && text.contains("basic-0.02") && text.contains("m1"),
        "{text}"
    );
    let jobs = cli(&["jobs", "--state", "done"]).output().await.unwrap();
    assert!(String::from_utf8_lossy(&jobs.stdout).contains("32 jobs"));
    let failed = cli(&["jobs", "--state", "failed"]).output().await.unwrap();
    assert!(String::from_utf8_lossy(&failed.stdout).contains("0 jobs"));

    let outcome = co.stop().await;
    assert!(outcome.finished);
    let summary = outcome.summary.expect("final summary");
    assert_summary_finite(&summary);
    let out = dir.path().join("out");
    let on_disk: shearfarm_coordinator::Summary =
        serde_json::from_str(&std::fs::read_to_string(summary_json(&out)).unwrap()).unwrap();
    assert_summaries_close(&on_disk, &summary, 1e-14);
    assert!(out.join("summary.md").is_file());

    let rows = read_rows(&out);
    assert_rows_exactly_once(&rows, &rc.regions, 4, 30, rc.variants.len() as u16);
    assert_rows_match_science(&rows, |region, realisation| {
        rc.job_spec(JobKey {
            region,
            realisation,
        })
    });
}
