//! `shearfarm-worker run-job`: compute one job of a campaign with no coordinator (batch mode:
//! the batch system is the scheduler, e.g. one Slurm array task per job) and commit its row
//! file.
//!
//! The job is chosen by its index in the campaign's job list (region-major, as
//! `shearfarm-coordinator plan` prints it; default `$SLURM_ARRAY_TASK_ID`) or by its key. It is
//! computed exactly as a leased job is — the campaign file resolved by the same code as the
//! coordinator's ([`shearfarm::campaign`]) into the same [`JobSpec`], measured by
//! [`crate::compute::spawn_job`] on a rayon pool — and its rows are written in row-index order
//! (object-major) through a small reorder buffer, so the file is a function of the campaign and
//! the build only: running a job twice leaves one bit-identical file.
//!
//! The file is the coordinator's row-file format ([`shearfarm_proto::rowfile`]) with attempt
//! and lease epoch 0, this build's [`BUILD`] and [`SPEC_SCHEMA`] in its header. It is written
//! under a `.tmp-` name, fsynced, renamed into place and the directory fsynced: a task killed
//! mid-write (preemption, time limit) leaves only a temporary, which no reader lists and the
//! next run of the same job removes.
//!
//! A committed file that already verifies for this job (key, seed, row count, build, schema)
//! is kept and the job is not recomputed (a requeued task that had finished); `--force`
//! recomputes anyway.

use crate::compute::{ComputeError, FaultInjection, JobProgress, spawn_job};
use anyhow::{Context, bail};
use shearfarm::ShapeRow;
use shearfarm::campaign::{Campaign, ResolvedCampaign};
use shearfarm::job::{JobKey, JobSpec};
use shearfarm_proto::build_info::{BUILD, SPEC_SCHEMA};
use shearfarm_proto::rowfile::{self, Provenance, RowFileHeader, RowFileWriter};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// Environment variable Slurm sets to the array task's index.
pub const SLURM_ARRAY_TASK_ID: &str = "SLURM_ARRAY_TASK_ID";

/// Arguments of `run-job`.
#[derive(Clone, Debug, clap::Args)]
pub struct RunJobArgs {
    /// Campaign file (TOML), the same file for every task of the campaign.
    #[arg(long)]
    pub campaign: PathBuf,
    /// Output directory; the row file goes to DIR/rows/ [default: the campaign's output.dir].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Index of the job in the campaign's job list (0-based, region-major; see
    /// `shearfarm-coordinator plan`).
    #[arg(long, env = SLURM_ARRAY_TASK_ID)]
    pub index: Option<usize>,
    /// The job as REGION:REALISATION instead of an index (wins over --index).
    #[arg(long, value_name = "REGION:REALISATION")]
    pub key: Option<String>,
    /// Compute threads [default: the CPUs this process may use].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Recompute even if a verified row file for the job is already committed.
    #[arg(long)]
    pub force: bool,
    /// Testing: sleep this many milliseconds after each object.
    #[arg(long, hide = true, default_value_t = 0)]
    pub fault_delay_ms: u64,
}

/// What [`run_job`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunJobOutcome {
    /// The job.
    pub key: JobKey,
    /// The committed file.
    pub path: PathBuf,
    /// Its header.
    pub header: RowFileHeader,
    /// False when a verified file was already there and kept.
    pub computed: bool,
}

/// A `run-job` failure, split by whether retrying can help (exit code 2 vs 1).
#[derive(Debug, thiserror::Error)]
pub enum RunJobError {
    /// Bad arguments or campaign file: rerunning the same command will fail the same way.
    #[error("{0:#}")]
    Config(anyhow::Error),
    /// The computation or the file write failed.
    #[error("{0:#}")]
    Run(anyhow::Error),
}

/// Parses `REGION:REALISATION`.
pub fn parse_key(s: &str) -> anyhow::Result<JobKey> {
    let (r, s2) = s
        .split_once(':')
        .with_context(|| format!("--key `{s}`: expected REGION:REALISATION"))?;
    Ok(JobKey {
        region: r
            .trim()
            .parse()
            .with_context(|| format!("--key `{s}`: region"))?,
        realisation: s2
            .trim()
            .parse()
            .with_context(|| format!("--key `{s}`: realisation"))?,
    })
}

/// The job selected by `--index` or `--key`.
pub fn select_job(
    rc: &ResolvedCampaign,
    index: Option<usize>,
    key: Option<&str>,
) -> anyhow::Result<JobKey> {
    let keys = rc.job_keys();
    match (index, key) {
        (_, Some(k)) => {
            let k = parse_key(k)?;
            if !rc.contains(k) {
                bail!(
                    "job {k} is not in campaign `{}` ({} regions × {} realisations)",
                    rc.campaign.name,
                    rc.regions.len(),
                    rc.campaign.realisations
                );
            }
            Ok(k)
        }
        (Some(i), None) => keys.get(i).copied().with_context(|| {
            format!(
                "job index {i} out of range: campaign `{}` has {} jobs (indices 0-{})",
                rc.campaign.name,
                keys.len(),
                keys.len().saturating_sub(1)
            )
        }),
        (None, None) => {
            bail!(
                "no job given: pass --index N, --key REGION:REALISATION or set {SLURM_ARRAY_TASK_ID}"
            )
        }
    }
}

/// Whether `h` is the header of a complete file of job `key` computed by this build.
fn is_current(h: &RowFileHeader, key: JobKey, rc: &ResolvedCampaign) -> bool {
    h.key == key
        && h.campaign_seed == rc.campaign.seed
        && h.count == rc.rows_per_job()
        && h.spec_schema == SPEC_SCHEMA
        && h.build.as_str() == BUILD
}

/// Runs `run-job`.
pub fn run_job(a: &RunJobArgs) -> Result<RunJobOutcome, RunJobError> {
    let cfg = RunJobError::Config;
    let (campaign, _) = Campaign::load(&a.campaign).map_err(|e| cfg(e.into()))?;
    let rc = campaign.resolve().map_err(|e| cfg(e.into()))?;
    let key = select_job(&rc, a.index, a.key.as_deref()).map_err(cfg)?;
    if a.threads == Some(0) {
        return Err(cfg(anyhow::anyhow!("--threads must be at least 1")));
    }
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| rc.campaign.output.dir.clone());
    let rows_dir = out.join("rows");
    let faults = FaultInjection {
        delay_per_row: Duration::from_millis(a.fault_delay_ms),
        panic_at: None,
        spec_schema: None,
    };
    let threads = a.threads.unwrap_or_else(crate::available_threads);
    compute_and_commit(&rc, key, &rows_dir, threads, a.force, &faults).map_err(RunJobError::Run)
}

/// Computes job `key` of `rc` and commits its row file into `rows_dir` (see the module docs).
pub fn compute_and_commit(
    rc: &ResolvedCampaign,
    key: JobKey,
    rows_dir: &Path,
    threads: usize,
    force: bool,
    faults: &FaultInjection,
) -> anyhow::Result<RunJobOutcome> {
    let path = rowfile::path_for(rows_dir, key);
    if !force && path.exists() {
        match rowfile::verify(&path) {
            Ok(h) if is_current(&h, key, rc) => {
                tracing::info!(job = %key, file = %path.display(), "already committed and verified; not recomputed (--force recomputes)");
                return Ok(RunJobOutcome {
                    key,
                    path,
                    header: h,
                    computed: false,
                });
            }
            Ok(h) => {
                tracing::warn!(job = %key, file = %path.display(), build = %h.build, schema = h.spec_schema, seed = h.campaign_seed, rows = h.count, "committed file is not this job's rows from this build; recomputing")
            }
            Err(e) => {
                tracing::warn!(job = %key, cause = %e, "committed file does not verify; recomputing")
            }
        }
    }
    let stale = rowfile::remove_temporaries_of(rows_dir, key);
    if stale > 0 {
        tracing::info!(job = %key, removed = stale, "removed temporaries of an interrupted earlier run");
    }
    let spec = Arc::new(rc.job_spec(key));
    let mut writer = RowFileWriter::create_with(
        rows_dir,
        key,
        Provenance {
            attempt: 0,
            epoch: 0,
            campaign_seed: rc.campaign.seed,
            build: BUILD,
            spec_schema: SPEC_SCHEMA,
        },
    )?;
    tracing::info!(job = %key, rows = spec.n_rows(), threads, tmp = %writer.tmp_path().display(), "computing");
    write_rows_in_order(&spec, threads, faults, |row| {
        writer.push(row).map_err(Into::into)
    })?;
    if writer.count() != rc.rows_per_job() {
        bail!(
            "job {key} produced {} rows, expected {}",
            writer.count(),
            rc.rows_per_job()
        );
    }
    let (header, path) = writer.finish()?;
    tracing::info!(job = %key, file = %path.display(), rows = header.count, digest = %format!("{:08x}", header.digest), "committed");
    Ok(RunJobOutcome {
        key,
        path,
        header,
        computed: true,
    })
}

/// Measures every row of `spec` on a pool of `threads` and hands them to `sink` in row-index
/// order (rows arrive in completion order; a reorder buffer of at most the in-flight rows
/// restores the order).
pub fn write_rows_in_order(
    spec: &Arc<JobSpec>,
    threads: usize,
    faults: &FaultInjection,
    mut sink: impl FnMut(&ShapeRow) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let nv = spec.variants.len() as u64;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .thread_name(|i| format!("sf-job-{i}"))
        .build()
        .context("starting the compute threads")?;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<ShapeRow>(256);
    let progress = Arc::new(JobProgress::default());
    let done = spawn_job(&pool, spec.clone(), tx, progress.clone(), faults.clone());
    let mut pending: BTreeMap<u64, ShapeRow> = BTreeMap::new();
    let mut next = 0u64;
    let mut failed = None;
    while let Some(row) = rx.blocking_recv() {
        let i = row.object as u64 * nv + row.variant as u64;
        pending.insert(i, row);
        while let Some(r) = pending.remove(&next) {
            if let Err(e) = sink(&r) {
                failed = Some(e);
                break;
            }
            next += 1;
        }
        if failed.is_some() {
            progress.cancel();
            break;
        }
    }
    drop(rx);
    let result = done.blocking_recv().unwrap_or(Err(ComputeError::Cancelled));
    if let Some(e) = failed {
        return Err(e);
    }
    result.with_context(|| format!("job {}", JobKey::of(spec)))?;
    if !pending.is_empty() || next != spec.n_rows() {
        bail!(
            "job {}: {} of {} rows in order, {} out of order (duplicate or missing rows)",
            JobKey::of(spec),
            next,
            spec.n_rows(),
            pending.len()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn campaign(objects: u32) -> ResolvedCampaign {
        let mut c = Campaign::from_toml(&format!(
            "name = \"rj\"\nseed = 5\npreset = \"basic-0.02\"\nobjects_per_region = {objects}\n[regions]\ncount = 2\n"
        ))
        .unwrap();
        let mut sim = shearfarm::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(32);
        c.sim = Some((&sim).into());
        c.resolve().unwrap()
    }

    #[test]
    fn selects_jobs_by_index_and_key() {
        let rc = campaign(3);
        let keys = rc.job_keys();
        assert_eq!(select_job(&rc, Some(5), None).unwrap(), keys[5]);
        let k = format!("{}:{}", keys[6].region, keys[6].realisation);
        assert_eq!(select_job(&rc, None, Some(&k)).unwrap(), keys[6]);
        let e = select_job(&rc, Some(8), None).unwrap_err().to_string();
        assert!(e.contains("out of range") && e.contains("0-7"), "{e}");
        assert!(select_job(&rc, None, Some("1:9")).is_err());
        assert!(select_job(&rc, None, Some("x")).is_err());
        assert!(select_job(&rc, None, None).is_err());
    }

    /// The file holds the rows in row-index order, bit for bit the sequential reference, and a
    /// second run (forced) leaves the identical file.
    #[test]
    fn commits_rows_in_order_and_reruns_are_bit_identical() {
        let rc = campaign(5);
        let key = rc.job_keys()[2];
        let d = tempfile::tempdir().unwrap();
        let f = FaultInjection::default();
        let a = compute_and_commit(&rc, key, d.path(), 3, false, &f).unwrap();
        assert!(a.computed);
        assert_eq!((a.header.attempt, a.header.epoch), (0, 0));
        assert_eq!(a.header.build.as_str(), BUILD);
        let first = std::fs::read(&a.path).unwrap();
        let (_, rows) = rowfile::read_all(&a.path).unwrap();
        let want = crate::compute::measure_all_vec(&rc.job_spec(key));
        let digest = shearfarm_proto::digest::digest_rows;
        assert_eq!(digest(&rows), digest(&want));
        // Kept when already committed...
        let b = compute_and_commit(&rc, key, d.path(), 2, false, &f).unwrap();
        assert!(!b.computed);
        // ... recomputed with --force, same bytes.
        let c = compute_and_commit(&rc, key, d.path(), 2, true, &f).unwrap();
        assert!(c.computed);
        assert_eq!(std::fs::read(&c.path).unwrap(), first);
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
        // A damaged committed file is recomputed.
        let mut bad = first.clone();
        let n = bad.len();
        bad[n - 3] ^= 1;
        std::fs::write(&a.path, bad).unwrap();
        let e = compute_and_commit(&rc, key, d.path(), 2, false, &f).unwrap();
        assert!(e.computed);
        assert_eq!(std::fs::read(&a.path).unwrap(), first);
    }
}
