//! `shearfarm-coordinator run --campaign FILE` (issue 20): a two-variant campaign file runs
//! locally in one command, the flags given override the file, and a bad file is named with its
//! line.

use super::harness::*;
use std::time::Duration;

/// One region × 4 realisations × 4 objects × 2 variants (LM and adaptive moments): seconds.
fn campaign_text(out: &std::path::Path) -> String {
    format!(
        r#"name = "two-variants"
seed = 5
objects_per_region = 4

[[variants]]
name = "lm"
preset = "basic-0.02"

[[variants]]
name = "admom"
preset = "basic-0.02"
[variants.measure]
method = "admom"

[regions]
count = 1

[output]
dir = {:?}
bootstrap_replicates = 20
live_replicates = 8
"#,
        out.display().to_string()
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_campaign_runs_a_two_variant_file() {
    let dir = temp_dir();
    let out = dir.path().join("from-file");
    let file = dir.path().join("two.toml");
    std::fs::write(&file, campaign_text(&out)).unwrap();
    let run = tokio::process::Command::new(COORDINATOR_BIN)
        .arg("run")
        .arg("--campaign")
        .arg(&file)
        // Overrides the file's seed; everything else (and the output dir) comes from the file.
        .args(["--seed", "9", "--workers", "2", "--threads-per-worker", "1"])
        .arg("--worker-bin")
        .arg(WORKER_BIN)
        .arg("--quiet")
        .env("RUST_LOG", "warn")
        .kill_on_drop(true)
        .output();
    let run = within(Duration::from_secs(90), "run --campaign", run)
        .await
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("| lm |") && stdout.contains("| admom |"),
        "{stdout}"
    );
    let (c, _) = shearfarm_coordinator::Campaign::load(&out.join("campaign.toml")).unwrap();
    assert_eq!((c.name.as_str(), c.seed), ("two-variants", 9));
    assert_eq!(c.variants.len(), 2);
    let rc = c.resolve().unwrap();
    let rows = read_rows(&out);
    assert_rows_exactly_once(&rows, &rc.regions, 4, 4, 2);
    assert!(rows.iter().all(|r| r.region == rc.regions[0]));

    // A bad value: the error names the file and the line, and nothing runs.
    std::fs::write(
        &file,
        campaign_text(&out).replace("bootstrap_replicates = 20", "bootstrap_replicates = 1"),
    )
    .unwrap();
    let bad = tokio::process::Command::new(COORDINATOR_BIN)
        .arg("run")
        .arg("--campaign")
        .arg(&file)
        .arg("--worker-bin")
        .arg(WORKER_BIN)
        .arg("--quiet")
        .output();
    let bad = within(Duration::from_secs(30), "run --campaign (bad)", bad)
        .await
        .unwrap();
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success());
    assert!(
        stderr.contains("two.toml:20:") && stderr.contains("bootstrap_replicates = 1"),
        "{stderr}"
    );
}
