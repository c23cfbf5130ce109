//! Acceptance 3: the coordinator process SIGKILLed mid-campaign and restarted on the same
//! state directory (and port). The workers keep running and reconnect; the campaign resumes,
//! completes, and its summary equals that of an uninterrupted run with the same seed.

use super::harness::*;
use shearfarm_proto::pb;
use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

fn spawn_coordinator(campaign: &Path, state: &Path, listen: &str) -> tokio::process::Child {
    tokio::process::Command::new(COORDINATOR_BIN)
        .arg("serve")
        .arg("--campaign")
        .arg(campaign)
        .arg("--state")
        .arg(state)
        .arg("--listen")
        .arg(listen)
        .env("RUST_LOG", "warn")
        .env_remove("SHEARFARM_TOKEN")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .expect("spawn the coordinator binary")
}

async fn progress(url: &str) -> Option<pb::Progress> {
    let mut c = shearfarm_coordinator::client::connect(url, None)
        .await
        .ok()?;
    Some(
        c.get_progress(pb::GetProgressRequest {})
            .await
            .ok()?
            .into_inner(),
    )
}

fn assert_close(a: f64, b: f64, what: &str) {
    // Same rows and the same bootstrap seed: only the order of floating-point sums may differ.
    let tol = 1e-12 * a.abs().max(b.abs()).max(1e-300);
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_coordinator_resumes_and_gives_the_same_summary() {
    let dir = temp_dir();
    let shape = Shape::new(4, 20);

    // Reference: the same campaign, uninterrupted.
    let ref_dir = dir.path().join("ref");
    let co = InProc::start(serve_config(&shape, &ref_dir)).await;
    let w1 = spawn_worker(worker_config(&co.url, 1));
    let w2 = spawn_worker(worker_config(&co.url, 1));
    co.wait_finished(Duration::from_secs(60)).await;
    for w in [w1, w2] {
        within(Duration::from_secs(20), "reference worker exit", w)
            .await
            .unwrap()
            .expect("worker");
    }
    let reference = co.stop().await.summary.expect("reference summary");

    // Interrupted: a real coordinator process, killed after some jobs are committed.
    let int = dir.path().join("int");
    std::fs::create_dir_all(&int).unwrap();
    let (_, text) = campaign(&shape, &int.join("out"));
    let campaign_file = int.join("campaign.toml");
    std::fs::write(&campaign_file, text).unwrap();
    let state = int.join("state");
    let listen = format!("127.0.0.1:{}", free_port());
    let url = format!("http://{listen}");
    let mut first = spawn_coordinator(&campaign_file, &state, &listen);
    wait_until(
        Duration::from_secs(30),
        "the coordinator to serve",
        || async { progress(&url).await.is_some() },
    )
    .await;
    let mut wc = worker_config(&url, 1);
    wc.faults.delay_per_row = Duration::from_millis(10); // ≥ 0.2 s per job
    wc.give_up_after = Some(Duration::from_secs(60));
    let w1 = spawn_worker(wc.clone());
    let w2 = spawn_worker(wc);
    wait_until(Duration::from_secs(30), "a few committed jobs", || async {
        progress(&url).await.is_some_and(|p| p.jobs_done >= 4)
    })
    .await;
    first.start_kill().expect("SIGKILL the coordinator");
    within(Duration::from_secs(10), "coordinator exit", first.wait())
        .await
        .unwrap();
    let rows_at_kill = read_rows(&int.join("out")).len();
    assert!(
        rows_at_kill < 16 * 20,
        "the campaign finished before the kill: the test proves nothing"
    );
    tokio::time::sleep(Duration::from_millis(300)).await;

    // Restart on the same state directory and port; the running workers reconnect.
    let mut second = spawn_coordinator(&campaign_file, &state, &listen);
    wait_until(
        Duration::from_secs(60),
        "the resumed campaign to finish",
        || async {
            progress(&url)
                .await
                .is_some_and(|p| p.finished && p.jobs_done == 16)
        },
    )
    .await;
    for w in [w1, w2] {
        within(Duration::from_secs(30), "worker exit", w)
            .await
            .unwrap()
            .expect("workers survive the restart");
    }
    let client = campaign_client(&url, None).await;
    let wire = poll_for(Duration::from_secs(30), "the final summary", || {
        let mut c = client.clone();
        async move {
            Some(
                c.get_summary(pb::GetSummaryRequest {})
                    .await
                    .unwrap()
                    .into_inner(),
            )
            .filter(|r| r.is_final)
        }
    })
    .await;
    drop(client);
    sigterm(second.id().expect("pid"));
    let status = within(
        Duration::from_secs(20),
        "coordinator shutdown",
        second.wait(),
    )
    .await
    .unwrap();
    assert!(status.success(), "SIGTERM exits cleanly: {status}");

    let resumed: shearfarm_coordinator::Summary =
        serde_json::from_str(&std::fs::read_to_string(summary_json(&int.join("out"))).unwrap())
            .unwrap();
    assert_summary_finite(&resumed);
    assert_eq!(resumed.variants.len(), reference.variants.len());
    for ((a, b), w) in resumed
        .variants
        .iter()
        .zip(&reference.variants)
        .zip(&wire.variants)
    {
        assert_eq!(a.name, b.name);
        assert_eq!(a.n_objects, b.n_objects);
        assert_eq!(w.n_objects, a.n_objects);
        for (what, x, y) in [
            ("R11", a.r11, b.r11),
            ("R22", a.r22, b.r22),
            ("m1", a.m1, b.m1),
            ("m1_err", a.m1_err, b.m1_err),
            ("m2", a.m2, b.m2),
            ("m2_err", a.m2_err, b.m2_err),
            ("c1", a.c1, b.c1),
            ("c1_err", a.c1_err, b.c1_err),
            ("c2", a.c2, b.c2),
            ("c2_err", a.c2_err, b.c2_err),
        ] {
            assert_close(x, y, what);
        }
    }
    let rc = shearfarm_coordinator::Campaign::load(&campaign_file)
        .unwrap()
        .0
        .resolve()
        .unwrap();
    let rows = read_rows(&int.join("out"));
    assert_rows_exactly_once(&rows, &rc.regions, 4, 20, rc.variants.len() as u16);
}
