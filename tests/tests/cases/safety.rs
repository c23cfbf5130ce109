//! Issue 17, defects 2 and 9 end to end: a worker of another job-spec schema is refused at
//! Register and exits with code 2; `serve` refuses a non-loopback address without a token
//! unless `--insecure`.

use super::harness::*;
use std::process::Stdio;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_of_another_spec_schema_is_refused_and_exits_2() {
    let dir = temp_dir();
    let co = InProc::start(serve_config(&Shape::new(1, 4), dir.path())).await;
    // Play a coordinator of another build: it expects the next schema version.
    let theirs = shearfarm_proto::build_info::SPEC_SCHEMA + 1;
    co.coord
        .shared
        .expected_spec_schema
        .store(theirs, std::sync::atomic::Ordering::Relaxed);
    let out = within(
        Duration::from_secs(30),
        "the refused worker to exit",
        tokio::process::Command::new(WORKER_BIN)
            .args(["--coordinator", &co.url, "--threads", "1"])
            .env("RUST_LOG", "error")
            .stdin(Stdio::null())
            .kill_on_drop(true)
            .output(),
    )
    .await
    .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "worker {}",
            shearfarm_proto::build_info::SPEC_SCHEMA
        )) && err.contains(&format!("coordinator {theirs}")),
        "{err}"
    );
    assert_eq!(co.coord.counts().leased + co.coord.counts().done, 0);
    co.stop().await;
}

fn serve_cmd(dir: &std::path::Path, listen: &str) -> tokio::process::Command {
    let (_, text) = campaign(&Shape::new(1, 4), &dir.join("out"));
    let f = dir.join("campaign.toml");
    std::fs::write(&f, text).unwrap();
    let mut c = tokio::process::Command::new(COORDINATOR_BIN);
    c.args(["serve", "--listen", listen])
        .arg("--campaign")
        .arg(&f)
        .arg("--state")
        .arg(dir.join("state"))
        .env("RUST_LOG", "warn")
        .env_remove("SHEARFARM_TOKEN")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .kill_on_drop(true);
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_refuses_an_open_address_without_a_token_unless_insecure() {
    let dir = temp_dir();
    let port = free_port();
    let listen = format!("0.0.0.0:{port}");
    let out = within(
        Duration::from_secs(30),
        "serve to refuse",
        serve_cmd(dir.path(), &listen).output(),
    )
    .await
    .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("without a token") && err.contains("--insecure"),
        "{err}"
    );
    // With --insecure it serves (reachable on loopback).
    let mut child = serve_cmd(dir.path(), &listen)
        .arg("--insecure")
        .spawn()
        .unwrap();
    let url = format!("http://127.0.0.1:{port}");
    wait_until(Duration::from_secs(30), "the insecure coordinator", || {
        let url = url.clone();
        async move {
            match shearfarm_coordinator::client::connect(&url, None).await {
                Ok(mut c) => c
                    .get_progress(shearfarm_proto::pb::GetProgressRequest {})
                    .await
                    .is_ok(),
                Err(_) => false,
            }
        }
    })
    .await;
    sigterm(child.id().unwrap());
    let st = within(Duration::from_secs(20), "shutdown", child.wait())
        .await
        .unwrap();
    assert!(st.success(), "{st}");
}
