//! Running aggregation: each committed job's rows are folded exactly once into one
//! [`BiasAccumulator`] per variant.
//!
//! Exactly once: the aggregator remembers the jobs it folded, and a job is folded from its
//! committed row file (read whole: memory is bounded by one job's rows, never the campaign's).
//! After a restart every committed job is folded again from the result index.
//!
//! Live errors: [`Aggregator::live`] holds the latest point estimate (`estimate()`) and a cheap
//! error from `bootstrap(live_replicates, seed)` recomputed on a timer off the lock (see
//! `grpc::spawn_live_estimator`); the final summary uses the full bootstrap.

use crate::error::RowFileError;
use crate::rowfile;
use shearfarm::job::VariantSpec;
use shearfarm::row::ShapeRow;
use shearfarm::stats::{BiasAccumulator, BiasSummary};
use shearfarm_proto::JobKey;
use std::collections::HashSet;
use std::path::Path;

/// One variant's accumulator.
#[derive(Clone, Debug)]
pub struct VariantAgg {
    /// Variant name.
    pub name: String,
    /// Applied shear magnitude.
    pub shear: f64,
    /// Accumulated rows.
    pub acc: BiasAccumulator,
    /// Rows folded.
    pub rows: u64,
}

/// The latest live estimate of one variant.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LiveEstimate {
    /// Point estimate with cheap errors (errors 0 when `live_replicates` is 0); None when too
    /// few objects.
    pub summary: Option<BiasSummary>,
    /// Jobs folded when it was computed.
    pub jobs_folded: usize,
}

/// Per-variant accumulators and the set of folded jobs.
#[derive(Clone, Debug)]
pub struct Aggregator {
    /// Variants in index order.
    pub variants: Vec<VariantAgg>,
    folded: HashSet<JobKey>,
    /// Latest live estimates (same order as `variants`).
    pub live: Vec<LiveEstimate>,
}

impl Aggregator {
    /// Empty accumulators for the campaign's variants.
    pub fn new(variants: &[VariantSpec]) -> Self {
        Aggregator {
            variants: variants
                .iter()
                .map(|v| VariantAgg {
                    name: v.name.clone(),
                    shear: v.sim.shear,
                    acc: BiasAccumulator::new(v.sim.shear),
                    rows: 0,
                })
                .collect(),
            folded: HashSet::new(),
            live: vec![LiveEstimate::default(); variants.len()],
        }
    }

    /// Whether a job was folded.
    pub fn has(&self, key: JobKey) -> bool {
        self.folded.contains(&key)
    }

    /// Jobs folded.
    pub fn jobs_folded(&self) -> usize {
        self.folded.len()
    }

    /// Folds one job's rows; returns false (and folds nothing) if the job was already folded.
    /// Rows of an unknown variant index are ignored (uploads are validated before commit).
    pub fn fold(&mut self, key: JobKey, rows: &[ShapeRow]) -> bool {
        if !self.folded.insert(key) {
            return false;
        }
        for r in rows {
            if let Some(v) = self.variants.get_mut(r.variant as usize) {
                v.acc.add(r);
                v.rows += 1;
            }
        }
        true
    }

    /// Reads a committed row file (fully checked) and folds it.
    pub fn fold_file(&mut self, key: JobKey, path: &Path) -> Result<bool, RowFileError> {
        if self.has(key) {
            return Ok(false);
        }
        let (_, rows) = rowfile::read_all(path)?;
        Ok(self.fold(key, &rows))
    }

    /// A copy of the accumulators, to run estimates without holding a lock.
    pub fn snapshot(&self) -> Vec<VariantAgg> {
        self.variants.clone()
    }
}

/// Point estimates with `replicates`-replicate bootstrap errors (0 replicates: errors from
/// nothing, i.e. 0), per variant.
pub fn estimate_all(
    variants: &[VariantAgg],
    replicates: usize,
    seed: u64,
) -> Vec<Option<BiasSummary>> {
    variants
        .iter()
        .map(|v| {
            if v.rows == 0 {
                return None;
            }
            if replicates >= 2 {
                v.acc.bootstrap(replicates, seed)
            } else {
                v.acc.estimate()
            }
        })
        .collect()
}
