//! Chaos (issue 17): a campaign runs while a seeded schedule SIGKILLs worker processes,
//! SIGSTOPs and later SIGCONTs them, SIGKILLs and restarts the coordinator process (at random
//! moments, so sometimes during a commit) and flips a byte in a committed row file. At the end
//! every job is done exactly once, every row is present once, and `summary.json` equals an
//! undisturbed run's byte for byte.
//!
//! The short case runs in the default suite (a few seconds of faults). The long one:
//!
//! ```sh
//! cargo test --release -p shearfarm-tests --test e2e chaos_long -- --ignored --nocapture
//! ```
//!
//! (`CHAOS_SEED=N` picks another schedule; the seed is printed with the fault counts.)

use super::harness::*;
use shearfarm_coordinator::rowfile;
use shearfarm_proto::pb;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Stdio;
use std::time::Duration;
use tokio::process::{Child, Command};

/// splitmix64: a tiny seeded generator for the fault schedule.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn ms(&mut self, lo: u64, hi: u64) -> Duration {
        Duration::from_millis(lo + self.below(hi - lo))
    }
}

fn signal(pid: u32, sig: &str) {
    let _ = std::process::Command::new("kill")
        .arg(sig)
        .arg(pid.to_string())
        .status();
}

fn coordinator(campaign: &Path, state: &Path, listen: &str, log: &Path) -> Child {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap();
    Command::new(COORDINATOR_BIN)
        .args(["serve", "--listen", listen, "--exit-when-finished"])
        .arg("--campaign")
        .arg(campaign)
        .arg("--state")
        .arg(state)
        .env("RUST_LOG", "warn")
        .env_remove("SHEARFARM_TOKEN")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .kill_on_drop(true)
        .spawn()
        .expect("spawn the coordinator binary")
}

fn worker(url: &str, delay_ms: u64) -> Child {
    Command::new(WORKER_BIN)
        .args(["--coordinator", url, "--threads", "1", "--batch-rows", "3"])
        .args(["--exit-when-idle", "--give-up-after", "120"])
        .args(["--fault-delay-ms", &delay_ms.to_string()])
        .env("RUST_LOG", "error")
        .env_remove("SHEARFARM_TOKEN")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .expect("spawn the worker binary")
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

/// The undisturbed reference run's `summary.json` bytes.
async fn reference(shape: &Shape, dir: &Path) -> Vec<u8> {
    let co = InProc::start(serve_config(shape, dir)).await;
    let ws: Vec<_> = (0..2)
        .map(|_| spawn_worker(worker_config(&co.url, 1)))
        .collect();
    co.wait_finished(Duration::from_secs(120)).await;
    for w in ws {
        within(Duration::from_secs(30), "reference worker exit", w)
            .await
            .unwrap()
            .expect("worker");
    }
    co.stop().await;
    std::fs::read(summary_json(&dir.join("out"))).unwrap()
}

struct Plan {
    seed: u64,
    workers: usize,
    faults: usize,
    delay_ms: u64,
}

/// Runs the campaign under the seeded fault schedule; returns the fault counts.
async fn chaos(shape: &Shape, dir: &Path, plan: &Plan) -> BTreeMap<&'static str, u32> {
    std::fs::create_dir_all(dir).unwrap();
    let out = dir.join("out");
    let (_, text) = campaign(shape, &out);
    let campaign_file = dir.join("campaign.toml");
    std::fs::write(&campaign_file, text).unwrap();
    let state = dir.join("state");
    let log = dir.join("coordinator.log");
    let listen = format!("127.0.0.1:{}", free_port());
    let url = format!("http://{listen}");
    let total = (shape.regions * shape.realisations as u32) as u64;
    let mut rng = Rng(plan.seed);
    let mut counts: BTreeMap<&'static str, u32> = BTreeMap::new();

    let mut coord = coordinator(&campaign_file, &state, &listen, &log);
    wait_until(Duration::from_secs(30), "the coordinator", || async {
        progress(&url).await.is_some()
    })
    .await;
    let mut workers: Vec<Child> = (0..plan.workers)
        .map(|_| worker(&url, plan.delay_ms))
        .collect();
    let mut stopped: Vec<(usize, tokio::time::Instant)> = Vec::new();
    let mut faults = 0;
    while faults < plan.faults {
        tokio::time::sleep(rng.ms(150, 600)).await;
        // Resume stopped workers whose pause is over.
        let now = tokio::time::Instant::now();
        stopped.retain(|(i, until)| {
            if *until <= now {
                if let Some(pid) = workers[*i].id() {
                    signal(pid, "-CONT");
                }
                false
            } else {
                true
            }
        });
        let Some(p) = progress(&url).await else {
            continue;
        };
        if p.finished || p.jobs_pending + p.jobs_leased < 3 {
            break; // too close to the end for a fault that must not race the summary
        }
        if faults == plan.faults / 2 && !counts.contains_key(ROWS_UNWRITABLE) {
            // Once, halfway, outside the seeded draws (the other faults' sequence is the one
            // a run without it has): the rows directory becomes unwritable (replaced by a
            // plain file: every row-file write fails, as on a full disk) until the
            // coordinator reports the storage fault. It stops leasing and refuses uploads
            // until its storage probe succeeds after the directory is back.
            let rows = out.join("rows");
            let aside = dir.join("rows.aside");
            if std::fs::rename(&rows, &aside).is_ok() {
                std::fs::write(&rows, b"not a directory").unwrap();
                // Until the coordinator has hit it (the next upload) and says so in `status`.
                wait_until(
                    Duration::from_secs(30),
                    "the storage fault in status",
                    || async {
                        progress(&url)
                            .await
                            .is_some_and(|p| p.storage_fault.contains("row files"))
                    },
                )
                .await;
                std::fs::remove_file(&rows).unwrap();
                std::fs::rename(&aside, &rows).unwrap();
                *counts.entry(ROWS_UNWRITABLE).or_default() += 1;
            }
        }
        if faults == plan.faults / 3 && !counts.contains_key(MISMATCHED_BUILD) {
            // Once, outside the seeded draws: a worker of another build (it announces another
            // job-spec schema) joins. The coordinator must refuse it at Register (exit 2)
            // before it leases anything, so it can neither fail jobs nor upload rows.
            let w = Command::new(WORKER_BIN)
                .args(["--coordinator", &url, "--threads", "1"])
                .args([
                    "--fault-spec-schema",
                    &(shearfarm_proto::build_info::SPEC_SCHEMA + 1).to_string(),
                ])
                .env("RUST_LOG", "error")
                .env_remove("SHEARFARM_TOKEN")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .kill_on_drop(true)
                .status();
            // The coordinator may be down (a restart fault): the worker retries Register
            // until it answers, so this waits for the refusal, not for a lucky moment.
            let status = within(Duration::from_secs(60), "the mismatched worker to exit", w)
                .await
                .unwrap();
            assert_eq!(
                status.code(),
                Some(2),
                "a worker of another build must exit 2"
            );
            *counts.entry(MISMATCHED_BUILD).or_default() += 1;
        }
        match rng.below(10) {
            0..=3 => {
                let i = rng.below(workers.len() as u64) as usize;
                if stopped.iter().any(|(j, _)| *j == i) {
                    continue;
                }
                let _ = workers[i].start_kill();
                let _ = workers[i].wait().await;
                workers[i] = worker(&url, plan.delay_ms);
                *counts.entry("worker SIGKILL").or_default() += 1;
            }
            4..=5 => {
                let i = rng.below(workers.len() as u64) as usize;
                if stopped.iter().any(|(j, _)| *j == i) {
                    continue;
                }
                if let Some(pid) = workers[i].id() {
                    signal(pid, "-STOP");
                    // Sometimes longer than the lease TTL: the job is re-leased meanwhile.
                    stopped.push((i, now + rng.ms(300, 3500)));
                    *counts.entry("worker SIGSTOP/SIGCONT").or_default() += 1;
                }
            }
            6..=8 => {
                let _ = coord.start_kill();
                let _ = coord.wait().await;
                tokio::time::sleep(rng.ms(50, 600)).await;
                coord = coordinator(&campaign_file, &state, &listen, &log);
                *counts.entry("coordinator SIGKILL + restart").or_default() += 1;
            }
            _ => {
                let files = rowfile::list(&out.join("rows")).unwrap_or_default();
                if files.is_empty() {
                    continue;
                }
                let f = &files[rng.below(files.len() as u64) as usize];
                let mut b = std::fs::read(f).unwrap();
                let at = rowfile::HEADER_BYTES
                    + rng.below((b.len() - rowfile::HEADER_BYTES) as u64) as usize;
                b[at] ^= 1 << rng.below(8);
                std::fs::write(f, b).unwrap();
                *counts
                    .entry("byte flipped in a committed row file")
                    .or_default() += 1;
            }
        }
        faults += 1;
    }
    for (i, _) in stopped.drain(..) {
        if let Some(pid) = workers[i].id() {
            signal(pid, "-CONT");
        }
    }
    // Let it finish undisturbed; the coordinator exits by itself once the summary is written.
    let status = within(
        Duration::from_secs(240),
        "the campaign to finish",
        coord.wait(),
    )
    .await
    .unwrap();
    assert!(
        status.success(),
        "coordinator exit {status}; log in {}",
        log.display()
    );
    // Workers that heard "finished" have exited; the others are stopped here.
    for mut w in workers {
        let _ = w.start_kill();
        let _ = w.wait().await;
    }
    // Every job done exactly once (reopen the state offline).
    let rc = shearfarm_coordinator::Campaign::load(&campaign_file)
        .unwrap()
        .0
        .resolve()
        .unwrap();
    let rows = read_rows(&out);
    assert_rows_exactly_once(
        &rows,
        &rc.regions,
        shape.realisations,
        shape.objects,
        rc.variants.len() as u16,
    );
    assert_eq!(
        rowfile::list(&out.join("rows")).unwrap().len() as u64,
        total
    );
    counts
}

/// The name of the mismatched-build worker fault in the counts.
const MISMATCHED_BUILD: &str = "worker of a mismatched build (refused at Register)";

/// The name of the rows-directory fault in the counts.
const ROWS_UNWRITABLE: &str = "rows directory unwritable (storage fault)";

fn seed() -> u64 {
    std::env::var("CHAOS_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(17)
}

async fn run(shape: Shape, plan: Plan) {
    let dir = temp_dir();
    let reference = reference(&shape, &dir.path().join("ref")).await;
    let counts = chaos(&shape, &dir.path().join("chaos"), &plan).await;
    let got = std::fs::read(summary_json(&dir.path().join("chaos/out"))).unwrap();
    println!("chaos seed {}: faults survived {counts:?}", plan.seed);
    assert!(
        got == reference,
        "summary.json differs from the undisturbed run:\n{}\nvs\n{}",
        String::from_utf8_lossy(&got),
        String::from_utf8_lossy(&reference)
    );
    assert!(counts.values().sum::<u32>() > 0, "no fault was injected");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn chaos_short_seeded() {
    let shape = Shape::new(3, 16);
    run(
        shape,
        Plan {
            seed: seed(),
            workers: 3,
            faults: 10,
            delay_ms: 50,
        },
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "minutes: cargo test --release -p shearfarm-tests --test e2e chaos_long -- --ignored --nocapture"]
async fn chaos_long() {
    let shape = Shape::new(12, 40);
    run(
        shape,
        Plan {
            seed: seed(),
            workers: 4,
            faults: 80,
            delay_ms: 40,
        },
    )
    .await;
}
