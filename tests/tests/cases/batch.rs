//! Batch-native mode (issue 19): the same small campaign run by a coordinator with workers and
//! as independent `run-job` processes (one per job, as a Slurm array would) followed by
//! `finalize`, giving byte-identical `summary.json`, `summary.md` and `campaign.json`; a
//! `run-job` SIGKILLed mid-write leaves no visible row file and rerunning it completes the
//! campaign; a corrupt or foreign file is named by `finalize` and not folded.

use super::harness::*;
use shearfarm::ShapeRow;
use shearfarm_coordinator::rowfile;
use shearfarm_proto::JobKey;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn run(bin: &str, args: &[&str]) -> Output {
    Command::new(bin)
        .args(args)
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env("RUST_LOG", "warn")
        .output()
        .unwrap_or_else(|e| panic!("running {bin}: {e}"))
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn run_job(campaign: &Path, out: &Path, index: usize) -> Output {
    run(
        WORKER_BIN,
        &[
            "run-job",
            "--campaign",
            campaign.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--index",
            &index.to_string(),
            "--threads",
            "2",
        ],
    )
}

fn finalize(campaign: &Path, out: &Path) -> Output {
    run(
        COORDINATOR_BIN,
        &[
            "finalize",
            "--campaign",
            campaign.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    )
}

/// A job's rows in (object, variant) order, as canonical encodings.
fn sorted_encodings(path: &Path) -> Vec<Vec<u8>> {
    let (_, mut rows) = rowfile::read_all(path).unwrap();
    rows.sort_by_key(|r: &ShapeRow| (r.object, r.variant));
    rows.iter()
        .map(|r| {
            let mut b = [0u8; shearfarm_proto::digest::ROW_BYTES];
            shearfarm_proto::digest::encode_row(r, &mut b);
            b.to_vec()
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batch_mode_gives_the_coordinator_summary_bit_for_bit() {
    let dir = temp_dir();
    let shape = Shape::new(3, 8);
    // Coordinator mode: two in-process workers.
    let cfg = serve_config(&shape, dir.path());
    let campaign_file = dir.path().join("campaign.toml");
    std::fs::write(&campaign_file, &cfg.campaign_toml).unwrap();
    let co = InProc::start(cfg).await;
    let rc = co.coord.shared.campaign.clone();
    let w1 = spawn_worker(worker_config(&co.url, 1));
    let w2 = spawn_worker(worker_config(&co.url, 1));
    co.wait_finished(Duration::from_secs(90)).await;
    for w in [w1, w2] {
        within(Duration::from_secs(20), "worker exit", w)
            .await
            .unwrap()
            .expect("worker");
    }
    co.stop().await;
    let coord_out = dir.path().join("out");

    // Batch mode: one run-job process per job, then finalize; no service anywhere.
    let batch_out = dir.path().join("batch");
    let keys = rc.job_keys();
    let plan = run(
        COORDINATOR_BIN,
        &[
            "plan",
            "--campaign",
            campaign_file.to_str().unwrap(),
            "--out",
            batch_out.to_str().unwrap(),
        ],
    );
    assert!(plan.status.success(), "{}", text(&plan));
    let plan_text = String::from_utf8_lossy(&plan.stdout);
    assert!(
        plan_text.contains(&format!("--array=0-{}", keys.len() - 1)),
        "{plan_text}"
    );
    assert!(plan_text.contains(&format!("# {} jobs", keys.len())));
    let jobs = tokio::task::spawn_blocking({
        let (campaign_file, batch_out) = (campaign_file.clone(), batch_out.clone());
        let n = keys.len();
        move || {
            (0..n)
                .map(|i| run_job(&campaign_file, &batch_out, i))
                .collect::<Vec<_>>()
        }
    })
    .await
    .unwrap();
    for o in &jobs {
        assert!(o.status.success(), "{}", text(o));
    }
    let fin = finalize(&campaign_file, &batch_out);
    assert!(fin.status.success(), "{}", text(&fin));

    for f in ["summary.json", "summary.md", "campaign.json"] {
        let a = std::fs::read(coord_out.join(f)).unwrap();
        let b = std::fs::read(batch_out.join(f)).unwrap();
        assert!(
            a == b,
            "{f} differs:\ncoordinator:\n{}\nbatch:\n{}",
            String::from_utf8_lossy(&a),
            String::from_utf8_lossy(&b)
        );
    }
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(batch_out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["is_final"], true);
    assert!(s["variants"][0]["m1"].as_f64().unwrap().is_finite());
    assert!(s["variants"][0]["m1_err"].as_f64().unwrap() > 0.0);
    // The same rows in both modes (coordinator files are in upload order, batch files in
    // row-index order; the headers differ in attempt and epoch).
    for k in &keys {
        let a = sorted_encodings(&rowfile::path_for(&coord_out.join("rows"), *k));
        let b_path = rowfile::path_for(&batch_out.join("rows"), *k);
        assert_eq!(a, sorted_encodings(&b_path), "rows of job {k}");
        let h = rowfile::read_header(&b_path).unwrap();
        assert_eq!((h.attempt, h.epoch, h.version), (0, 0, 2));
        assert_eq!(h.build.as_str(), shearfarm_proto::build_info::BUILD);
    }
    // Rerunning a job leaves the identical file (kept: it verifies; --force recomputes).
    let first = rowfile::path_for(&batch_out.join("rows"), keys[1]);
    let before = std::fs::read(&first).unwrap();
    let again = run(
        WORKER_BIN,
        &[
            "run-job",
            "--campaign",
            campaign_file.to_str().unwrap(),
            "--out",
            batch_out.to_str().unwrap(),
            "--key",
            &format!("{}:{}", keys[1].region, keys[1].realisation),
            "--force",
        ],
    );
    assert!(again.status.success(), "{}", text(&again));
    assert_eq!(std::fs::read(&first).unwrap(), before);

    // status --out reads the campaign copy `plan --out` left there.
    let st = run(
        COORDINATOR_BIN,
        &["status", "--out", batch_out.to_str().unwrap()],
    );
    assert!(st.status.success(), "{}", text(&st));
    let st = String::from_utf8_lossy(&st.stdout);
    assert!(
        st.contains(&format!(
            "{n} jobs: {n} done, 0 missing, 0 corrupt",
            n = keys.len()
        )),
        "{st}"
    );
    assert!(st.contains("m1 = "), "{st}");
}

#[test]
fn killed_task_leaves_nothing_visible_and_a_rerun_completes_the_campaign() {
    let dir = temp_dir();
    let shape = Shape::new(1, 10);
    let out = dir.path().join("batch");
    let (_, toml) = campaign(&shape, &out);
    let campaign_file = dir.path().join("campaign.toml");
    std::fs::write(&campaign_file, toml).unwrap();
    let rows_dir = out.join("rows");
    let c = shearfarm_coordinator::Campaign::load(&campaign_file)
        .unwrap()
        .0;
    let keys = c.resolve().unwrap().job_keys();
    for i in 1..keys.len() {
        let o = run_job(&campaign_file, &out, i);
        assert!(o.status.success(), "{}", text(&o));
    }
    // Job 0, slowed down, killed while its rows are being written.
    let mut victim = Command::new(WORKER_BIN)
        .args([
            "run-job",
            "--campaign",
            campaign_file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "1",
            "--fault-delay-ms",
            "300",
        ])
        .env("SLURM_ARRAY_TASK_ID", "0")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while rowfile::list_temporaries(&rows_dir).is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the task never started writing"
        );
        assert!(
            victim.try_wait().unwrap().is_none(),
            "the slowed task ended early"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(400));
    victim.kill().unwrap(); // SIGKILL
    victim.wait().unwrap();
    let key0: JobKey = keys[0];
    assert!(!rowfile::path_for(&rows_dir, key0).exists());
    assert_eq!(rowfile::list(&rows_dir).unwrap().len(), keys.len() - 1);
    assert_eq!(rowfile::list_temporaries(&rows_dir).len(), 1);

    // finalize: not final, names the missing job and the command that recomputes it.
    let fin = finalize(&campaign_file, &out);
    assert_eq!(fin.status.code(), Some(3), "{}", text(&fin));
    let err = String::from_utf8_lossy(&fin.stderr);
    let p0 = rowfile::path_for(&rows_dir, key0);
    assert!(err.contains(&format!("{}: missing", p0.display())), "{err}");
    assert!(
        err.contains(&format!("--key {}:{}", key0.region, key0.realisation)),
        "{err}"
    );
    assert!(err.contains("sbatch --array=0 "), "{err}");
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["is_final"], false);
    assert_eq!(s["variants"][0]["jobs_done"], keys.len() as u64 - 1);

    // The rerun removes the temporary and commits; finalize is then final.
    let o = run_job(&campaign_file, &out, 0);
    assert!(o.status.success(), "{}", text(&o));
    assert!(rowfile::list_temporaries(&rows_dir).is_empty());
    let fin = finalize(&campaign_file, &out);
    assert!(fin.status.success(), "{}", text(&fin));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["is_final"], true);

    // A corrupt file and a foreign one (another campaign's seed): named with the reason, not
    // folded, summary not final.
    let p1 = rowfile::path_for(&rows_dir, keys[1]);
    let mut b = std::fs::read(&p1).unwrap();
    let n = b.len();
    b[n - 5] ^= 0x40;
    std::fs::write(&p1, b).unwrap();
    let mut other = c.clone();
    other.seed += 1;
    let other_file = dir.path().join("other.toml");
    std::fs::write(&other_file, toml::to_string(&other).unwrap()).unwrap();
    let other_out = dir.path().join("other");
    let o = run_job(&other_file, &other_out, 2);
    assert!(o.status.success(), "{}", text(&o));
    let p2 = rowfile::path_for(&rows_dir, keys[2]);
    std::fs::copy(rowfile::path_for(&other_out.join("rows"), keys[2]), &p2).unwrap();
    let fin = finalize(&campaign_file, &out);
    assert_eq!(fin.status.code(), Some(3), "{}", text(&fin));
    let err = String::from_utf8_lossy(&fin.stderr);
    assert!(
        err.contains(&format!("{}: corrupt: digest", p1.display())),
        "{err}"
    );
    assert!(
        err.contains(&format!("{}: foreign: campaign seed", p2.display())),
        "{err}"
    );
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["is_final"], false);
    assert_eq!(s["variants"][0]["jobs_done"], keys.len() as u64 - 2);
    // One realisation of the region is unusable, so no object survives the all-four rule.
    assert_eq!(s["variants"][0]["n_objects"], 0);
}

/// Start in batch mode, finish in coordinator mode: `serve --adopt` counts the committed files
/// as done (they are neither recomputed nor rewritten), workers do the rest, and `finalize` over
/// the same directory then writes the coordinator's summary byte for byte.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_coordinator_adopts_an_array_campaign_and_finishes_it() {
    let dir = temp_dir();
    let shape = Shape::new(2, 6);
    let mut cfg = serve_config(&shape, dir.path());
    let campaign_file = dir.path().join("campaign.toml");
    std::fs::write(&campaign_file, &cfg.campaign_toml).unwrap();
    let out = dir.path().join("array-out");
    let rows_dir = out.join("rows");
    let keys = cfg.campaign.resolve().unwrap().job_keys();
    let batch_jobs: Vec<usize> = (0..keys.len()).step_by(2).collect();
    let before: Vec<Vec<u8>> = tokio::task::spawn_blocking({
        let (campaign_file, out, rows_dir) = (campaign_file.clone(), out.clone(), rows_dir.clone());
        let (keys, batch_jobs) = (keys.clone(), batch_jobs.clone());
        move || {
            batch_jobs
                .iter()
                .map(|&i| {
                    let o = run_job(&campaign_file, &out, i);
                    assert!(o.status.success(), "{}", text(&o));
                    std::fs::read(rowfile::path_for(&rows_dir, keys[i])).unwrap()
                })
                .collect()
        }
    })
    .await
    .unwrap();

    cfg.out_dir = Some(out.clone());
    cfg.adopt = true;
    let co = InProc::start(cfg).await;
    assert_eq!(co.coord.counts().done, batch_jobs.len() as u64);
    let w = spawn_worker(worker_config(&co.url, 2));
    co.wait_finished(Duration::from_secs(90)).await;
    let stats = within(Duration::from_secs(20), "worker exit", w)
        .await
        .unwrap()
        .expect("worker");
    assert_eq!(
        stats.jobs_committed,
        (keys.len() - batch_jobs.len()) as u64,
        "{stats:?}"
    );
    co.stop().await;
    for (&i, b) in batch_jobs.iter().zip(&before) {
        assert_eq!(
            &std::fs::read(rowfile::path_for(&rows_dir, keys[i])).unwrap(),
            b,
            "adopted file of job {} was rewritten",
            keys[i]
        );
    }
    let coord_summary = std::fs::read(out.join("summary.json")).unwrap();
    let fin = finalize(&campaign_file, &out);
    assert!(fin.status.success(), "{}", text(&fin));
    assert_eq!(
        std::fs::read(out.join("summary.json")).unwrap(),
        coord_summary
    );
    let s: serde_json::Value = serde_json::from_slice(&coord_summary).unwrap();
    assert_eq!(s["is_final"], true);
    assert_eq!(s["variants"][0]["jobs_done"], keys.len() as u64);
}
