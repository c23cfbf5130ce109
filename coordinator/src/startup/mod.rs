//! Opening the state directory: a fresh campaign, a restart (with a grace period for
//! outstanding leases), detection of a corrupt or lost state, and `--rebuild-state` from the
//! campaign file and the committed row files.

use crate::book::{JobBook, JobRecord, JobState, LeasePolicy};
use crate::campaign::ResolvedCampaign;
use crate::error::{CoordinatorError, Result, StoreError};
use crate::rowfile;
use crate::store::{JobStore, MemoryStore, ResultEntry, SledStore, StoredCampaign};
use crate::{ServeConfig, StoreKind};
use shearfarm_proto::JobKey;
use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::sync::Arc;

mod reconcile;
pub use reconcile::move_aside;

/// Fingerprint of everything that defines the job set and its rows.
pub fn fingerprint(c: &ResolvedCampaign) -> u32 {
    let v = serde_json::json!({
        "seed": c.campaign.seed,
        "regions": c.regions,
        "realisations": c.campaign.realisations,
        "objects": c.campaign.objects_per_region,
        "variants": c.variants,
    });
    crc32fast::hash(v.to_string().as_bytes())
}

/// The lease policy of a campaign.
pub fn policy(c: &ResolvedCampaign) -> LeasePolicy {
    let l = &c.campaign.lease;
    LeasePolicy {
        ttl_ms: (l.ttl_s * 1000.0) as i64,
        max_attempts: l.max_attempts,
        max_lost: l.max_worker_lost,
        stall_ms: (l.stall_s * 1000.0) as i64,
        max_job_ms: (l.max_job_s * 1000.0) as i64,
    }
}

fn state_err(dir: &Path, reason: impl Into<String>) -> CoordinatorError {
    CoordinatorError::State {
        dir: dir.to_owned(),
        reason: reason.into(),
    }
}

fn open_store(cfg: &ServeConfig) -> Result<Arc<dyn JobStore>> {
    let store = open_store_kind(cfg)?;
    Ok(match &cfg.store_faults {
        Some(switch) => Arc::new(crate::store::FaultyStore::new(store, switch.clone())),
        None => store,
    })
}

fn open_store_kind(cfg: &ServeConfig) -> Result<Arc<dyn JobStore>> {
    match cfg.store {
        StoreKind::Memory => Ok(Arc::new(MemoryStore::new())),
        StoreKind::Sled { cache_bytes } => {
            let dir = cfg.state_dir.join("sled");
            if cfg.rebuild_state && dir.exists() {
                let aside = cfg
                    .state_dir
                    .join(format!("sled.replaced-{}", crate::grpc::now_ms()));
                std::fs::rename(&dir, &aside).map_err(|source| CoordinatorError::Io {
                    what: format!("moving {} aside", dir.display()),
                    source,
                })?;
                tracing::warn!(old = %aside.display(), "--rebuild-state: moved the old state database aside");
            }
            std::fs::create_dir_all(&cfg.state_dir).map_err(|source| CoordinatorError::Io {
                what: format!("creating state directory {}", cfg.state_dir.display()),
                source,
            })?;
            match SledStore::open(&dir, cache_bytes) {
                Ok(s) => Ok(Arc::new(s)),
                Err(e) => Err(state_err(
                    &cfg.state_dir,
                    format!(
                        "cannot open the state database ({e}); it may be corrupt: restart with --rebuild-state to reconstruct it from the campaign file and the committed row files"
                    ),
                )),
            }
        }
    }
}

/// Reconstructs job records and the result index from the row files.
fn scan_row_files(
    rc: &ResolvedCampaign,
    rows_dir: &Path,
) -> Result<(Vec<JobRecord>, Vec<ResultEntry>)> {
    let mut recs: BTreeMap<JobKey, JobRecord> = rc
        .job_keys()
        .into_iter()
        .map(|k| (k, JobRecord::new(k)))
        .collect();
    let mut results = Vec::new();
    for path in rowfile::list(rows_dir)? {
        let bad = |why: String| {
            let dest = rows_dir.join("rejected");
            let _ = std::fs::create_dir_all(&dest);
            let _ = std::fs::rename(&path, dest.join(path.file_name().unwrap_or_default()));
            tracing::error!(file = %path.display(), reason = %why, "row file not usable; moved to rows/rejected, its job will run again");
        };
        let h = match rowfile::verify(&path) {
            Ok(h) => h,
            Err(e) => {
                bad(e.to_string());
                continue;
            }
        };
        if h.campaign_seed != rc.campaign.seed
            || h.count != rc.rows_per_job()
            || !recs.contains_key(&h.key)
        {
            bad(format!(
                "job {} seed {} rows {} does not belong to this campaign",
                h.key, h.campaign_seed, h.count
            ));
            continue;
        }
        if path.file_name().map(|n| n.to_string_lossy().into_owned())
            != Some(rowfile::file_name(h.key))
        {
            bad(format!(
                "file name does not match its header (job {})",
                h.key
            ));
            continue;
        }
        let r = recs.get_mut(&h.key).expect("checked");
        r.state = JobState::Done;
        r.epoch = h.epoch;
        r.failures = h.attempt.saturating_sub(1);
        r.rows = h.count;
        results.push(ResultEntry {
            region: h.key.region,
            realisation: h.key.realisation,
            attempt: h.attempt,
            epoch: h.epoch,
            rows: h.count,
            digest: h.digest,
            file: rowfile::file_name(h.key),
            committed_ms: crate::grpc::now_ms(),
        });
    }
    Ok((recs.into_values().collect(), results))
}

/// Opens or initialises the state for a campaign; returns the store and the restored book.
pub fn open_state(
    cfg: &ServeConfig,
    rc: &ResolvedCampaign,
    toml: &str,
    out_dir: &Path,
) -> Result<(Arc<dyn JobStore>, JobBook)> {
    let rows_dir = out_dir.join("rows");
    let removed = rowfile::remove_temporaries(&rows_dir);
    if removed > 0 {
        tracing::info!(
            removed,
            "removed temporary row files of interrupted uploads"
        );
    }
    let store = open_store(cfg)?;
    let fp = fingerprint(rc);
    let stored_campaign = StoredCampaign {
        name: rc.campaign.name.clone(),
        toml: toml.to_owned(),
        fingerprint: fp,
        created_ms: crate::grpc::now_ms(),
    };
    let corrupt = |e: StoreError| match e {
        StoreError::Corrupt { .. } => {
            state_err(&cfg.state_dir, format!("{e}; restart with --rebuild-state"))
        }
        e => e.into(),
    };
    let existing = store.campaign().map_err(corrupt)?;
    let policy = policy(rc);
    let resumed = existing.is_some() && !cfg.rebuild_state;
    let records = match (existing, cfg.rebuild_state) {
        (_, true) => {
            let (recs, results) = scan_row_files(rc, &rows_dir)?;
            store.clear()?;
            store.init(&stored_campaign, &recs)?;
            for r in &results {
                let rec = recs
                    .iter()
                    .find(|j| j.key() == r.key())
                    .expect("result of a campaign job");
                store.commit(rec, r)?;
            }
            tracing::warn!(
                done = results.len(),
                jobs = recs.len(),
                "state rebuilt from the campaign file and row files"
            );
            recs
        }
        (None, false) => {
            let files = rowfile::list(&rows_dir)?;
            if !files.is_empty() && !cfg.adopt {
                return Err(state_err(
                    &cfg.state_dir,
                    format!(
                        "no campaign state here, but {} has {} committed row files: the state was lost; restart with --rebuild-state to reconstruct it (or use an empty output directory)",
                        rows_dir.display(),
                        files.len()
                    ),
                ));
            }
            let recs: Vec<JobRecord> = rc.job_keys().into_iter().map(JobRecord::new).collect();
            store.init(&stored_campaign, &recs)?;
            tracing::info!(jobs = recs.len(), campaign = %rc.campaign.name, "new campaign state initialised");
            recs
        }
        (Some(c), false) => {
            if c.fingerprint != fp {
                return Err(state_err(
                    &cfg.state_dir,
                    format!(
                        "belongs to campaign `{}` with a different job set (seed, regions, realisations, objects or variants changed); use a new state directory",
                        c.name
                    ),
                ));
            }
            let mut recs = store.jobs().map_err(corrupt)?;
            let results = store.results().map_err(corrupt)?;
            let keys: HashSet<JobKey> = rc.job_keys().into_iter().collect();
            if recs.len() != keys.len() || recs.iter().any(|r| !keys.contains(&r.key())) {
                return Err(state_err(
                    &cfg.state_dir,
                    "job table does not match the campaign; restart with --rebuild-state",
                ));
            }
            // The result index is authoritative for Done; its files are verified (and
            // orphans reconciled) once the book is built, below.
            let done: HashSet<JobKey> = results.iter().map(|r| r.key()).collect();
            let mut fixed = Vec::new();
            for rec in &mut recs {
                if done.contains(&rec.key()) && rec.state != JobState::Done {
                    rec.state = JobState::Done;
                    fixed.push(rec.clone());
                }
            }
            store.put_jobs(&fixed)?;
            tracing::info!(
                jobs = recs.len(),
                done = done.len(),
                "resumed campaign state"
            );
            recs
        }
    };
    let mut records = records;
    if cfg.adopt {
        crate::batch::adopt(&*store, rc, &rows_dir, &mut records)?;
    }
    let mut book = JobBook::from_records(records, policy);
    if resumed {
        let r = reconcile::reconcile(rc, &rows_dir, &*store, &mut book)?;
        if r != reconcile::Reconciled::default() {
            tracing::warn!(
                requeued = r.requeued.len(),
                adopted = r.adopted.len(),
                orphaned = r.orphaned,
                "row files reconciled with the result index"
            );
        }
    }
    // The commit log export and report read: exactly the result index, after reconciling.
    let committed: Vec<String> = store.results()?.into_iter().map(|r| r.file).collect();
    rowfile::write_commit_log(&rows_dir, &committed)
        .map_err(|e| state_err(&rows_dir, format!("cannot write the commit log: {e}")))?;
    let grace_ms = (rc.campaign.lease.restart_grace_s * 1000.0).max(policy.ttl_ms as f64) as i64;
    let graced = book.grant_restart_grace(crate::grpc::now_ms(), grace_ms);
    if !graced.is_empty() {
        tracing::info!(
            leases = graced.len(),
            grace_s = grace_ms as f64 / 1000.0,
            "outstanding leases given a restart grace period"
        );
    }
    store.put_jobs(&graced)?;
    store.flush()?;
    Ok((store, book))
}

#[cfg(test)]
mod fault_tests;
#[cfg(test)]
mod tests;
