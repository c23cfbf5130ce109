//! The one-command local campaign: `shearfarm-coordinator run`.
//!
//! Starts a coordinator on `127.0.0.1:0` with sled state in `<out>/state`, spawns N
//! `shearfarm-worker` processes (found next to the current executable) that exit when the
//! campaign is finished, shows progress, and prints the summary table once the final summary
//! is written to `<out>/summary.json` and `<out>/summary.md`. A fresh random bearer token
//! protects the loopback port; the workers get it through their environment.
//!
//! Running the same command again on the same `--out` resumes the campaign from its state
//! (a finished campaign just prints its summary again).

use crate::campaign::{Campaign, TemplateOptions, template};
use crate::client;
use crate::outputs::{Summary, table_markdown};
use crate::{ServeConfig, serve};
use anyhow::Context;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

/// Regions of the default local campaign (small: a minute or two on a laptop).
pub const DEFAULT_REGIONS: u32 = 8;
/// Objects per region of the default local campaign.
pub const DEFAULT_OBJECTS_PER_REGION: u32 = 200;
/// Output directory of `run` without `--out` or a campaign file.
pub const DEFAULT_OUT: &str = "shearfarm-run";
/// Environment variable naming the worker binary (overrides the search next to this one).
pub const WORKER_BIN_ENV: &str = "SHEARFARM_WORKER_BIN";

/// Arguments of `shearfarm-coordinator run`.
#[derive(Clone, Debug, clap::Args)]
pub struct RunArgs {
    /// Campaign file to run (e.g. the file `shearfarm-coordinator campaign` prints, edited);
    /// the flags below that are given override it.
    #[arg(long, value_name = "FILE", conflicts_with = "preset")]
    pub campaign: Option<PathBuf>,
    /// Simulation preset: basic-0.02, basic-0.05, basic-0.1, doublesky-0.02, romanpsf-0.02 (one
    /// variant), paper-simple (the five rows of the paper's Table 3 and realsize-0.02 as variants), or roman-hlis
    /// (the realistic multi-band, multi-epoch simulation: seconds per object, docs/hlis.md)
    /// [default: basic-0.02].
    #[arg(long)]
    pub preset: Option<String>,
    /// Regions (HEALPix nside-512 pixels); 480 is the paper's full layout [default: 8, or the
    /// campaign file's].
    #[arg(long)]
    pub regions: Option<u32>,
    /// Objects per region [default: 200, or the campaign file's].
    #[arg(long)]
    pub objects_per_region: Option<u32>,
    /// Campaign seed [default: 1, or the campaign file's].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Worker processes.
    #[arg(long, default_value_t = 2)]
    pub workers: u32,
    /// Compute threads per worker [default: CPUs available / workers, at least 1].
    #[arg(long)]
    pub threads_per_worker: Option<usize>,
    /// Output directory (rows, summary, logs, state in <out>/state) [default: shearfarm-run,
    /// or the campaign file's output.dir].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The worker binary [default: $SHEARFARM_WORKER_BIN, else shearfarm-worker next to this
    /// executable].
    #[arg(long)]
    pub worker_bin: Option<PathBuf>,
    /// Lease time-to-live of the local campaign, seconds (a killed worker's job is re-leased
    /// after this long) [default: 10, or the campaign file's lease with --campaign].
    #[arg(long)]
    pub lease_ttl: Option<f64>,
    /// No progress display.
    #[arg(long)]
    pub quiet: bool,
}

impl RunArgs {
    /// The defaults of the command line, writing into `out`.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        RunArgs {
            campaign: None,
            preset: None,
            regions: None,
            objects_per_region: None,
            seed: None,
            workers: 2,
            threads_per_worker: None,
            out: Some(out.into()),
            worker_bin: None,
            lease_ttl: None,
            quiet: false,
        }
    }
}

/// What a local campaign produced.
#[derive(Clone, Debug)]
pub struct LocalOutcome {
    /// The final summary (also in `<out>/summary.json`).
    pub summary: Summary,
    /// Output directory.
    pub out_dir: PathBuf,
    /// Wall time of the run.
    pub elapsed: Duration,
}

/// `run`: runs a local campaign and prints its summary table.
///
/// # Errors
/// See [`run_local`].
pub async fn run(args: RunArgs) -> anyhow::Result<()> {
    let o = run_local(args).await?;
    println!("{}", table_markdown(&o.summary));
    println!(
        "finished in {:.1} s; outputs in {} (summary.json, summary.md, rows/)",
        o.elapsed.as_secs_f64(),
        o.out_dir.display()
    );
    Ok(())
}

/// Finds the worker binary: `explicit`, else `$SHEARFARM_WORKER_BIN`, else `shearfarm-worker`
/// next to the current executable (or one directory up, for binaries under `target/*/deps`).
///
/// # Errors
/// When none exists, with the command that builds it.
pub fn find_worker_binary(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    let name = format!("shearfarm-worker{}", std::env::consts::EXE_SUFFIX);
    if let Some(p) = explicit {
        anyhow::ensure!(
            p.is_file(),
            "the worker binary {} does not exist",
            p.display()
        );
        return Ok(p.to_owned());
    }
    if let Some(p) = std::env::var_os(WORKER_BIN_ENV).filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        anyhow::ensure!(
            p.is_file(),
            "${WORKER_BIN_ENV} names {}, which does not exist",
            p.display()
        );
        return Ok(p);
    }
    let exe = std::env::current_exe().context("locating the current executable")?;
    let dir = exe
        .parent()
        .context("the current executable has no directory")?;
    let mut candidates = vec![dir.join(&name)];
    if let Some(up) = dir.parent() {
        candidates.push(up.join(&name));
    }
    candidates
        .into_iter()
        .find(|p| p.is_file())
        .with_context(|| {
            format!(
                "cannot find the worker binary `{name}` next to {}: build it with \
             `cargo build --release -p shearfarm-worker` (or pass --worker-bin PATH)",
                exe.display()
            )
        })
}

/// The campaign of a local run: the campaign file of `--campaign`, else the `campaign`
/// template of `--preset`; `--regions`, `--objects-per-region`, `--seed`, `--out` and
/// `--lease-ttl` override it when given. Without a campaign file the lease is short (10 s).
///
/// # Errors
/// An unreadable or invalid campaign file (named, with the offending line), an unknown preset,
/// invalid numbers.
pub fn local_campaign(args: &RunArgs) -> anyhow::Result<(Campaign, String)> {
    let (mut c, origin) = match &args.campaign {
        Some(path) => {
            // Validated as written first, so that its errors point at its lines.
            let (c, _) = Campaign::load_valid(path)?;
            (c, format!("the campaign file {}", path.display()))
        }
        None => {
            let text = template(&TemplateOptions {
                preset: args.preset.clone().unwrap_or_else(|| "basic-0.02".into()),
                regions: args.regions.unwrap_or(DEFAULT_REGIONS),
                objects_per_region: args
                    .objects_per_region
                    .unwrap_or(DEFAULT_OBJECTS_PER_REGION),
                out: args
                    .out
                    .clone()
                    .unwrap_or_else(|| PathBuf::from(DEFAULT_OUT)),
            })?;
            let c = Campaign::from_toml(&text).context("parsing the campaign template")?;
            (c, "`shearfarm-coordinator campaign`".to_string())
        }
    };
    if let Some(n) = args.regions {
        anyhow::ensure!(
            c.regions.pixels.is_none(),
            "--regions: the campaign file lists its regions (regions.pixels); edit the file instead"
        );
        c.regions.count = n;
    }
    if let Some(n) = args.objects_per_region {
        c.objects_per_region = n;
        c.density_per_arcmin2 = None;
    }
    if let Some(s) = args.seed {
        c.seed = s;
    }
    if let Some(o) = &args.out {
        c.output.dir = o.clone();
    } else if args.campaign.is_none() {
        c.output.dir = PathBuf::from(DEFAULT_OUT);
    }
    if let Some(ttl) = args.lease_ttl.or(args.campaign.is_none().then_some(10.0)) {
        anyhow::ensure!(
            ttl.is_finite() && ttl >= 1.0,
            "--lease-ttl {ttl}: must be at least 1 s"
        );
        c.lease.ttl_s = ttl;
        c.lease.heartbeat_s = (ttl / 4.0).max(0.25);
        c.lease.restart_grace_s = ttl;
    }
    c.validate()
        .with_context(|| format!("the local campaign (from {origin} and the flags)"))?;
    let body = toml::to_string(&c).context("writing the campaign file")?;
    let text = format!(
        "# Campaign of `shearfarm-coordinator run` (from {origin}; see `shearfarm-coordinator campaign` for a commented file).\n{body}"
    );
    Ok((c, text))
}

fn random_token() -> String {
    use std::io::Read;
    let mut b = [0u8; 24];
    let ok = std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .is_ok();
    if !ok {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let x = t ^ ((std::process::id() as u128) << 64);
        b[..16].copy_from_slice(&x.to_le_bytes());
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Runs a local campaign to completion (or resumes one from `<out>/state`).
///
/// # Errors
/// Missing worker binary, invalid campaign, unusable state, every worker exiting before the
/// campaign finished, or Ctrl-C (the state is kept: run again to resume).
pub async fn run_local(args: RunArgs) -> anyhow::Result<LocalOutcome> {
    let started = Instant::now();
    anyhow::ensure!(args.workers >= 1, "--workers must be at least 1");
    let worker_bin = find_worker_binary(args.worker_bin.as_deref())?;
    let (campaign, text) = local_campaign(&args)?;
    let out = campaign.output.dir.clone();
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    std::fs::write(out.join("campaign.toml"), &text).context("writing campaign.toml")?;

    let regions = campaign
        .regions
        .pixels
        .as_ref()
        .map_or(campaign.regions.count as usize, Vec::len);
    let shape = format!(
        "`{}`: {} variants, {regions} regions x {} realisations x {} objects",
        campaign.name,
        campaign.variants.len().max(1),
        campaign.realisations,
        campaign.objects_per_region
    );
    let token = random_token();
    let mut cfg = ServeConfig::new(campaign, text, out.join("state"));
    cfg.out_dir = Some(out.clone());
    cfg.token = Some(token.clone());
    cfg.exit_when_finished = true;
    cfg.linger = Duration::from_secs(2);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .context("binding 127.0.0.1:0")?;
    let addr = format!("http://{}", listener.local_addr()?);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let mut stop_tx = Some(stop_tx);
    let mut server = tokio::spawn(serve(cfg, listener, async move {
        let _ = stop_rx.await;
    }));

    let threads = args
        .threads_per_worker
        .unwrap_or_else(|| {
            let cpus = std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1);
            (cpus / args.workers as usize).max(1)
        })
        .max(1);
    if !args.quiet {
        eprintln!(
            "local campaign {shape}, {} workers x {} threads, coordinator {addr}, outputs in {}",
            args.workers,
            threads,
            out.display()
        );
    }
    let (exit_tx, mut exit_rx) = tokio::sync::mpsc::unbounded_channel::<(u32, String)>();
    // 0: run; 1: Ctrl-C (workers drain by themselves, killed after 8 s); 2: kill now.
    let (kill_tx, kill_rx) = tokio::sync::watch::channel(0u8);
    for i in 0..args.workers {
        let log = std::fs::File::create(logs.join(format!("worker-{i}.log")))
            .context("creating a worker log")?;
        let mut child = tokio::process::Command::new(&worker_bin)
            .arg("--coordinator")
            .arg(&addr)
            .arg("--threads")
            .arg(threads.to_string())
            .arg("--exit-when-idle")
            .arg("--drain-grace")
            .arg("5")
            .arg("--give-up-after")
            .arg("30")
            .env("SHEARFARM_TOKEN", &token)
            .env_remove("SHEARFARM_TOKEN_FILE")
            .stdin(Stdio::null())
            .stdout(Stdio::from(log.try_clone()?))
            .stderr(Stdio::from(log))
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("starting {}", worker_bin.display()))?;
        let tx = exit_tx.clone();
        let mut kill = kill_rx.clone();
        tokio::spawn(async move {
            let status = tokio::select! {
                s = child.wait() => s,
                level = async { kill.wait_for(|k| *k > 0).await.map(|r| *r).unwrap_or(2) } => {
                    // Ctrl-C: the worker drains by itself (same process group); else stop it.
                    let wait = if level == 1 { Duration::from_secs(8) } else { Duration::ZERO };
                    match tokio::time::timeout(wait, child.wait()).await {
                        Ok(s) => s,
                        Err(_) => {
                            let _ = child.start_kill();
                            child.wait().await
                        }
                    }
                }
            };
            let status = status
                .map(|s| s.to_string())
                .unwrap_or_else(|e| e.to_string());
            let _ = tx.send((i, status));
        });
    }
    drop(exit_tx);

    // Follow the progress while watching for dead workers and Ctrl-C.
    let progress = async {
        let mut c = client::connect(&addr, Some(&token)).await?;
        if args.quiet {
            std::future::pending::<()>().await;
        }
        client::watch(&mut c, Duration::from_millis(500), true)
            .await
            .map(|_| ())
    };
    tokio::pin!(progress);
    let mut progress_done = false;
    let mut alive = args.workers;
    let outcome = loop {
        tokio::select! {
            r = &mut server => break r.context("the coordinator task failed")??,
            r = &mut progress, if !progress_done => {
                progress_done = true;
                if let Err(e) = r {
                    tracing::warn!(cause = %e, "progress display stopped");
                }
            }
            Some((i, status)) = exit_rx.recv() => {
                alive -= 1;
                tracing::info!(worker = i, %status, "worker exited");
                if alive == 0 {
                    // Give the coordinator a moment: the last worker may exit just after the end.
                    match tokio::time::timeout(Duration::from_secs(10), &mut server).await {
                        Ok(r) => break r.context("the coordinator task failed")??,
                        Err(_) => {
                            if let Some(t) = stop_tx.take() {
                                let _ = t.send(());
                            }
                            anyhow::bail!(
                                "every worker exited before the campaign finished (last: worker {i}, {status}); see {}",
                                logs.display()
                            );
                        }
                    }
                }
            }
            _ = tokio::signal::ctrl_c() => {
                let _ = kill_tx.send(1);
                if let Some(t) = stop_tx.take() {
                    let _ = t.send(());
                }
                let _ = tokio::time::timeout(Duration::from_secs(10), &mut server).await;
                anyhow::bail!("interrupted; the state is kept in {}: run the same command again to resume", out.join("state").display());
            }
        }
    };
    // Workers exit by themselves once they hear the campaign is finished; wait briefly.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while alive > 0 {
        match tokio::time::timeout_at(deadline, exit_rx.recv()).await {
            Ok(Some(_)) => alive -= 1,
            _ => break,
        }
    }
    if alive > 0 {
        tracing::debug!(alive, "stopping the remaining workers");
        let _ = kill_tx.send(2);
        while tokio::time::timeout(Duration::from_secs(2), exit_rx.recv())
            .await
            .is_ok_and(|r| r.is_some())
        {}
    }
    let summary = outcome
        .summary
        .context("the coordinator stopped without a final summary")?;
    Ok(LocalOutcome {
        summary,
        out_dir: out,
        elapsed: started.elapsed(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_local_campaign_follows_the_flags() {
        let mut a = RunArgs::new("/tmp/x");
        a.regions = Some(3);
        a.objects_per_region = Some(7);
        a.seed = Some(9);
        let (c, text) = local_campaign(&a).unwrap();
        assert_eq!((c.regions.count, c.objects_per_region, c.seed), (3, 7, 9));
        assert_eq!(c.output.dir, PathBuf::from("/tmp/x"));
        assert_eq!(c.lease.ttl_s, 10.0);
        assert_eq!(Campaign::from_toml(&text).unwrap(), c);
        a.preset = Some("nope".into());
        assert!(local_campaign(&a).is_err());
    }

    /// `--campaign FILE` takes the file; the flags given override it, the others leave it.
    #[test]
    fn a_campaign_file_is_taken_and_flags_override_it() {
        let d = tempfile::tempdir().unwrap();
        let file = d.path().join("c.toml");
        let text = template(&TemplateOptions {
            preset: "paper-simple".into(),
            regions: 5,
            objects_per_region: 11,
            out: d.path().join("from-file"),
        })
        .unwrap()
        .replace("seed = 1", "seed = 42");
        std::fs::write(&file, &text).unwrap();
        let mut a = RunArgs::new("/unused");
        a.out = None;
        a.campaign = Some(file.clone());
        let (c, _) = local_campaign(&a).unwrap();
        let (want, _) = Campaign::load(&file).unwrap();
        assert_eq!(c.seed, 42, "the file's seed");
        assert_eq!((c.regions.count, c.objects_per_region), (5, 11));
        assert_eq!(c.variants, want.variants);
        assert_eq!(c.output.dir, d.path().join("from-file"));
        assert_eq!(c.lease, want.lease, "the file's lease without --lease-ttl");
        a.regions = Some(2);
        a.seed = Some(7);
        a.out = Some(d.path().join("flag"));
        a.lease_ttl = Some(5.0);
        let (c, _) = local_campaign(&a).unwrap();
        assert_eq!((c.regions.count, c.objects_per_region, c.seed), (2, 11, 7));
        assert_eq!(
            (c.output.dir.clone(), c.lease.ttl_s),
            (d.path().join("flag"), 5.0)
        );
        // A bad file is named with its line.
        std::fs::write(&file, text.replace("seed = 42", "seed = \"x\"")).unwrap();
        let e = format!("{:#}", local_campaign(&a).unwrap_err());
        assert!(e.contains("c.toml:") && e.contains("seed"), "{e}");
    }

    /// `run --help` names every preset `run --preset` accepts, and each one builds a campaign.
    #[test]
    fn help_lists_every_preset() {
        use clap::Args;
        let help = RunArgs::augment_args(clap::Command::new("run"))
            .render_long_help()
            .to_string();
        let campaign_presets = crate::campaign::CAMPAIGN_PRESETS.iter().map(|p| p.0);
        for name in shearfarm::sim::PRESETS
            .iter()
            .copied()
            .chain(campaign_presets)
        {
            assert!(help.contains(name), "`run --help` does not mention {name}");
            let mut a = RunArgs::new("/tmp/x");
            a.preset = Some(name.into());
            assert!(local_campaign(&a).is_ok(), "{name}");
        }
    }

    #[test]
    fn a_missing_worker_binary_says_how_to_build_it() {
        let e = find_worker_binary(Some(Path::new("/nonexistent/shearfarm-worker"))).unwrap_err();
        assert!(e.to_string().contains("does not exist"));
        // The search next to the test executable fails with the build command.
        if std::env::var_os(WORKER_BIN_ENV).is_none() {
            let exe = std::env::current_exe().unwrap();
            let next = exe.parent().unwrap().join("shearfarm-worker");
            let up = exe
                .parent()
                .unwrap()
                .parent()
                .unwrap()
                .join("shearfarm-worker");
            if !next.exists() && !up.exists() {
                let e = find_worker_binary(None).unwrap_err().to_string();
                assert!(
                    e.contains("cargo build --release -p shearfarm-worker"),
                    "{e}"
                );
            }
        }
    }
}
