//! The fold and summary shared by both modes, `finalize`, `status --out` and `serve --adopt`.

use super::{BuildPolicy, FileState, Scan, scan, verify_job};
use crate::aggregate::{self, FinalEstimator, FinalReport, FinalSettings};
use crate::book::{JobRecord, JobState};
use crate::campaign::ResolvedCampaign;
use crate::error::Result;
use crate::outputs::{self, Summary, VariantReport};
use crate::rowfile;
use crate::store::{JobStore, ResultEntry};
use shearfarm::stats::BiasSummary;
use shearfarm_proto::JobKey;
use std::collections::BTreeMap;
use std::path::Path;

/// How the final estimate of a campaign is made (its `[output]` table): the one definition
/// both the coordinator's aggregator and [`finalize()`] use.
pub fn final_settings(rc: &ResolvedCampaign) -> FinalSettings {
    FinalSettings::for_campaign(rc)
}

/// `summary.json` from a final fold: the one constructor both modes use.
/// `jobs` is (total, done, failed).
pub fn final_summary(
    rc: &ResolvedCampaign,
    report: &FinalReport,
    jobs: (u64, u64, u64),
    is_final: bool,
) -> Summary {
    let c = &rc.campaign;
    let names: Vec<(String, f64)> = rc
        .variants
        .iter()
        .map(|v| (v.name.clone(), v.sim.shear))
        .collect();
    Summary {
        campaign: c.name.clone(),
        seed: c.seed,
        bootstrap_replicates: c.output.bootstrap_replicates,
        bootstrap_seed: c.bootstrap_seed(),
        is_final,
        variants: rc
            .variants
            .iter()
            .zip(&report.estimates)
            .map(|(v, (e, _))| VariantReport::new(&v.name, v.sim.shear, e.as_ref(), jobs))
            .collect(),
        paired: outputs::paired_reports(&names, &report.paired),
    }
}

/// What [`finalize()`] found and wrote.
#[derive(Clone, Debug)]
pub struct FinalizeOutcome {
    /// Every job's file.
    pub scan: Scan,
    /// The summary written (`is_final` only when every file verified).
    pub summary: Summary,
    /// Files that verified in the scan but failed when folded (changed meanwhile).
    pub unreadable: Vec<(JobKey, String)>,
}

impl FinalizeOutcome {
    /// Whether the summary is final (every job's file verified and folded).
    pub fn is_complete(&self) -> bool {
        self.summary.is_final
    }
}

/// Verifies every job's file in `<out_dir>/rows`, folds the verified ones with the
/// coordinator's final fold and writes `campaign.json`, `summary.json` and `summary.md` into
/// `out_dir` (marked not final when a file is missing or bad).
///
/// # Errors
/// Only writing the outputs; missing and bad files are reported in the outcome.
pub fn finalize(
    rc: &ResolvedCampaign,
    out_dir: &Path,
    policy: &BuildPolicy,
) -> Result<FinalizeOutcome> {
    let rows_dir = out_dir.join("rows");
    let scan = scan(rc, &rows_dir, policy);
    let keys = scan.done_keys();
    let report = aggregate::final_estimates(&rc.variants, &rows_dir, &keys, final_settings(rc));
    let unreadable: Vec<(JobKey, String)> = report
        .unreadable
        .iter()
        .map(|(k, e)| (*k, e.to_string()))
        .collect();
    let done = (keys.len() - unreadable.len()) as u64;
    let total = scan.jobs.len() as u64;
    let is_final = scan.is_complete() && unreadable.is_empty();
    let summary = final_summary(rc, &report, (total, done, 0), is_final);
    outputs::write_outputs(out_dir, &summary, rc)?;
    Ok(FinalizeOutcome {
        scan,
        summary,
        unreadable,
    })
}

/// What `status --out DIR` shows.
#[derive(Clone, Debug)]
pub struct DirStatus {
    /// Every job's file.
    pub scan: Scan,
    /// Regions whose realisations all verified, and all regions.
    pub regions_complete: (usize, usize),
    /// Per variant (name, live estimate over the complete regions).
    pub live: Vec<(String, Option<BiasSummary>)>,
}

/// Done / missing / bad counts from the files, and a live estimate over the complete regions
/// (the coordinator's live estimator: Poisson bootstrap, `output.live_replicates` replicates,
/// its live seed).
pub fn status(rc: &ResolvedCampaign, out_dir: &Path, policy: &BuildPolicy) -> DirStatus {
    let rows_dir = out_dir.join("rows");
    let scan = scan(rc, &rows_dir, policy);
    let mut per_region: BTreeMap<u64, (u8, Vec<JobKey>)> = BTreeMap::new();
    for j in &scan.jobs {
        let e = per_region.entry(j.key.region).or_default();
        if matches!(j.state, FileState::Done(_)) {
            e.0 += 1;
            e.1.push(j.key);
        }
    }
    let n_real = rc.campaign.realisations;
    let complete: Vec<JobKey> = per_region
        .values()
        .filter(|(n, _)| *n == n_real)
        .flat_map(|(_, ks)| ks.iter().copied())
        .collect();
    let regions_complete = (
        per_region.values().filter(|(n, _)| *n == n_real).count(),
        rc.regions.len(),
    );
    let mut fs = final_settings(rc);
    fs.estimator = FinalEstimator::Poisson;
    fs.replicates = rc.campaign.output.live_replicates.max(2);
    fs.seed = crate::grpc::live_seed(rc.campaign.seed);
    let report = aggregate::final_estimates(&rc.variants, &rows_dir, &complete, fs);
    let live = rc
        .variants
        .iter()
        .zip(report.estimates)
        .map(|(v, (e, _))| (v.name.clone(), if complete.is_empty() { None } else { e }))
        .collect();
    DirStatus {
        scan,
        regions_complete,
        live,
    }
}

/// `serve --adopt`: every job not yet done whose committed file in `rows_dir` verifies (any
/// build with this build's schema) is marked done and indexed in `store`, so a coordinator
/// can finish a campaign that an array started. Files that do not verify are left in place
/// and logged; their jobs run again (the new upload replaces the file). Returns the number
/// adopted.
pub fn adopt(
    store: &dyn JobStore,
    rc: &ResolvedCampaign,
    rows_dir: &Path,
    records: &mut [JobRecord],
) -> Result<usize> {
    let mut n = 0;
    for rec in records.iter_mut() {
        if rec.state == JobState::Done {
            continue;
        }
        let key = rec.key();
        let path = rowfile::path_for(rows_dir, key);
        if !path.exists() {
            continue;
        }
        let h = match verify_job(rc, key, &path, &BuildPolicy::Any) {
            Ok(h) => h,
            Err(why) => {
                tracing::warn!(job = %key, file = %path.display(), reason = %why, "--adopt: row file not adopted; the job will run again");
                continue;
            }
        };
        rec.state = JobState::Done;
        rec.rows = h.count;
        rec.epoch = rec.epoch.max(h.epoch);
        rec.worker = None;
        let entry = ResultEntry {
            region: key.region,
            realisation: key.realisation,
            attempt: h.attempt,
            epoch: h.epoch,
            rows: h.count,
            digest: h.digest,
            file: rowfile::file_name(key),
            committed_ms: crate::grpc::now_ms(),
        };
        store.commit(rec, &entry)?;
        n += 1;
    }
    if n > 0 {
        tracing::info!(
            adopted = n,
            dir = %rows_dir.display(),
            "--adopt: committed row files counted as done"
        );
    }
    Ok(n)
}
