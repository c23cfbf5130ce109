//! Worker behaviour against a real coordinator: SIGTERM drains (finish within the grace, or
//! abandon and exit 0), measurement panics are reported with Fail, and a worker started
//! before its coordinator connects once the coordinator appears.

use super::harness::*;
use shearfarm_proto::{JobKey, pb};
use std::process::Stdio;
use std::time::{Duration, Instant};

fn slow_worker(url: &str, delay_ms: u64, grace_s: f64) -> tokio::process::Child {
    tokio::process::Command::new(WORKER_BIN)
        .args(["--coordinator", url, "--threads", "1", "--batch-rows", "4"])
        .arg("--fault-delay-ms")
        .arg(delay_ms.to_string())
        .arg("--drain-grace")
        .arg(grace_s.to_string())
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .expect("spawn the worker binary")
}

async fn leased_job(client: &shearfarm_coordinator::client::Client) -> pb::JobInfo {
    poll_for(Duration::from_secs(30), "a leased job", || {
        let mut c = client.clone();
        async move {
            jobs_in(&mut c, pb::JobState::Leased)
                .await
                .into_iter()
                .next()
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_past_the_grace_abandons_the_job_and_exits_0() {
    let dir = temp_dir();
    let mut shape = Shape::new(1, 40);
    shape.realisations = 1;
    let co = InProc::start(serve_config(&shape, dir.path())).await;
    let mut w = slow_worker(&co.url, 100, 0.3); // 4 s job, 0.3 s grace
    let client = campaign_client(&co.url, None).await;
    let held = leased_job(&client).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let t = Instant::now();
    sigterm(w.id().unwrap());
    let status = within(
        Duration::from_secs(10),
        "worker exit after SIGTERM",
        w.wait(),
    )
    .await
    .unwrap();
    assert!(status.success(), "exit status {status}");
    assert!(
        t.elapsed() < Duration::from_secs(3),
        "exited within the grace (+ abandon): {:?}",
        t.elapsed()
    );
    // Abandoned: back to pending at once (no lease expiry needed), nothing stored.
    let mut c = client.clone();
    let pending = jobs_in(&mut c, pb::JobState::Pending).await;
    let j = pending
        .iter()
        .find(|j| j.key == held.key)
        .expect("the abandoned job is pending again");
    assert!(j.requeues >= 1, "{j:?}");
    assert_eq!(read_rows(&dir.path().join("out")).len(), 0);
    drop(c);
    drop(client);
    co.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_within_the_grace_finishes_the_job_and_exits_0() {
    let dir = temp_dir();
    let mut shape = Shape::new(1, 20);
    shape.realisations = 2;
    let co = InProc::start(serve_config(&shape, dir.path())).await;
    let mut w = slow_worker(&co.url, 40, 30.0); // 0.8 s job, 30 s grace
    let client = campaign_client(&co.url, None).await;
    let held = leased_job(&client).await;
    tokio::time::sleep(Duration::from_millis(300)).await; // the grant reached the worker
    sigterm(w.id().unwrap());
    let status = within(
        Duration::from_secs(20),
        "worker exit after SIGTERM",
        w.wait(),
    )
    .await
    .unwrap();
    assert!(status.success(), "exit status {status}");
    let mut c = client.clone();
    let done = jobs_in(&mut c, pb::JobState::Done).await;
    assert!(
        done.iter().any(|j| j.key == held.key),
        "the current job was finished"
    );
    assert_eq!(done.len(), 1, "no new lease after SIGTERM");
    assert_eq!(read_rows(&dir.path().join("out")).len(), 20);
    drop(c);
    drop(client);
    co.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_sigterm_exits_at_once() {
    let dir = temp_dir();
    let mut shape = Shape::new(1, 40);
    shape.realisations = 1;
    let co = InProc::start(serve_config(&shape, dir.path())).await;
    let mut w = slow_worker(&co.url, 100, 30.0); // 4 s job, 30 s grace
    let client = campaign_client(&co.url, None).await;
    leased_job(&client).await;
    tokio::time::sleep(Duration::from_millis(300)).await; // the grant reached the worker
    let pid = w.id().unwrap();
    sigterm(pid);
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        w.try_wait().unwrap().is_none(),
        "the first SIGTERM drains (the job is still running)"
    );
    let t = Instant::now();
    sigterm(pid);
    let status = within(Duration::from_secs(5), "worker exit", w.wait())
        .await
        .unwrap();
    assert_eq!(status.code(), Some(130), "{status}");
    assert!(t.elapsed() < Duration::from_secs(2));
    drop(client);
    co.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_measurement_is_reported_and_the_job_fails_after_max_attempts() {
    let dir = temp_dir();
    let mut shape = Shape::new(1, 10);
    shape.realisations = 1;
    let co = InProc::start(serve_config(&shape, dir.path())).await;
    let max_attempts = co.coord.shared.campaign.campaign.lease.max_attempts as u64;
    let mut wc = worker_config(&co.url, 2);
    wc.faults.panic_at = Some((0, 3));
    let stats = within(Duration::from_secs(30), "worker exit", spawn_worker(wc))
        .await
        .unwrap()
        .expect("worker");
    assert_eq!(stats.jobs_failed, max_attempts, "{stats:?}");
    assert_eq!(stats.jobs_committed, 0);
    let mut client = campaign_client(&co.url, None).await;
    let failed = jobs_in(&mut client, pb::JobState::Failed).await;
    assert_eq!(failed.len(), 1);
    assert!(
        failed[0].last_error.contains("injected fault"),
        "{:?}",
        failed[0].last_error
    );
    assert_eq!(read_rows(&dir.path().join("out")).len(), 0);
    drop(client);
    co.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_started_first_connects_when_the_coordinator_appears() {
    let dir = temp_dir();
    let mut shape = Shape::new(1, 10);
    shape.realisations = 2;
    let listen = format!("127.0.0.1:{}", free_port());
    let w = spawn_worker(worker_config(&format!("http://{listen}"), 1));
    tokio::time::sleep(Duration::from_millis(700)).await;
    assert!(!w.is_finished(), "the worker keeps retrying");
    let co = InProc::start_on(serve_config(&shape, dir.path()), &listen).await;
    let rc = co.coord.shared.campaign.clone();
    let stats = within(Duration::from_secs(30), "worker exit", w)
        .await
        .unwrap()
        .expect("worker");
    assert_eq!(stats.jobs_committed, 2);
    assert!(stats.transient_errors > 0, "it did retry: {stats:?}");
    co.wait_finished(Duration::from_secs(20)).await;
    co.stop().await;
    let rows = read_rows(&dir.path().join("out"));
    assert_rows_exactly_once(&rows, &rc.regions, 2, 10, 1);
    assert_rows_match_science(&rows, |region, realisation| {
        rc.job_spec(JobKey {
            region,
            realisation,
        })
    });
}
