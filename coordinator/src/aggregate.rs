//! Running aggregation: each committed job's rows are folded exactly once into one
//! [`BiasAccumulator`] per variant.
//!
//! Exactly once: the aggregator remembers the jobs it folded, and a job is folded from its
//! committed row file (read whole: memory is bounded by one job's rows, never the campaign's).
//! After a restart every committed job is folded again from the result index.
//!
//! Live errors: each variant also keeps a [`PoissonBootstrap`] (`output.live_replicates`
//! replicates; weights hashed from the object id, so the pairing across realisations holds and
//! the cost is O(replicates) per row and O(replicates) memory). Progress reports its point
//! estimate ± error on every request; the final summary uses the exact paired bootstrap
//! ([`BiasAccumulator::bootstrap`], `output.bootstrap_replicates`).

use crate::error::RowFileError;
use crate::rowfile;
use shearfarm::job::VariantSpec;
use shearfarm::row::ShapeRow;
use shearfarm::stats::{BiasAccumulator, BiasSummary, PoissonBootstrap};
use shearfarm_proto::JobKey;
use std::collections::HashSet;
use std::path::Path;

/// One variant's accumulators.
#[derive(Clone, Debug)]
pub struct VariantAgg {
    /// Variant name.
    pub name: String,
    /// Applied shear magnitude.
    pub shear: f64,
    /// Exact estimator (all rows kept, paired bootstrap at the end).
    pub acc: BiasAccumulator,
    /// Poisson bootstrap for the live error.
    pub live: PoissonBootstrap,
    /// Rows folded.
    pub rows: u64,
}

/// Per-variant accumulators and the set of folded jobs.
#[derive(Clone, Debug)]
pub struct Aggregator {
    /// Variants in index order.
    pub variants: Vec<VariantAgg>,
    folded: HashSet<JobKey>,
}

impl Aggregator {
    /// Empty accumulators for the campaign's variants; the live Poisson bootstrap uses
    /// `live_replicates` replicates and `live_seed`.
    pub fn new(variants: &[VariantSpec], live_replicates: usize, live_seed: u64) -> Self {
        Aggregator {
            variants: variants
                .iter()
                .map(|v| {
                    let (g, step) = (v.sim.shear, v.measure.step());
                    VariantAgg {
                        name: v.name.clone(),
                        shear: g,
                        acc: BiasAccumulator::with_step(g, step),
                        live: PoissonBootstrap::with_step(g, step, live_replicates, live_seed),
                        rows: 0,
                    }
                })
                .collect(),
            folded: HashSet::new(),
        }
    }

    /// Live estimates (point estimate ± Poisson-bootstrap error) per variant; cheap.
    pub fn live(&self) -> Vec<Option<BiasSummary>> {
        self.variants
            .iter()
            .map(|v| if v.rows == 0 { None } else { v.live.summary() })
            .collect()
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
                v.live.add_row(r);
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

/// Point estimates with `replicates`-replicate exact paired-bootstrap errors (fewer than 2
/// replicates: point estimates, errors 0), per variant.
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
