//! Batch-native mode: the batch system is the scheduler (ARCHITECTURE "Two ways to run a
//! campaign"). Each array task runs `shearfarm-worker run-job --index N` and commits one row
//! file; nothing listens on a port and nothing keeps state but the files. This module is the
//! coordinator's side of that mode, working from the output directory alone:
//!
//! - [`plan`]: the job list (region-major, the order `--index` counts in) and the
//!   `--array=0-N` range;
//! - [`scan`]: every job's row file verified — digest and length (the row-file checks), then
//!   key, campaign seed, row count, job-spec schema and build against the campaign, and every
//!   row's key and (variant, object) in range, each exactly once — as done, missing or bad;
//! - [`finalize()`]: folds only verified files through the coordinator's own final fold
//!   ([`final_summary`], also called by the coordinator's aggregator) and writes `campaign.json`,
//!   `summary.json` and `summary.md` with [`crate::outputs::write_outputs`], so a complete
//!   campaign gives the same bytes in both modes; lists missing and bad files with the command
//!   that recomputes each;
//! - [`status`]: done / missing / bad counts and a live m ± σ from the verified files of
//!   complete regions (Poisson bootstrap, as the coordinator's live estimate);
//! - [`adopt`]: `serve --adopt DIR`, verified files count as done when a coordinator starts on
//!   an array campaign's directory.

pub mod cmd;
mod finalize;
#[cfg(test)]
mod tests;

pub use finalize::{
    DirStatus, FinalizeOutcome, adopt, final_settings, final_summary, finalize, status,
};

use crate::campaign::ResolvedCampaign;
use crate::rowfile::{self, RowFileError, RowFileHeader};
use shearfarm_proto::JobKey;
use shearfarm_proto::build_info::{BUILD, SPEC_SCHEMA};
use std::path::{Path, PathBuf};

/// Which builds' files count as verified.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BuildPolicy {
    /// Only files made by this build (the default: rows of another build may differ in the
    /// last bits, and a campaign should be one build's measurement).
    Exactly(String),
    /// Any build with this build's job-spec schema; version-1 files (no build recorded) too.
    Any,
}

impl BuildPolicy {
    /// Files of this process's build only.
    pub fn this_build() -> Self {
        BuildPolicy::Exactly(BUILD.to_owned())
    }
}

/// The state of one job's row file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FileState {
    /// Present and verified (boxed: the header holds the build string inline).
    Done(Box<RowFileHeader>),
    /// No file.
    Missing,
    /// Present but corrupt or foreign: never folded.
    Bad(String),
}

/// One job of a scan.
#[derive(Clone, Debug)]
pub struct JobFile {
    /// Index in the job list (`run-job --index`).
    pub index: usize,
    /// The job.
    pub key: JobKey,
    /// Its file's path (whether or not it exists).
    pub path: PathBuf,
    /// What was found.
    pub state: FileState,
}

/// Every job's file, verified.
#[derive(Clone, Debug, Default)]
pub struct Scan {
    /// One entry per job, in job-list order.
    pub jobs: Vec<JobFile>,
    /// Row files in the directory that are no job of this campaign (name and reason).
    pub strays: Vec<(PathBuf, String)>,
    /// Temporaries (`.tmp-…`) of interrupted writes (harmless; `run-job` removes its own).
    pub temporaries: Vec<PathBuf>,
}

impl Scan {
    /// Jobs whose file verified.
    pub fn done(&self) -> impl Iterator<Item = &JobFile> {
        self.jobs
            .iter()
            .filter(|j| matches!(j.state, FileState::Done(_)))
    }

    /// Jobs without a file.
    pub fn missing(&self) -> impl Iterator<Item = &JobFile> {
        self.jobs
            .iter()
            .filter(|j| matches!(j.state, FileState::Missing))
    }

    /// Jobs with a corrupt or foreign file.
    pub fn bad(&self) -> impl Iterator<Item = &JobFile> {
        self.jobs
            .iter()
            .filter(|j| matches!(j.state, FileState::Bad(_)))
    }

    /// Keys of the verified jobs.
    pub fn done_keys(&self) -> Vec<JobKey> {
        self.done().map(|j| j.key).collect()
    }

    /// (done, missing, bad).
    pub fn counts(&self) -> (usize, usize, usize) {
        (
            self.done().count(),
            self.missing().count(),
            self.bad().count(),
        )
    }

    /// Whether every job's file verified.
    pub fn is_complete(&self) -> bool {
        self.jobs
            .iter()
            .all(|j| matches!(j.state, FileState::Done(_)))
    }
}

/// The job list of a campaign: index → key (region-major), the order of `run-job --index`.
pub fn plan(rc: &ResolvedCampaign) -> Vec<JobKey> {
    rc.job_keys()
}

/// Checks one job's file completely (see the module docs); `Err` is the reason it is not
/// usable.
pub fn verify_job(
    rc: &ResolvedCampaign,
    key: JobKey,
    path: &Path,
    policy: &BuildPolicy,
) -> Result<RowFileHeader, String> {
    let nv = rc.variants.len() as u64;
    let n_obj = rc.campaign.objects_per_region as u64;
    let mut seen = vec![false; (nv * n_obj) as usize];
    let mut row_problem: Option<String> = None;
    let h = rowfile::for_each_row(path, |r| {
        if row_problem.is_some() {
            return;
        }
        let i = r.object as u64 * nv + r.variant as u64;
        if r.region != key.region || r.realisation != key.realisation {
            row_problem = Some(format!(
                "a row of job {}/{} (object {}) in the file of job {key}",
                r.region, r.realisation, r.object
            ));
        } else if r.variant as u64 >= nv || r.object as u64 >= n_obj {
            row_problem = Some(format!(
                "row of variant {} object {} outside the campaign ({nv} variants, {n_obj} objects)",
                r.variant, r.object
            ));
        } else if std::mem::replace(&mut seen[i as usize], true) {
            row_problem = Some(format!(
                "variant {} object {} appears twice",
                r.variant, r.object
            ));
        }
    })
    .map_err(|e| match e {
        RowFileError::Corrupt { reason, .. } => format!("corrupt: {reason}"),
        e => format!("unreadable: {e}"),
    })?;
    if h.key != key {
        return Err(format!(
            "foreign: header says job {}, file name says {key}",
            h.key
        ));
    }
    if h.campaign_seed != rc.campaign.seed {
        return Err(format!(
            "foreign: campaign seed {} in the header, the campaign's is {}",
            h.campaign_seed, rc.campaign.seed
        ));
    }
    if h.count != rc.rows_per_job() {
        return Err(format!(
            "foreign: {} rows, the campaign's jobs have {} ({} variants × {} objects)",
            h.count,
            rc.rows_per_job(),
            nv,
            n_obj
        ));
    }
    if let Some(p) = row_problem {
        return Err(format!("foreign: {p}"));
    }
    match policy {
        BuildPolicy::Any if h.version == 1 => {}
        _ if h.version == 1 => {
            return Err(
                "foreign: format version 1 file, no build or schema recorded (recompute it, or finalize with --any-build)"
                    .into(),
            );
        }
        _ if h.spec_schema != SPEC_SCHEMA => {
            return Err(format!(
                "foreign: job-spec schema {}, this build's is {SPEC_SCHEMA}",
                h.spec_schema
            ));
        }
        BuildPolicy::Exactly(b) if h.build.as_str() != b.as_str() => {
            return Err(format!(
                "foreign: made by build {}, expected {b} (finalize with --build {} or --any-build to accept it)",
                h.build, h.build
            ));
        }
        _ => {}
    }
    Ok(h)
}

/// Verifies the file of every job of `rc` in `rows_dir`, and lists the strays and temporaries.
pub fn scan(rc: &ResolvedCampaign, rows_dir: &Path, policy: &BuildPolicy) -> Scan {
    let mut jobs = Vec::new();
    for (index, key) in plan(rc).into_iter().enumerate() {
        let path = rowfile::path_for(rows_dir, key);
        let state = if !path.exists() {
            FileState::Missing
        } else {
            match verify_job(rc, key, &path, policy) {
                Ok(h) => FileState::Done(Box::new(h)),
                Err(why) => FileState::Bad(why),
            }
        };
        jobs.push(JobFile {
            index,
            key,
            path,
            state,
        });
    }
    let mut strays = Vec::new();
    for p in rowfile::list(rows_dir).unwrap_or_default() {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        match rowfile::key_of_name(&name) {
            Some(k) if rc.contains(k) => {}
            Some(k) => strays.push((p, format!("job {k} is not in this campaign"))),
            None => strays.push((p, "not a row-file name".into())),
        }
    }
    Scan {
        jobs,
        strays,
        temporaries: rowfile::list_temporaries(rows_dir),
    }
}

/// Shell-quotes a path for a printed command (single quotes unless plainly safe).
pub fn shell_quote(p: &Path) -> String {
    let s = p.display().to_string();
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@".contains(c))
    {
        s
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// The command that recomputes job `index` (`key`).
pub fn rerun_command(campaign_file: &Path, out_dir: &Path, key: JobKey) -> String {
    format!(
        "shearfarm-worker run-job --campaign {} --out {} --key {}:{}",
        shell_quote(campaign_file),
        shell_quote(out_dir),
        key.region,
        key.realisation
    )
}

/// Compact Slurm `--array` list of indices: `0-3,7,9-10`.
pub fn array_ranges(indices: &[usize]) -> String {
    let mut v = indices.to_vec();
    v.sort_unstable();
    v.dedup();
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1] == v[j] + 1 {
            j += 1;
        }
        out.push(if i == j {
            v[i].to_string()
        } else {
            format!("{}-{}", v[i], v[j])
        });
        i = j + 1;
    }
    out.join(",")
}

/// The problems of a scan, one line per file: path, reason, and the command that recomputes
/// it; then the `--array` list of the jobs to rerun.
pub fn problems_text(scan: &Scan, campaign_file: &Path, out_dir: &Path) -> String {
    let mut s = String::new();
    let mut rerun = Vec::new();
    for j in &scan.jobs {
        let reason = match &j.state {
            FileState::Done(_) => continue,
            FileState::Missing => "missing".to_string(),
            FileState::Bad(r) => r.clone(),
        };
        rerun.push(j.index);
        s.push_str(&format!(
            "job {} (index {}): {}: {}\n    rerun: {}\n",
            j.key,
            j.index,
            j.path.display(),
            reason,
            rerun_command(campaign_file, out_dir, j.key)
        ));
    }
    for (p, why) in &scan.strays {
        s.push_str(&format!("stray file {}: {why} (ignored)\n", p.display()));
    }
    if !rerun.is_empty() {
        let list = array_ranges(&rerun);
        s.push_str(&format!(
            "rerun all {} as an array: sbatch --array={list} deploy/slurm/array/run-job.sbatch (SHEARFARM_RUN_DIR set), or deploy/slurm/array/submit.sh --indices {list} --run-dir RUN_DIR CAMPAIGN\n",
            rerun.len(),
        ));
    }
    s
}
