//! The user-facing client commands: `status [--watch]`, `summary` and `jobs`, all talking to a
//! running coordinator's `Campaign` service.
//!
//! The formatting functions ([`format_progress`], [`format_summary`], [`format_jobs`]) are
//! plain and public so that the local campaign ([`crate::local`]) and tests reuse them.

use crate::auth::{AttachToken, load_token};
use anyhow::Context;
use shearfarm_proto::pb;
use shearfarm_proto::pb::campaign_client::CampaignClient;
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tokio_stream::StreamExt;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

/// Arguments of `shearfarm-coordinator status`.
#[derive(Clone, Debug, clap::Args)]
pub struct StatusArgs {
    /// Coordinator URL, e.g. http://127.0.0.1:50051.
    #[arg(long, required_unless_present = "out", conflicts_with = "out")]
    pub addr: Option<String>,
    /// Batch mode: report from the row files of this output directory instead of a
    /// coordinator (done / missing / corrupt, live m ± σ of the complete regions).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// With --out: the campaign file [default: DIR/campaign.toml, written by `plan --out`].
    #[arg(long, requires = "out")]
    pub campaign: Option<PathBuf>,
    /// With --out: file checks as in `finalize`.
    #[command(flatten)]
    pub builds: crate::batch::cmd::BuildArgs,
    /// Keep watching (progress bar) until the campaign finishes.
    #[arg(long)]
    pub watch: bool,
    /// Seconds between updates with --watch.
    #[arg(long, default_value_t = 1.0)]
    pub interval: f64,
    /// File holding the bearer token (else env SHEARFARM_TOKEN).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
}

/// Arguments of `shearfarm-coordinator summary`.
#[derive(Clone, Debug, clap::Args)]
pub struct SummaryArgs {
    /// Coordinator URL.
    #[arg(long)]
    pub addr: String,
    /// Print the JSON of each variant instead of the table.
    #[arg(long)]
    pub json: bool,
    /// File holding the bearer token (else env SHEARFARM_TOKEN).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
}

/// Arguments of `shearfarm-coordinator jobs`.
#[derive(Clone, Debug, clap::Args)]
pub struct JobsArgs {
    /// Coordinator URL.
    #[arg(long)]
    pub addr: String,
    /// Only jobs in this state (pending, leased, done, failed, cancelled).
    #[arg(long)]
    pub state: Option<String>,
    /// At most this many jobs (0: all).
    #[arg(long, default_value_t = 0)]
    pub limit: u32,
    /// File holding the bearer token (else env SHEARFARM_TOKEN).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
}

/// The campaign-service client type of the commands.
pub type Client = CampaignClient<InterceptedService<Channel, AttachToken>>;

/// Connects to the coordinator at `addr` with an optional bearer token.
///
/// # Errors
/// If the URL is invalid or the coordinator cannot be reached.
pub async fn connect(addr: &str, token: Option<&str>) -> anyhow::Result<Client> {
    let channel = Endpoint::from_shared(addr.to_string())
        .with_context(|| format!("invalid coordinator URL {addr:?}"))?
        .connect_timeout(Duration::from_secs(5))
        .connect()
        .await
        .with_context(|| {
            format!(
                "cannot reach the coordinator at {addr} (is it running? --addr takes the URL that `serve --listen` or its address file gives)"
            )
        })?;
    Ok(
        CampaignClient::with_interceptor(channel, AttachToken::new(token)?)
            .max_decoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES)
            .max_encoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES),
    )
}

async fn connect_with(addr: &str, token_file: Option<&std::path::Path>) -> anyhow::Result<Client> {
    let token = load_token(token_file)?;
    connect(addr, token.as_deref()).await
}

fn status_err(what: &str, s: tonic::Status) -> anyhow::Error {
    anyhow::anyhow!("{what}: {} ({:?})", s.message(), s.code())
}

/// `status`: prints one progress snapshot, or with `--watch` follows the campaign with a
/// progress bar until it finishes.
///
/// # Errors
/// If the coordinator cannot be reached or refuses the call.
pub async fn status(args: StatusArgs) -> anyhow::Result<()> {
    if let Some(out) = &args.out {
        return crate::batch::cmd::status_cmd(out, args.campaign.as_deref(), &args.builds);
    }
    let addr = args.addr.as_deref().unwrap_or_default();
    let mut client = connect_with(addr, args.token_file.as_deref()).await?;
    if args.watch {
        let last = watch(
            &mut client,
            Duration::from_secs_f64(args.interval.max(0.05)),
            true,
        )
        .await?;
        print!("{}", format_progress(&last));
    } else {
        let p = client
            .get_progress(pb::GetProgressRequest {})
            .await
            .map_err(|s| status_err("progress", s))?;
        print!("{}", format_progress(&p.into_inner()));
    }
    Ok(())
}

/// Follows `WatchProgress` until the campaign finishes, drawing a progress bar on a terminal
/// (or, when `plain_lines` and stderr is not a terminal, a plain line every 5 s). Returns the
/// last snapshot.
///
/// # Errors
/// If the stream cannot be opened or ends with an error.
pub async fn watch(
    client: &mut Client,
    interval: Duration,
    plain_lines: bool,
) -> anyhow::Result<pb::Progress> {
    let mut stream = client
        .watch_progress(pb::WatchProgressRequest {
            interval_ms: interval.as_millis() as u64,
        })
        .await
        .map_err(|s| status_err("watch", s))?
        .into_inner();
    let tty = std::io::stderr().is_terminal();
    let bar = indicatif::ProgressBar::new(0);
    if tty {
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40.cyan/blue} {pos}/{len} jobs  {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
    } else {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut last: Option<pb::Progress> = None;
    let mut last_line = Instant::now();
    while let Some(item) = stream.next().await {
        let p = item.map_err(|s| status_err("watch", s))?;
        bar.set_length(p.jobs_total);
        bar.set_position(p.jobs_done);
        let msg = bar_message(&p);
        if tty {
            bar.set_message(msg);
        } else if plain_lines && (last_line.elapsed() >= Duration::from_secs(5) || p.finished) {
            eprintln!("{}/{} jobs  {msg}", p.jobs_done, p.jobs_total);
            last_line = Instant::now();
        }
        let finished = p.finished;
        last = Some(p);
        if finished {
            break;
        }
    }
    bar.finish_and_clear();
    last.context("the progress stream ended before the first snapshot")
}

fn bar_message(p: &pb::Progress) -> String {
    let mut s = format!(
        "{:.0} rows/s  ETA {}",
        p.rows_per_second,
        fmt_eta(p.eta_seconds)
    );
    if p.jobs_failed > 0 {
        let _ = write!(s, "  failed {}", p.jobs_failed);
    }
    if !p.storage_fault.is_empty() {
        let _ = write!(s, "  STORAGE FAULT (see `status`)");
    }
    if let Some(v) = p.variants.iter().find(|v| v.has_estimate) {
        let _ = write!(
            s,
            "  {}: m1 = {} m2 = {} ({} objects, {}/{} complete regions)",
            v.name,
            pm(v.m1, v.m1_err),
            pm(v.m2, v.m2_err),
            v.n_objects,
            p.regions_complete,
            p.regions_total
        );
    }
    if p.jobs_with_notes > 0 {
        let _ = write!(s, "  {} jobs all flagged (see `jobs`)", p.jobs_with_notes);
    }
    s
}

fn fmt_eta(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        "?".into()
    } else if s < 120.0 {
        format!("{s:.0}s")
    } else if s < 7200.0 {
        format!("{:.0}min", s / 60.0)
    } else {
        format!("{:.1}h", s / 3600.0)
    }
}

fn pm(x: f64, e: f64) -> String {
    if !x.is_finite() {
        "–".into()
    } else if e.is_finite() && e > 0.0 {
        format!("{x:+.2e} ± {e:.1e}")
    } else {
        format!("{x:+.2e}")
    }
}

/// A multi-line human-readable progress snapshot: per-state counts, objects, rate, ETA, the
/// workers with their last-heartbeat age, and the live m and c per variant.
pub fn format_progress(p: &pb::Progress) -> String {
    let mut s = String::new();
    let pct = if p.jobs_total > 0 {
        100.0 * p.jobs_done as f64 / p.jobs_total as f64
    } else {
        0.0
    };
    let _ = writeln!(
        s,
        "campaign {}: {}/{} jobs done ({pct:.1}%){}",
        p.campaign,
        p.jobs_done,
        p.jobs_total,
        if p.finished { ", finished" } else { "" }
    );
    if !p.storage_fault.is_empty() {
        let _ = writeln!(s, "  STORAGE FAULT: {}", p.storage_fault);
    }
    let _ = writeln!(
        s,
        "  pending {}  leased {}  done {}  failed {}  cancelled {}",
        p.jobs_pending, p.jobs_leased, p.jobs_done, p.jobs_failed, p.jobs_cancelled
    );
    let _ = writeln!(
        s,
        "  objects {}  rows {}/{}  {:.0} rows/s  ETA {}  elapsed {:.0}s",
        p.objects_committed,
        p.rows_committed,
        p.rows_total,
        p.rows_per_second,
        fmt_eta(p.eta_seconds),
        p.elapsed_seconds
    );
    if !p.workers.is_empty() {
        let _ = writeln!(s, "  workers ({}):", p.workers.len());
        let _ = writeln!(
            s,
            "    {:<24} {:<20} {:>7} {:>5} {:>6} {:>10}",
            "id", "host", "threads", "held", "done", "last seen"
        );
        for w in &p.workers {
            let _ = writeln!(
                s,
                "    {:<24} {:<20} {:>7} {:>5} {:>6} {:>9.1}s",
                w.worker_id, w.hostname, w.threads, w.jobs_held, w.jobs_done, w.last_seen_age_s
            );
        }
    }
    if !p.variants.is_empty() {
        let _ = writeln!(
            s,
            "  live estimate over the {}/{} complete regions (all four realisations in; Poisson-bootstrap errors):",
            p.regions_complete, p.regions_total
        );
        for v in &p.variants {
            if v.has_estimate {
                let _ = writeln!(
                    s,
                    "    {:<16} n={:<9} m1 {}  m2 {}  c1 {}  c2 {}",
                    v.name,
                    v.n_objects,
                    pm(v.m1, v.m1_err),
                    pm(v.m2, v.m2_err),
                    pm(v.c1, v.c1_err),
                    pm(v.c2, v.c2_err)
                );
            } else {
                let _ = writeln!(
                    s,
                    "    {:<16} n={:<9} (no estimate yet: no region complete)",
                    v.name, v.n_objects
                );
            }
        }
    }
    if p.jobs_with_notes > 0 {
        let _ = writeln!(
            s,
            "  {} jobs have every object flagged{}:",
            p.jobs_with_notes,
            if p.jobs_with_notes as usize > p.job_notes.len() {
                " (the first shown; `jobs` lists all)"
            } else {
                ""
            }
        );
        for n in &p.job_notes {
            let _ = writeln!(s, "    {n}");
        }
    }
    s
}

/// The summary table: the coordinator's Markdown (Table 3 layout) when it sent one, else a
/// table built from the variants.
pub fn format_summary(r: &pb::GetSummaryResponse) -> String {
    let mut s = if !r.table_markdown.trim().is_empty() {
        r.table_markdown.clone()
    } else {
        let mut s = String::from(
            "| variant | objects | R11 | R22 | m1 × 10² | m2 × 10² | c1 × 10⁴ | c2 × 10⁴ |\n",
        );
        s.push_str("|---|---|---|---|---|---|---|---|\n");
        for v in &r.variants {
            let f = |x: f64, e: f64, k: f64| {
                if v.has_estimate && x.is_finite() {
                    format!("{:.2} ± {:.2}", x * k, e * k)
                } else {
                    "–".into()
                }
            };
            let _ = writeln!(
                s,
                "| {} | {} | {:.4} | {:.4} | {} | {} | {} | {} |",
                v.name,
                v.n_objects,
                v.r11,
                v.r22,
                f(v.m1, v.m1_err, 1e2),
                f(v.m2, v.m2_err, 1e2),
                f(v.c1, v.c1_err, 1e4),
                f(v.c2, v.c2_err, 1e4)
            );
        }
        s
    };
    if !s.ends_with('\n') {
        s.push('\n');
    }
    if !r.is_final {
        s.push_str(
            "(live summary: the campaign is not finished; errors are the cheap live estimate)\n",
        );
    }
    s
}

/// `summary`: prints the m/c table (or the variants as JSON lines).
///
/// # Errors
/// If the coordinator cannot be reached or refuses the call.
pub async fn summary(args: SummaryArgs) -> anyhow::Result<()> {
    let mut client = connect_with(&args.addr, args.token_file.as_deref()).await?;
    let r = client
        .get_summary(pb::GetSummaryRequest {})
        .await
        .map_err(|s| status_err("summary", s))?
        .into_inner();
    if args.json {
        for v in &r.variants {
            println!(
                "{{\"name\":{:?},\"n_objects\":{},\"R11\":{},\"R22\":{},\"m1\":{},\"m1_err\":{},\"m2\":{},\"m2_err\":{},\"c1\":{},\"c1_err\":{},\"c2\":{},\"c2_err\":{},\"jobs_total\":{},\"jobs_done\":{},\"jobs_failed\":{},\"is_final\":{}}}",
                v.name,
                v.n_objects,
                json_num(v.r11),
                json_num(v.r22),
                json_num(v.m1),
                json_num(v.m1_err),
                json_num(v.m2),
                json_num(v.m2_err),
                json_num(v.c1),
                json_num(v.c1_err),
                json_num(v.c2),
                json_num(v.c2_err),
                v.jobs_total,
                v.jobs_done,
                v.jobs_failed,
                r.is_final
            );
        }
    } else {
        print!("{}", format_summary(&r));
    }
    Ok(())
}

fn json_num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "null".into()
    }
}

/// Parses a job state name (`pending`, `leased`, `done`, `failed`, `cancelled`).
///
/// # Errors
/// For an unknown name.
pub fn parse_state(s: &str) -> anyhow::Result<pb::JobState> {
    Ok(match s.to_ascii_lowercase().as_str() {
        "pending" => pb::JobState::Pending,
        "leased" => pb::JobState::Leased,
        "done" => pb::JobState::Done,
        "failed" => pb::JobState::Failed,
        "cancelled" | "canceled" => pb::JobState::Cancelled,
        "all" => pb::JobState::Unspecified,
        other => {
            anyhow::bail!("unknown job state `{other}` (pending, leased, done, failed, cancelled)")
        }
    })
}

fn state_name(s: i32) -> &'static str {
    match pb::JobState::try_from(s) {
        Ok(pb::JobState::Pending) => "pending",
        Ok(pb::JobState::Leased) => "leased",
        Ok(pb::JobState::Done) => "done",
        Ok(pb::JobState::Failed) => "failed",
        Ok(pb::JobState::Cancelled) => "cancelled",
        _ => "?",
    }
}

/// A table of jobs: key, state, attempt, epoch, worker, requeues, rows, last error (and the
/// note of a job whose objects are all flagged, on the next line).
pub fn format_jobs(jobs: &[pb::JobInfo]) -> String {
    let mut s = format!(
        "{:<16} {:<9} {:>7} {:>6} {:<24} {:>8} {:>8}  last error\n",
        "job (region/r)", "state", "attempt", "epoch", "worker", "requeues", "rows"
    );
    for j in jobs {
        let key = j
            .key
            .map(|k| format!("{}/{}", k.region, k.realisation))
            .unwrap_or_else(|| "?".into());
        let _ = writeln!(
            s,
            "{:<16} {:<9} {:>7} {:>6} {:<24} {:>8} {:>8}  {}",
            key,
            state_name(j.state),
            j.attempt,
            j.epoch,
            j.worker_id,
            j.requeues,
            j.rows,
            j.last_error.lines().next().unwrap_or("")
        );
        if !j.note.is_empty() {
            let _ = writeln!(s, "{:<16} note: {}", "", j.note);
        }
    }
    let _ = writeln!(s, "{} jobs", jobs.len());
    s
}

/// `jobs`: lists jobs, optionally in one state.
///
/// # Errors
/// If the state name is unknown or the coordinator cannot be reached or refuses the call.
pub async fn jobs(args: JobsArgs) -> anyhow::Result<()> {
    let state = args
        .state
        .as_deref()
        .map(parse_state)
        .transpose()?
        .unwrap_or(pb::JobState::Unspecified);
    let mut client = connect_with(&args.addr, args.token_file.as_deref()).await?;
    let r = client
        .list_jobs(pb::ListJobsRequest {
            state: state as i32,
            limit: args.limit,
        })
        .await
        .map_err(|s| status_err("jobs", s))?
        .into_inner();
    print!("{}", format_jobs(&r.jobs));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_lists_counts_workers_and_estimates() {
        let p = pb::Progress {
            campaign: "c".into(),
            jobs_total: 8,
            jobs_pending: 3,
            jobs_leased: 1,
            jobs_done: 4,
            rows_committed: 120,
            rows_total: 240,
            rows_per_second: 60.0,
            eta_seconds: 2.0,
            workers: vec![pb::WorkerStatus {
                worker_id: "w1".into(),
                hostname: "h".into(),
                last_seen_age_s: 0.5,
                jobs_held: 1,
                jobs_done: 4,
                threads: 2,
            }],
            variants: vec![pb::VariantProgress {
                name: "basic-0.02".into(),
                n_objects: 30,
                has_estimate: true,
                m1: 1e-3,
                m1_err: 2e-3,
                ..Default::default()
            }],
            ..Default::default()
        };
        let s = format_progress(&p);
        assert!(s.contains("4/8 jobs done (50.0%)"), "{s}");
        assert!(s.contains("pending 3  leased 1  done 4  failed 0"), "{s}");
        assert!(s.contains("w1") && s.contains("0.5s"), "{s}");
        assert!(s.contains("+1.00e-3 ± 2.0e-3"), "{s}");
        let p = pb::Progress {
            regions_complete: 2,
            regions_total: 8,
            job_notes: vec!["3/0: all 5 objects flagged BAD_INPUT".into()],
            jobs_with_notes: 1,
            ..p
        };
        let s = format_progress(&p);
        assert!(s.contains("over the 2/8 complete regions"), "{s}");
        assert!(
            s.contains("1 jobs have every object flagged") && s.contains("3/0: all 5"),
            "{s}"
        );
        let b = bar_message(&p);
        assert!(b.contains("(30 objects, 2/8 complete regions)"), "{b}");
    }

    #[test]
    fn states_parse_and_unknown_is_an_error() {
        assert_eq!(parse_state("FAILED").unwrap(), pb::JobState::Failed);
        assert!(parse_state("lost").is_err());
    }

    #[test]
    fn summary_falls_back_to_a_table_without_markdown() {
        let r = pb::GetSummaryResponse {
            variants: vec![pb::VariantSummary {
                name: "v".into(),
                n_objects: 10,
                m1: 0.01,
                m1_err: 0.002,
                has_estimate: true,
                ..Default::default()
            }],
            is_final: true,
            table_markdown: String::new(),
        };
        let s = format_summary(&r);
        assert!(s.contains("| v | 10 |") && s.contains("1.00 ± 0.20"), "{s}");
    }
}
