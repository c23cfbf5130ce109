//! Issue 17, defect 5: the output disk fills up mid-campaign, for real (`ENOSPC` from the
//! kernel). The coordinator process runs in its own mount namespace (`unshare -rm`, no root
//! needed where unprivileged user namespaces are allowed) with a small tmpfs mounted over its
//! rows directory, partly filled with a ballast file; the state database is on the normal
//! disk. After a few row files the disk is full: the coordinator must stop leasing, report
//! NOT_SERVING and the fault in `status`, keep what is committed, and resume by itself once the
//! ballast is removed (from inside the namespace, when the test creates a flag file). At the
//! end every job is done once, uncharged and never lost.
//!
//! Where `unshare -rm` or the tmpfs mount is not permitted the case says so on stderr and
//! passes without running (the handler tests in `coordinator/src/grpc/storage_tests.rs`
//! cover the same logic with injected faults).

use super::harness::*;
use shearfarm_coordinator::health::{self, Probe};
use shearfarm_proto::pb;
use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

const PAGE: u64 = 4096;

/// Whether this machine lets us mount a tmpfs in a new user + mount namespace.
fn namespaces_available(probe_dir: &Path) -> bool {
    std::process::Command::new("unshare")
        .args([
            "-rm",
            "sh",
            "-c",
            "mount -t tmpfs -o size=64k tmpfs \"$1\"",
            "sh",
        ])
        .arg(probe_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

async fn progress(url: &str) -> Option<pb::Progress> {
    let mut c = shearfarm_coordinator::client::connect(url, None)
        .await
        .ok()?;
    c.get_progress(pb::GetProgressRequest {})
        .await
        .ok()
        .map(|r| r.into_inner())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_output_disk_stops_leasing_and_resumes_when_space_returns() {
    let dir = temp_dir();
    let d = dir.path();
    let probe = d.join("probe");
    std::fs::create_dir_all(&probe).unwrap();
    if !namespaces_available(&probe) {
        eprintln!(
            "skipped: `unshare -rm` with a tmpfs mount is not permitted here (the injected-fault handler tests still run)"
        );
        return;
    }
    let shape = Shape::new(2, 20);
    let out = d.join("out");
    let rows = out.join("rows");
    std::fs::create_dir_all(&rows).unwrap();
    let (c, text) = campaign(&shape, &out);
    let rc = c.resolve().unwrap();
    let jobs = rc.job_keys().len() as u64;
    let file_bytes = rc.rows_per_job() * shearfarm_proto::digest::ROW_BYTES as u64 + 512;
    let file_pages = file_bytes.div_ceil(PAGE);
    // Room for three row files beside a 1 MiB ballast: the fourth upload hits ENOSPC.
    let ballast_pages = 256;
    let size = (ballast_pages + 3 * file_pages + 1) * PAGE;
    let campaign_file = d.join("campaign.toml");
    std::fs::write(&campaign_file, text).unwrap();
    let addr_file = d.join("addr.json");
    let free_flag = d.join("free-space-now");
    let script = r#"
rows="$1"; size="$2"; ballast="$3"; flag="$4"; shift 4
mount -t tmpfs -o size="$size" tmpfs "$rows" || exit 97
dd if=/dev/zero of="$rows/ballast" bs=4096 count="$ballast" 2>/dev/null || exit 98
( while [ ! -e "$flag" ]; do sleep 0.1; done; rm -f "$rows/ballast" ) &
exec "$@"
"#;
    let mut child = tokio::process::Command::new("unshare")
        .args(["-rm", "sh", "-c", script, "sh"])
        .arg(&rows)
        .arg(size.to_string())
        .arg(ballast_pages.to_string())
        .arg(&free_flag)
        .arg(COORDINATOR_BIN)
        .arg("serve")
        .arg("--campaign")
        .arg(&campaign_file)
        .arg("--state")
        .arg(d.join("state"))
        .arg("--listen")
        .arg("127.0.0.1:0")
        .arg("--address-file")
        .arg(&addr_file)
        .arg("--exit-when-finished")
        .env("RUST_LOG", "warn")
        .env_remove("SHEARFARM_TOKEN")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .expect("spawn unshare");
    let url = poll_for(Duration::from_secs(30), "the address file", || async {
        let t = std::fs::read_to_string(&addr_file).ok()?;
        let v: serde_json::Value = serde_json::from_str(&t).ok()?;
        v["url"].as_str().map(str::to_owned)
    })
    .await;
    let worker = spawn_worker(worker_config(&url, 1));
    let ep = health::endpoint(&url, None, None).unwrap();

    // The disk fills: NOT_SERVING, and the status names the fault.
    wait_until(Duration::from_secs(60), "health NOT_SERVING", || async {
        matches!(
            health::check_once(&ep, "", None, Duration::from_secs(2)).await,
            Probe::NotServing(_)
        )
    })
    .await;
    let p = progress(&url)
        .await
        .expect("status answers during the fault");
    assert!(
        p.storage_fault.contains("disk full") && p.storage_fault.contains("row files"),
        "{}",
        p.storage_fault
    );
    assert!(
        (1..jobs).contains(&p.jobs_done),
        "some jobs committed before the disk filled: {}",
        p.jobs_done
    );
    assert!(
        shearfarm_coordinator::client::format_progress(&p).contains("STORAGE FAULT"),
        "status shows the fault"
    );
    let mut cc = campaign_client(&url, None).await;
    let done_before = jobs_in(&mut cc, pb::JobState::Done).await;

    // Space returns: the coordinator notices by itself and the campaign completes.
    std::fs::write(&free_flag, b"").unwrap();
    let status = within(
        Duration::from_secs(120),
        "the coordinator to finish",
        child.wait(),
    )
    .await
    .expect("wait for the coordinator");
    assert!(status.success(), "coordinator exit: {status:?}");
    let stats = within(Duration::from_secs(30), "worker exit", worker)
        .await
        .unwrap()
        .expect("worker");
    assert_eq!(stats.jobs_committed, jobs);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(summary_json(&out)).unwrap()).unwrap();
    assert_eq!(summary["is_final"].as_bool(), Some(true), "{summary}");
    assert_eq!(
        summary["variants"][0]["jobs_done"].as_u64(),
        Some(jobs),
        "{summary}"
    );
    // Nothing committed before the fault was redone, nothing was charged or lost.
    assert!(
        stats.jobs_lost == 0 && stats.jobs_abandoned == 0,
        "{stats:?}"
    );
    assert!(!done_before.is_empty());
}
