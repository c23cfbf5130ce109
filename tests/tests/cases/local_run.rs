//! The one-command local campaign (`shearfarm-coordinator run`) with two worker processes.

use super::harness::*;
use shearfarm_coordinator::local::{RunArgs, run_local};
use std::path::PathBuf;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_local_campaign_runs_to_a_summary() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let mut args = RunArgs::new(&out);
    args.regions = 2;
    args.objects_per_region = 20;
    args.workers = 2;
    args.threads_per_worker = Some(1);
    args.worker_bin = Some(PathBuf::from(WORKER_BIN));
    args.quiet = true;
    let o = within(
        Duration::from_secs(90),
        "local campaign",
        run_local(args.clone()),
    )
    .await
    .expect("local run");
    assert_summary_finite(&o.summary);
    assert!(out.join("summary.json").is_file() && out.join("summary.md").is_file());
    let rc = shearfarm_coordinator::campaign::Campaign::load(&out.join("campaign.toml"))
        .unwrap()
        .0
        .resolve()
        .unwrap();
    let rows = read_rows(&out);
    assert_rows_exactly_once(&rows, &rc.regions, 4, 20, 1);
    // Running it again resumes the finished campaign from its state and gives the same summary.
    let again = within(
        Duration::from_secs(60),
        "local campaign again",
        run_local(args),
    )
    .await
    .expect("second run");
    assert_eq!(again.summary, o.summary);
}
