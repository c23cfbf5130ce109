//! Issue 17, defect 10 (Slurm): a worker array element must not end for good while the
//! campaign's coordinator job waits in the queue (requeued after its walltime, preempted).
//! `deploy/slurm/workers-array.sbatch` runs here as a plain bash script, with stand-ins for
//! `srun` (runs the command) and `squeue` (says PENDING while a flag file exists), against the
//! real coordinator and worker programs:
//!
//! 1. no coordinator yet: the element keeps waiting past `SHEARFARM_WAIT_ADDR` because the
//!    coordinator job is "queued";
//! 2. a coordinator starts, the worker registers; the coordinator is SIGKILLed (a node
//!    failure) and stays away longer than the worker's `--give-up-after`: the worker exits 3
//!    and the element waits for it again;
//! 3. a coordinator restarted on the same state finishes the campaign; the element exits 0.
//!
//! Before the fix the element exited after step 1 (and, had it got that far, after step 2).

use super::harness::*;
use shearfarm_proto::pb;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

fn script(path: &Path, body: &str) {
    std::fs::write(path, body).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
}

fn coordinator(run: &Path) -> tokio::process::Child {
    tokio::process::Command::new(COORDINATOR_BIN)
        .arg("serve")
        .arg("--campaign")
        .arg(run.join("campaign.toml"))
        .arg("--state")
        .arg(run.join("state"))
        .arg("--out")
        .arg(run.join("out"))
        .arg("--listen")
        .arg("127.0.0.1:0")
        .arg("--token-file")
        .arg(run.join("token"))
        .arg("--address-file")
        .arg(run.join("coordinator.json"))
        .arg("--exit-when-finished")
        .env("RUST_LOG", "warn")
        .env_remove("SHEARFARM_TOKEN")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .expect("spawn the coordinator")
}

fn log_has(log: &Path, needle: &str) -> bool {
    std::fs::read_to_string(log).is_ok_and(|t| t.contains(needle))
}

async fn progress(url: &str, token: &str) -> Option<pb::Progress> {
    let mut c = shearfarm_coordinator::client::connect(url, Some(token))
        .await
        .ok()?;
    c.get_progress(pb::GetProgressRequest {})
        .await
        .ok()
        .map(|r| r.into_inner())
}

fn address_url(run: &Path) -> Option<String> {
    let t = std::fs::read_to_string(run.join("coordinator.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&t).ok()?;
    v["url"].as_str().map(str::to_owned)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_element_waits_for_a_requeued_coordinator() {
    let dir = temp_dir();
    let run = dir.path().join("run");
    let bin = dir.path().join("bin");
    let fake = dir.path().join("fakebin");
    for d in [&run, &bin, &fake] {
        std::fs::create_dir_all(d).unwrap();
    }
    let (_, text) = campaign(&Shape::new(6, 12), &run.join("out"));
    std::fs::write(run.join("campaign.toml"), text).unwrap();
    std::fs::write(run.join("token"), "requeue-test-token\n").unwrap();
    std::os::unix::fs::symlink(COORDINATOR_BIN, bin.join("shearfarm-coordinator")).unwrap();
    std::os::unix::fs::symlink(WORKER_BIN, bin.join("shearfarm-worker")).unwrap();
    script(
        &fake.join("srun"),
        "#!/bin/sh\nwhile [ $# -gt 0 ]; do case \"$1\" in --*) shift ;; *) break ;; esac; done\nexec \"$@\"\n",
    );
    let queued = dir.path().join("coordinator-queued");
    std::fs::write(&queued, b"").unwrap();
    script(
        &fake.join("squeue"),
        &format!(
            "#!/bin/sh\n[ -e '{}' ] && echo PENDING\nexit 0\n",
            queued.display()
        ),
    );
    let deploy = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm");
    let log = dir.path().join("element.log");
    let path = format!(
        "{}:{}",
        fake.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut element = tokio::process::Command::new("bash")
        .arg(deploy.join("workers-array.sbatch"))
        .env("PATH", path)
        .env("SHEARFARM_RUN_DIR", &run)
        .env("SHEARFARM_DEPLOY", &deploy)
        .env("SHEARFARM_BIN_DIR", &bin)
        .env("SHEARFARM_COORD_JOB", "4242")
        .env("SHEARFARM_WAIT_ADDR", "2")
        .env("SHEARFARM_GIVE_UP_AFTER", "2")
        .env("SHEARFARM_THREADS", "1")
        .env("RUST_LOG", "warn")
        .env_remove("SLURM_JOB_ID")
        .env_remove("SHEARFARM_TOKEN")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .kill_on_drop(true)
        .spawn()
        .expect("run the worker array script");

    // 1. No coordinator: still waiting after SHEARFARM_WAIT_ADDR, because its job is queued.
    wait_until(
        Duration::from_secs(60),
        "the element to keep waiting",
        || async { log_has(&log, "but its job is still queued: waiting on") },
    )
    .await;
    assert!(element.try_wait().unwrap().is_none(), "the element ended");

    // 2. A coordinator comes, the worker registers, the coordinator dies for good.
    let mut first = coordinator(&run);
    let url = poll_for(Duration::from_secs(30), "the address file", || async {
        address_url(&run)
    })
    .await;
    wait_until(
        Duration::from_secs(60),
        "the worker to register",
        || async {
            progress(&url, "requeue-test-token")
                .await
                .is_some_and(|p| !p.workers.is_empty())
        },
    )
    .await;
    first.kill().await.unwrap();
    let _ = std::fs::remove_file(run.join("coordinator.json"));
    wait_until(
        Duration::from_secs(60),
        "the worker to give up and the element to wait again",
        || async { log_has(&log, "whose job is still queued: waiting for it again") },
    )
    .await;
    assert!(element.try_wait().unwrap().is_none(), "the element ended");

    // 3. The requeued coordinator starts on the same state and the campaign finishes.
    let mut second = coordinator(&run);
    let status = within(
        Duration::from_secs(180),
        "the element to finish",
        element.wait(),
    )
    .await
    .unwrap();
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "element exit {status:?}\n{text}");
    within(
        Duration::from_secs(30),
        "the coordinator to exit",
        second.wait(),
    )
    .await
    .unwrap();
    let summary = std::fs::read_to_string(run.join("out/summary.json")).unwrap();
    assert!(summary.contains("\"is_final\": true"), "{summary}");
}
