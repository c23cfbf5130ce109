//! Restart reconciliation of the row files with the result index (issue 17, defects 6 and 8).
//!
//! * Every indexed row file is verified in full (header CRC, length, row digest) and compared
//!   with its index entry. A missing or corrupt file is moved to `rows/rejected/` and its job
//!   runs again ([`JobBook::requeue_lost_result`]); the coordinator starts instead of refusing.
//! * A final-named row file that the index does not know (an *orphan*: the coordinator died
//!   between the rename and the state transaction) is adopted when it verifies, belongs to
//!   this campaign and its job is still pending or leased (the rows passed every upload check
//!   before the rename, and jobs are deterministic); any other orphan is moved to
//!   `rows/orphaned/`. Afterwards the rows directory holds exactly the indexed files, which is
//!   what `export` and `report` read.

use crate::book::{JobBook, JobState};
use crate::campaign::ResolvedCampaign;
use crate::error::Result;
use crate::rowfile::{self, RowFileHeader};
use crate::store::{JobStore, ResultEntry};
use shearfarm_proto::JobKey;
use std::collections::HashMap;
use std::path::Path;

/// Moves `path` into `<rows_dir>/<sub>/` (created), keeping its name plus a time suffix so
/// that repeated rejections of one job do not overwrite each other. Best effort: a file that
/// cannot be moved is logged (and left where it is).
pub fn move_aside(rows_dir: &Path, path: &Path, sub: &str) {
    if !path.exists() {
        return;
    }
    let dest = rows_dir.join(sub);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let to = dest.join(format!("{name}.{}", crate::grpc::now_ms()));
    let res = std::fs::create_dir_all(&dest).and_then(|()| std::fs::rename(path, &to));
    match res {
        Ok(()) => {
            tracing::warn!(file = %path.display(), to = %to.display(), "row file moved aside")
        }
        Err(e) => {
            tracing::error!(file = %path.display(), cause = %e, "could not move the row file aside")
        }
    }
}

/// Why a verified header does not belong to job `key` of this campaign (`None`: it does).
pub fn mismatch(rc: &ResolvedCampaign, key: JobKey, h: &RowFileHeader) -> Option<String> {
    if h.key != key {
        return Some(format!("header names job {}", h.key));
    }
    if h.campaign_seed != rc.campaign.seed {
        return Some(format!(
            "campaign seed {} (this campaign: {})",
            h.campaign_seed, rc.campaign.seed
        ));
    }
    if h.count != rc.rows_per_job() {
        return Some(format!(
            "{} rows (the job has {})",
            h.count,
            rc.rows_per_job()
        ));
    }
    None
}

/// What [`reconcile`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Reconciled {
    /// Committed jobs whose files were missing or corrupt, now requeued (or failed).
    pub requeued: Vec<JobKey>,
    /// Orphan files adopted as commits.
    pub adopted: Vec<JobKey>,
    /// Orphan files moved to `rows/orphaned/`.
    pub orphaned: usize,
}

/// Verifies the indexed row files and reconciles orphans (see the module docs); updates the
/// book and the store.
pub fn reconcile(
    rc: &ResolvedCampaign,
    rows_dir: &Path,
    store: &dyn JobStore,
    book: &mut JobBook,
) -> Result<Reconciled> {
    let mut out = Reconciled::default();
    let results = store.results()?;
    let indexed: HashMap<String, ResultEntry> = results
        .iter()
        .map(|r| (r.file.clone(), r.clone()))
        .collect();
    for r in &results {
        let path = rows_dir.join(&r.file);
        let problem = match rowfile::verify(&path) {
            Err(e) => Some(e.to_string()),
            Ok(h) if h.digest != r.digest || h.count != r.rows => Some(format!(
                "{}: digest {:08x} and {} rows, the result index says {:08x} and {}",
                path.display(),
                h.digest,
                h.count,
                r.digest,
                r.rows
            )),
            Ok(h) => mismatch(rc, r.key(), &h).map(|m| format!("{}: {m}", path.display())),
        };
        let Some(reason) = problem else { continue };
        move_aside(rows_dir, &path, "rejected");
        if book.get(r.key()).map(|j| j.state) != Some(JobState::Done) {
            continue;
        }
        let rec = book.requeue_lost_result(r.key(), &reason)?;
        store.uncommit(&rec)?;
        tracing::error!(job = %r.key(), cause = %reason, state = ?rec.state, "committed row file is missing or corrupt: the job runs again");
        out.requeued.push(r.key());
    }
    for path in rowfile::list(rows_dir)? {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if indexed.contains_key(&name) {
            continue;
        }
        match adoptable(rc, &path, &name, book) {
            Ok(h) => {
                let key = h.key;
                let mut rec = book.get(key).expect("checked").clone();
                rec.state = JobState::Done;
                rec.rows = h.count;
                let entry = ResultEntry {
                    region: key.region,
                    realisation: key.realisation,
                    attempt: h.attempt,
                    epoch: h.epoch,
                    rows: h.count,
                    digest: h.digest,
                    file: name.clone(),
                    committed_ms: crate::grpc::now_ms(),
                };
                store.commit(&rec, &entry)?;
                book.adopt_done(key, h.count)?;
                tracing::warn!(job = %key, file = %path.display(), "row file not in the result index (crash during its commit) verified and adopted");
                out.adopted.push(key);
            }
            Err(why) => {
                tracing::warn!(file = %path.display(), reason = %why, "row file not in the result index: moved to rows/orphaned");
                move_aside(rows_dir, &path, "orphaned");
                out.orphaned += 1;
            }
        }
    }
    Ok(out)
}

fn adoptable(
    rc: &ResolvedCampaign,
    path: &Path,
    name: &str,
    book: &JobBook,
) -> std::result::Result<RowFileHeader, String> {
    let h = rowfile::verify(path).map_err(|e| e.to_string())?;
    if name != rowfile::file_name(h.key) {
        return Err(format!(
            "file name does not match its header (job {})",
            h.key
        ));
    }
    if let Some(m) = mismatch(rc, h.key, &h) {
        return Err(m);
    }
    match book.get(h.key).map(|r| r.state) {
        Some(JobState::Pending | JobState::Leased) => Ok(h),
        Some(s) => Err(format!("its job is {s:?}")),
        None => Err(format!("job {} is not part of this campaign", h.key)),
    }
}
