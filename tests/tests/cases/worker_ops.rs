//! Worker ergonomics for batch systems, end to end: finding the coordinator through its
//! address file (also after it restarts elsewhere), the deadline check, and the upload
//! concurrency limit (workers back off on RESOURCE_EXHAUSTED and the campaign still
//! completes).

use super::harness::*;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn workers_find_the_coordinator_through_the_address_file() {
    let dir = temp_dir();
    let file = dir.path().join("shared/coordinator.addr");
    let shape = Shape::new(2, 3);

    // The worker starts first and waits for the file.
    let mut wc = worker_config("http://unused.invalid:1", 1);
    wc.coordinator_file = Some(file.clone());
    let mut first = serve_config(&shape, dir.path());
    first.address_file = Some(file.clone());
    first.exit_when_finished = false;
    wc.max_jobs = Some(2);
    let w = spawn_worker(wc.clone());
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!w.is_finished(), "the worker waits for the address file");
    let co = InProc::start(first).await;
    let s = within(Duration::from_secs(60), "first worker", w)
        .await
        .unwrap()
        .expect("worker via address file");
    assert_eq!(s.jobs_committed, 2, "{s:?}");
    co.stop().await;

    // The coordinator is "resubmitted" on another port with the same state: epoch 2. A worker
    // started with the stale file (pointing at the dead port) follows the rewrite.
    let stale = std::fs::read_to_string(&file).unwrap();
    assert!(stale.contains("\"epoch\":1"), "{stale}");
    let mut wc2 = wc.clone();
    wc2.max_jobs = None;
    let w2 = spawn_worker(wc2);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut second = serve_config(&shape, dir.path());
    second.address_file = Some(file.clone());
    let co = InProc::start(second).await;
    // serve writes the file right after it starts (asynchronously to this task).
    let f2 = file.clone();
    wait_until(Duration::from_secs(10), "address file epoch 2", move || {
        let f = f2.clone();
        async move { std::fs::read_to_string(&f).is_ok_and(|t| t.contains("\"epoch\":2")) }
    })
    .await;
    co.wait_finished(Duration::from_secs(60)).await;
    let s2 = within(Duration::from_secs(30), "second worker", w2)
        .await
        .unwrap()
        .expect("worker follows the new address");
    assert!(s2.jobs_committed >= 1, "{s2:?}");
    let out = co.stop().await;
    assert!(out.finished);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_does_not_lease_past_its_deadline() {
    let dir = temp_dir();
    let shape = Shape::new(1, 2);
    let co = InProc::start(serve_config(&shape, dir.path())).await;
    let now = shearfarm_worker::deadline::now_unix();
    // A job takes much longer than what is left: no lease at all.
    let mut wc = worker_config(&co.url, 1);
    wc.deadline_unix = Some(now + 5.0);
    wc.job_time_estimate = Some(Duration::from_secs(60));
    let s = within(Duration::from_secs(10), "deadline worker", spawn_worker(wc))
        .await
        .unwrap()
        .unwrap();
    assert!(s.stopped_for_deadline && s.jobs_leased == 0, "{s:?}");
    // Plenty of time: it works until the campaign is finished.
    let mut wc = worker_config(&co.url, 1);
    wc.deadline_unix = Some(now + 3600.0);
    let s = within(
        Duration::from_secs(60),
        "worker with time",
        spawn_worker(wc),
    )
    .await
    .unwrap()
    .unwrap();
    assert!(!s.stopped_for_deadline && s.jobs_committed == 4, "{s:?}");
    co.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn workers_back_off_at_the_upload_limit_and_finish() {
    let dir = temp_dir();
    let shape = Shape::new(3, 8);
    let mut cfg = serve_config(&shape, dir.path());
    cfg.max_concurrent_uploads = 1;
    let co = InProc::start(cfg).await;
    let rc = co.coord.shared.campaign.clone();
    let mut wc = worker_config(&co.url, 1);
    // Slow objects keep each upload stream open long enough for the others to collide.
    wc.faults.delay_per_row = Duration::from_millis(15);
    let ws: Vec<_> = (0..3).map(|_| spawn_worker(wc.clone())).collect();
    co.wait_finished(Duration::from_secs(90)).await;
    let mut deferred = 0;
    let mut committed = 0;
    for w in ws {
        let s = within(Duration::from_secs(30), "worker exit", w)
            .await
            .unwrap()
            .expect("worker");
        deferred += s.uploads_deferred;
        committed += s.jobs_committed;
    }
    assert_eq!(committed, 12);
    let busy = co
        .coord
        .shared
        .metrics
        .rejected(shearfarm_coordinator::metrics::RejectReason::Busy);
    assert!(
        deferred > 0 && busy >= deferred,
        "deferred {deferred}, busy {busy}"
    );
    let out = co.stop().await;
    assert!(out.finished);
    let rows = read_rows(&dir.path().join("out"));
    assert_rows_exactly_once(&rows, &rc.regions, 4, 8, rc.variants.len() as u16);
}
