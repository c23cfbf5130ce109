//! The one-command local campaign (`shearfarm-coordinator run`) with two worker processes:
//! first the command itself (a process), then the same campaign again in-process, which
//! resumes the finished campaign from its state.

use super::harness::*;
use shearfarm_coordinator::local::{RunArgs, run_local};
use std::path::PathBuf;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_local_campaign_runs_to_a_summary_and_resumes() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let first = tokio::process::Command::new(COORDINATOR_BIN)
        .arg("run")
        .args([
            "--regions",
            "2",
            "--objects-per-region",
            "10",
            "--workers",
            "2",
            "--threads-per-worker",
            "1",
        ])
        .arg("--out")
        .arg(&out)
        .arg("--worker-bin")
        .arg(WORKER_BIN)
        .arg("--quiet")
        .env("RUST_LOG", "warn")
        .kill_on_drop(true)
        .output();
    let first = within(Duration::from_secs(90), "shearfarm-coordinator run", first)
        .await
        .unwrap();
    let stdout = String::from_utf8_lossy(&first.stdout);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert!(
        stdout.contains("| basic-0.02 |") && stdout.contains("finished in"),
        "{stdout}"
    );
    assert!(out.join("summary.md").is_file() && out.join("logs").join("worker-1.log").is_file());
    let summary: shearfarm_coordinator::Summary =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_summary_finite(&summary);
    let rc = shearfarm_coordinator::Campaign::load(&out.join("campaign.toml"))
        .unwrap()
        .0
        .resolve()
        .unwrap();
    let rows = read_rows(&out);
    assert_rows_exactly_once(&rows, &rc.regions, 4, 10, 1);

    // The same flags again, in-process: resumes from the state, measures nothing, same summary.
    let mut args = RunArgs::new(&out);
    args.regions = Some(2);
    args.objects_per_region = Some(10);
    args.threads_per_worker = Some(1);
    args.worker_bin = Some(PathBuf::from(WORKER_BIN));
    args.quiet = true;
    let again = within(
        Duration::from_secs(60),
        "local campaign again",
        run_local(args),
    )
    .await
    .expect("second run");
    assert_summaries_close(&again.summary, &summary, 1e-14);
    assert_eq!(
        read_rows(&out).len(),
        rows.len(),
        "nothing was measured again"
    );
}
