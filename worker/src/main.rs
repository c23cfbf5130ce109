//! `shearfarm-worker`: command-line arguments and logging; everything else is in the library.

use anyhow::Context;
use clap::{Parser, Subcommand};
use shearfarm_worker::compute::FaultInjection;
use shearfarm_worker::conn::TlsSettings;
use shearfarm_worker::{WorkerConfig, signals};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

const EXIT_CODES: &str = "\
Exit codes:
  0    done: campaign finished (--exit-when-idle), --max-jobs reached, drained after
       SIGTERM/SIGINT (current job finished or given back), or --deadline / Slurm end time
       too close for another job
  1    runtime failure: address file never appeared, unexpected coordinator error
       (retrying later may help)
  2    configuration error: invalid flags or files, token refused (UNAUTHENTICATED),
       protocol version mismatch (retrying will not help)
  3    coordinator unreachable longer than --give-up-after (e.g. requeued and pending:
       the Slurm worker script waits for it again while its job is queued)
  130  a second SIGTERM/SIGINT during the drain: exited at once (the lease expires)";

/// The stateless shearfarm worker: leases jobs from a coordinator, measures their objects in
/// parallel and streams the shape rows back.
///
/// SIGTERM or SIGINT: stop leasing, finish the current job within --drain-grace or give it back,
/// exit 0. A second signal exits at once.
#[derive(Parser, Debug)]
#[command(
    name = "shearfarm-worker",
    version,
    after_help = EXIT_CODES,
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
struct Args {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    /// Coordinator URL, e.g. http://127.0.0.1:50051 (https:// needs --tls-ca).
    #[arg(
        long,
        env = "SHEARFARM_COORDINATOR",
        required_unless_present = "coordinator_file",
        conflicts_with = "coordinator_file"
    )]
    coordinator: Option<String>,
    /// Read the coordinator URL from this address file (written by `shearfarm-coordinator
    /// serve --address-file`); waits for it to appear (up to --give-up-after) and re-reads it
    /// whenever the coordinator is unreachable.
    #[arg(long, value_name = "PATH", env = "SHEARFARM_COORDINATOR_FILE")]
    coordinator_file: Option<PathBuf>,
    /// Compute threads [default: the CPUs this process may use: affinity mask and cgroup CPU
    /// quota].
    #[arg(long)]
    threads: Option<usize>,
    /// Lease no job that would end after this time: seconds from now, or an RFC 3339 time
    /// (2026-12-12T18:00:00Z) [default: $SLURM_JOB_END_TIME when set].
    #[arg(long, value_name = "SECONDS|RFC3339")]
    deadline: Option<String>,
    /// Ignore $SLURM_JOB_END_TIME.
    #[arg(long)]
    no_slurm_deadline: bool,
    /// Expected seconds per job for the deadline check [default: 1.25 × the longest of this
    /// worker's last 8 jobs].
    #[arg(long, value_name = "SECONDS")]
    job_time_estimate: Option<f64>,
    /// Also write each committed simulated job's region as MEDS files
    /// DIR/<variant>/<shear set>/<region>.fits (sets named g1002, g1n002, g2002, g2n002 at
    /// shear 0.02), readable back by a `[source] kind = "meds"` campaign.
    #[arg(long, value_name = "DIR")]
    write_meds: Option<PathBuf>,
    /// File holding the bearer token (else $SHEARFARM_TOKEN, else no token).
    #[arg(long, env = "SHEARFARM_TOKEN_FILE")]
    token_file: Option<PathBuf>,
    /// Stop after this many jobs.
    #[arg(long)]
    max_jobs: Option<u64>,
    /// Exit 0 when the coordinator reports the campaign finished.
    #[arg(long)]
    exit_when_idle: bool,
    /// Seconds the current job may still run after SIGTERM before it is given back.
    #[arg(long, default_value_t = 30.0)]
    drain_grace: f64,
    /// Exit with an error when the coordinator has been unreachable this many seconds.
    #[arg(long)]
    give_up_after: Option<f64>,
    /// Rows per upload batch.
    #[arg(long, default_value_t = 1000)]
    batch_rows: usize,
    /// PEM file of the CA of the coordinator's TLS certificate.
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// Server name to verify in the coordinator's certificate [default: the URL's host].
    #[arg(long)]
    tls_domain: Option<String>,
    /// Log as JSON lines (filter with RUST_LOG, default info).
    #[arg(long)]
    log_json: bool,
    /// Testing: sleep this many milliseconds after each object.
    #[arg(long, hide = true, default_value_t = 0)]
    fault_delay_ms: u64,
    /// Testing: panic when measuring VARIANT:OBJECT.
    #[arg(long, hide = true)]
    fault_panic_at: Option<String>,
    /// Testing: announce this job-spec schema at Register (a worker of another build).
    #[arg(long, hide = true)]
    fault_spec_schema: Option<u32>,
}

/// Other tasks of the worker binary (the default, without a subcommand, is to work for a
/// coordinator).
#[derive(Subcommand, Debug)]
enum Cmd {
    /// Measure every object of one MEDS file into a FITS shape catalog (no coordinator).
    MeasureMeds(shearfarm_worker::meds_cmd::MeasureMedsArgs),
    /// Compute one job of a campaign with no coordinator (batch mode, e.g. one Slurm array
    /// task) and commit its row file atomically. Exit 0 done, 1 failed, 2 bad arguments.
    RunJob(shearfarm_worker::run_job::RunJobArgs),
}

fn init_logging(json: bool) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if json {
        builder.json().init();
    } else {
        builder.init();
    }
}

fn config(args: &Args) -> anyhow::Result<WorkerConfig> {
    let mut cfg = WorkerConfig::new(args.coordinator.clone().unwrap_or_default());
    cfg.coordinator_file = args.coordinator_file.clone();
    anyhow::ensure!(args.threads != Some(0), "--threads must be at least 1");
    cfg.threads = args.threads;
    let now = shearfarm_worker::deadline::now_unix();
    cfg.deadline_unix = match &args.deadline {
        Some(d) => {
            Some(shearfarm_worker::deadline::parse_deadline(d, now).map_err(anyhow::Error::msg)?)
        }
        None if args.no_slurm_deadline => None,
        None => shearfarm_worker::deadline::slurm_end_time(
            std::env::var(shearfarm_worker::deadline::SLURM_END_ENV)
                .ok()
                .as_deref(),
        ),
    };
    cfg.write_meds = args.write_meds.clone();
    if let Some(e) = args.job_time_estimate {
        anyhow::ensure!(
            e.is_finite() && e >= 0.0,
            "--job-time-estimate must be a non-negative number of seconds"
        );
        cfg.job_time_estimate = Some(Duration::from_secs_f64(e));
    }
    cfg.token = match &args.token_file {
        Some(f) => Some(
            std::fs::read_to_string(f)
                .with_context(|| format!("reading the token file {}", f.display()))?
                .trim()
                .to_string(),
        ),
        None => std::env::var("SHEARFARM_TOKEN")
            .ok()
            .filter(|t| !t.is_empty()),
    };
    if let Some(ca) = &args.tls_ca {
        let ca_pem =
            std::fs::read(ca).with_context(|| format!("reading the CA file {}", ca.display()))?;
        cfg.tls = Some(TlsSettings {
            ca_pem,
            domain: args.tls_domain.clone(),
        });
    }
    cfg.max_jobs = args.max_jobs;
    cfg.exit_when_idle = args.exit_when_idle;
    anyhow::ensure!(
        args.drain_grace >= 0.0,
        "--drain-grace must be non-negative"
    );
    cfg.drain_grace = Duration::from_secs_f64(args.drain_grace);
    cfg.give_up_after = args.give_up_after.map(Duration::from_secs_f64);
    anyhow::ensure!(args.batch_rows > 0, "--batch-rows must be at least 1");
    cfg.batch_rows = args.batch_rows;
    let panic_at = match &args.fault_panic_at {
        None => None,
        Some(s) => {
            let (v, o) = s
                .split_once(':')
                .context("--fault-panic-at takes VARIANT:OBJECT")?;
            Some((v.parse()?, o.parse()?))
        }
    };
    cfg.faults = FaultInjection {
        delay_per_row: Duration::from_millis(args.fault_delay_ms),
        panic_at,
        spec_schema: args.fault_spec_schema,
    };
    Ok(cfg)
}

fn main() -> ExitCode {
    let args = Args::parse();
    init_logging(args.log_json);
    if let Some(Cmd::MeasureMeds(a)) = args.cmd {
        return match shearfarm_worker::meds_cmd::run(a) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("shearfarm-worker measure-meds: {e:#}");
                ExitCode::FAILURE
            }
        };
    }
    if let Some(Cmd::RunJob(a)) = &args.cmd {
        use shearfarm_worker::run_job::{RunJobError, run_job};
        return match run_job(a) {
            Ok(o) => {
                println!(
                    "{} {} rows={} digest={:08x} build={}{}",
                    o.key,
                    o.path.display(),
                    o.header.count,
                    o.header.digest,
                    o.header.build,
                    if o.computed {
                        ""
                    } else {
                        " (already committed)"
                    }
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("shearfarm-worker run-job: {e}");
                ExitCode::from(if matches!(e, RunJobError::Config(_)) {
                    2
                } else {
                    1
                })
            }
        };
    }
    let cfg = match config(&args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("shearfarm-worker: {e:#}");
            return ExitCode::from(2);
        }
    };
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("shearfarm-worker: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = rt.block_on(async {
        let shutdown = signals::from_signals().context("installing signal handlers")?;
        shearfarm_worker::run(cfg, shutdown)
            .await
            .map_err(anyhow::Error::from)
    });
    match result {
        Ok(stats) => {
            if stats.stopped_for_deadline {
                eprintln!(
                    "shearfarm-worker: stopped leasing: the deadline leaves no time for another job"
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!("{e:#}");
            eprintln!("shearfarm-worker: {e:#}");
            let we = e.downcast_ref::<shearfarm_worker::WorkerError>();
            if we.is_some_and(|w| w.is_configuration()) {
                ExitCode::from(2)
            } else if matches!(we, Some(shearfarm_worker::WorkerError::CoordinatorGone(_))) {
                // Distinct so that batch scripts can wait for a requeued coordinator again.
                ExitCode::from(3)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
