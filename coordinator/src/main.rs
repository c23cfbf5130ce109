//! `shearfarm-coordinator`: argument parsing and logging setup only; everything else is in the
//! library.

use anyhow::Context;
use clap::{Parser, Subcommand};
use shearfarm_coordinator::{
    Campaign, ServeConfig, StoreKind, TlsIdentity, auth, campaign, client, health, local, report,
};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "shearfarm-coordinator",
    version,
    about = "shearfarm coordinator: campaigns, leases, commits, m/c aggregation"
)]
struct Cli {
    /// Log as JSON lines (filter with RUST_LOG; default `info`, `warn` for `run`).
    #[arg(long, global = true)]
    log_json: bool,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Serve a campaign to workers.
    Serve(ServeArgs),
    /// Print a complete, commented campaign file.
    Campaign(CampaignArgs),
    /// Show progress of a running coordinator.
    Status(client::StatusArgs),
    /// Show the m/c summary of a running coordinator.
    Summary(client::SummaryArgs),
    /// List jobs of a running coordinator.
    Jobs(client::JobsArgs),
    /// Run a whole campaign locally (coordinator + worker processes).
    Run(local::RunArgs),
    /// Tables (Markdown, LaTeX, CSV) and figures (PNG, SVG) of a finished campaign.
    Report(report::ReportArgs),
    /// Re-render one object: stamp, PSF and the five metacal images, and its shapes.
    Inspect(report::InspectArgs),
    /// Probe grpc.health.v1: exit 0 when SERVING, 1 when not serving or unreachable.
    Health(health::HealthArgs),
    /// Write shape catalogs (FITS or CSV) from the committed row files of an output directory.
    Export(shearfarm_coordinator::export::ExportArgs),
    /// Batch mode: the job list (`run-job --index` order), its count and the `--array` range.
    Plan(shearfarm_coordinator::batch::cmd::PlanArgs),
    /// Batch mode: verify every row file, list missing and bad ones with the command that
    /// recomputes each, fold the verified ones and write the summary (exit 3: not final).
    Finalize(shearfarm_coordinator::batch::cmd::FinalizeArgs),
}

#[derive(clap::Args)]
struct ServeArgs {
    /// Campaign file (TOML; `shearfarm-coordinator campaign` prints one).
    #[arg(long)]
    campaign: PathBuf,
    /// State directory (sled database).
    #[arg(long)]
    state: PathBuf,
    /// Listen address. Loopback by default; a non-loopback address (e.g. 0.0.0.0:50051 or a
    /// node's address) needs a token (--token-file / SHEARFARM_TOKEN) or --insecure.
    #[arg(long, default_value = shearfarm_coordinator::exposure::DEFAULT_LISTEN)]
    listen: String,
    /// Serve a non-loopback --listen address without a token (anyone who can reach it can
    /// lease, upload and cancel). Logged as a warning.
    #[arg(long)]
    insecure: bool,
    /// File holding the bearer token (else env SHEARFARM_TOKEN; neither: no authentication).
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Reconstruct the job table from the campaign file and committed row files.
    #[arg(long)]
    rebuild_state: bool,
    /// Adopt a batch-mode (job array) output directory: its verified row files count as done
    /// and the rest are served to workers. Sets the output directory.
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    adopt: Option<PathBuf>,
    /// TLS certificate chain (PEM); requires --tls-key.
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Output directory (default: the campaign's output.dir).
    #[arg(long)]
    out: Option<PathBuf>,
    /// sled page cache, MiB.
    #[arg(long, default_value_t = 64)]
    cache_mib: u64,
    /// Exit once the campaign is finished and its summary written.
    #[arg(long)]
    exit_when_finished: bool,
    /// Serve Prometheus metrics at http://ADDR/metrics (e.g. 0.0.0.0:9464).
    #[arg(long, value_name = "ADDR")]
    metrics_listen: Option<String>,
    /// After binding, write {"url","epoch","pid","started"} here atomically (shared file
    /// system); workers find the coordinator with --coordinator-file.
    #[arg(long, value_name = "PATH")]
    address_file: Option<PathBuf>,
    /// HOST or HOST:PORT for the address file [default: the bound address, or this machine's
    /// hostname when bound to 0.0.0.0].
    #[arg(long, value_name = "HOST[:PORT]")]
    advertise: Option<String>,
    /// Most uploads streaming at once (one per running job); more get RESOURCE_EXHAUSTED and
    /// the worker retries after a pause. 0: unlimited.
    #[arg(long, default_value_t = shearfarm_coordinator::DEFAULT_MAX_CONCURRENT_UPLOADS)]
    max_concurrent_uploads: usize,
    /// If the --listen (or --metrics-listen) port is in use, bind a free port on the same host
    /// instead and publish it in the address file (batch jobs with a fixed port).
    #[arg(long, requires = "address_file")]
    port_fallback: bool,
}

#[derive(clap::Args)]
struct CampaignArgs {
    /// Simulation preset.
    #[arg(long, default_value = "basic-0.02")]
    preset: String,
    /// Regions (nside-512 pixels nearest the field centre).
    #[arg(long, default_value_t = 480)]
    regions: u32,
    /// Objects per region [default: 1900 (the paper's mean) for roman-hlis, else 200].
    #[arg(long)]
    objects_per_region: Option<u32>,
    /// Output directory written into the file.
    #[arg(long, default_value = "shearfarm-out")]
    out: PathBuf,
}

fn init_logging(json: bool, default: &str) {
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default.into());
    let b = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if json { b.json().init() } else { b.init() }
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}

async fn serve(a: ServeArgs) -> anyhow::Result<()> {
    let (campaign, toml) = Campaign::load_valid(&a.campaign)?;
    let mut cfg = ServeConfig::new(campaign, toml, a.state);
    cfg.store = StoreKind::Sled {
        cache_bytes: a.cache_mib << 20,
    };
    cfg.rebuild_state = a.rebuild_state;
    cfg.out_dir = a.out;
    if let Some(dir) = a.adopt {
        cfg.out_dir = Some(dir);
        cfg.adopt = true;
    }
    cfg.exit_when_finished = a.exit_when_finished;
    cfg.metrics_listen = a.metrics_listen;
    cfg.address_file = a.address_file;
    cfg.advertise = a.advertise;
    cfg.max_concurrent_uploads = a.max_concurrent_uploads;
    cfg.token = auth::load_token(a.token_file.as_deref())?;
    shearfarm_coordinator::exposure::check_listen(&a.listen, cfg.token.is_some(), a.insecure)
        .map_err(anyhow::Error::msg)?;
    if let (Some(c), Some(k)) = (a.tls_cert, a.tls_key) {
        cfg.tls = Some(TlsIdentity {
            cert_pem: std::fs::read(&c).with_context(|| format!("reading {}", c.display()))?,
            key_pem: std::fs::read(&k).with_context(|| format!("reading {}", k.display()))?,
        });
    }
    cfg.port_fallback = a.port_fallback;
    let (listener, _) = shearfarm_coordinator::exposure::bind(&a.listen, a.port_fallback)
        .await
        .map_err(anyhow::Error::msg)?;
    let out = shearfarm_coordinator::serve(cfg, listener, shutdown_signal()).await?;
    if let Some(s) = out.summary {
        println!("{}", shearfarm_coordinator::outputs::table_markdown(&s));
    }
    Ok(())
}

/// Errors are printed as their cause chain on one line (`shearfarm-coordinator: a: b: c`), not
/// as anyhow's debug form, which adds a backtrace whenever `RUST_BACKTRACE` is set.
#[tokio::main]
async fn main() -> std::process::ExitCode {
    match run_cli().await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("shearfarm-coordinator: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

async fn run_cli() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // `run` draws a progress line on the terminal: keep its log quiet unless RUST_LOG says
    // otherwise (the coordinator's full log is `RUST_LOG=info`).
    let default_filter = if matches!(cli.cmd, Cmd::Run(_)) {
        "warn"
    } else {
        "info"
    };
    init_logging(cli.log_json, default_filter);
    // Commands that print for a reader (often a pipe: `status | head`) end quietly when the
    // reader goes away, as Unix tools do; the services keep Rust's ignored SIGPIPE (a closed
    // socket is an error to handle, not a reason to die).
    if matches!(
        cli.cmd,
        Cmd::Campaign(_) | Cmd::Status(_) | Cmd::Summary(_) | Cmd::Jobs(_) | Cmd::Plan(_)
    ) {
        // SAFETY: restoring a signal's default disposition at start-up, before any thread of
        // ours writes to stdout; no handler is installed.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    match cli.cmd {
        Cmd::Serve(a) => serve(a).await,
        Cmd::Campaign(a) => {
            let objects =
                a.objects_per_region
                    .unwrap_or(if a.preset == "roman-hlis" { 1900 } else { 200 });
            let opt = campaign::TemplateOptions {
                preset: a.preset,
                regions: a.regions,
                objects_per_region: objects,
                out: a.out,
            };
            print!("{}", campaign::template(&opt)?);
            Ok(())
        }
        Cmd::Status(a) => client::status(a).await,
        Cmd::Summary(a) => client::summary(a).await,
        Cmd::Jobs(a) => client::jobs(a).await,
        Cmd::Run(a) => local::run(a).await,
        Cmd::Report(a) => report::report_cmd(a).await,
        Cmd::Inspect(a) => report::inspect_cmd(a),
        Cmd::Health(a) => {
            if health::health(a).await? {
                Ok(())
            } else {
                std::process::exit(1)
            }
        }
        Cmd::Plan(a) => shearfarm_coordinator::batch::cmd::plan_cmd(&a),
        Cmd::Finalize(a) => {
            if shearfarm_coordinator::batch::cmd::finalize_cmd(&a)? {
                Ok(())
            } else {
                std::process::exit(3)
            }
        }
        Cmd::Export(a) => {
            let r = shearfarm_coordinator::export::export(&a)?;
            println!(
                "wrote {} rows from {} jobs to {}",
                r.rows,
                r.jobs,
                r.dest.display()
            );
            Ok(())
        }
    }
}
