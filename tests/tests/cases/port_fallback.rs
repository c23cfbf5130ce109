//! Issue 17, defect 10 (Slurm): the coordinator's fixed port may be taken on the node a job
//! lands on. `serve --port-fallback --address-file F` binds a free port instead and writes the
//! port it really bound into the address file, where workers look; without the flag `serve`
//! refuses with an error that says what to do. (Before the fix it always exited on a busy
//! port, and the Slurm job with it.)

use super::harness::*;
use shearfarm_coordinator::health::{self, Probe};
use std::process::Stdio;
use std::time::Duration;

fn serve_cmd(
    campaign: &std::path::Path,
    state: &std::path::Path,
    listen: &str,
) -> tokio::process::Command {
    let mut c = tokio::process::Command::new(COORDINATOR_BIN);
    c.arg("serve")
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
        .kill_on_drop(true);
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_busy_port_falls_back_to_a_free_one_named_in_the_address_file() {
    let dir = temp_dir();
    let d = dir.path();
    let (_, text) = campaign(&Shape::new(1, 4), &d.join("out"));
    let campaign_file = d.join("campaign.toml");
    std::fs::write(&campaign_file, text).unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let listen = format!("127.0.0.1:{port}");

    // Without --port-fallback: a clear refusal, exit 1.
    let out = serve_cmd(&campaign_file, &d.join("state0"), &listen)
        .stderr(Stdio::piped())
        .output()
        .await
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("in use") && err.contains("--port-fallback"),
        "{err}"
    );

    // With it: another port, published in the address file, serving.
    let addr_file = d.join("addr.json");
    let mut child = serve_cmd(&campaign_file, &d.join("state"), &listen)
        .arg("--port-fallback")
        .arg("--address-file")
        .arg(&addr_file)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let url = poll_for(Duration::from_secs(30), "the address file", || async {
        let t = std::fs::read_to_string(&addr_file).ok()?;
        let v: serde_json::Value = serde_json::from_str(&t).ok()?;
        v["url"].as_str().map(str::to_owned)
    })
    .await;
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");
    assert!(
        !url.ends_with(&format!(":{port}")),
        "{url} is the busy port"
    );
    let ep = health::endpoint(&url, None, None).unwrap();
    assert_eq!(
        health::wait_serving(&ep, "", None, Duration::from_secs(20)).await,
        Probe::Serving
    );
    child.kill().await.unwrap();
    drop(taken);
}
