//! Aggregation: a constant-memory live estimate while jobs commit, and the final estimate read
//! back from the committed row files.
//!
//! **Live.** Each committed job's rows are folded exactly once into one [`PoissonBootstrap`] per
//! variant (`output.live_replicates` replicates; weights hashed from the object id, so the
//! pairing across realisations holds). Its memory is O(replicates) per variant, whatever the
//! number of rows, so the coordinator's memory does not grow with the campaign (ARCHITECTURE
//! "Scale"). Exactly once: the aggregator remembers the jobs it folded (O(jobs)); after a
//! restart every committed job is folded again from the result index.
//!
//! **Final.** When the campaign is settled, [`final_estimates`] streams every committed row file
//! once, region by region (the four realisation files of a region together), into either
//! * the exact estimator ([`BiasAccumulator`], paired multinomial bootstrap with
//!   `output.bootstrap_replicates` replicates; about 220 bytes per object, held only while the
//!   final summary is computed), or
//! * a fresh [`PoissonBootstrap`] with `output.bootstrap_replicates` replicates fed whole
//!   objects ([`PoissonBootstrap::add_object`], so the all-four-realisations rule is exact), in
//!   O(one region) memory.
//!
//! `output.final_estimator = "auto"` (default) takes the exact estimator up to
//! `output.exact_max_objects` objects per variant (10 M ≈ 2.2 GB transient) and the Poisson
//! bootstrap above.

use crate::error::RowFileError;
use crate::rowfile;
use shearfarm::job::VariantSpec;
use shearfarm::row::ShapeRow;
use shearfarm::stats::{BiasAccumulator, BiasSummary, PoissonBootstrap};
use shearfarm_proto::JobKey;
use std::collections::{BTreeMap, HashSet};
use std::path::Path;

/// Which estimator the final summary uses (defined with the campaign model).
pub use shearfarm::campaign::FinalEstimator;

/// One variant's live accumulator.
#[derive(Clone, Debug)]
pub struct VariantAgg {
    /// Variant name.
    pub name: String,
    /// Applied shear magnitude.
    pub shear: f64,
    /// Poisson bootstrap for the live estimate and error.
    pub live: PoissonBootstrap,
    /// Rows folded.
    pub rows: u64,
}

/// Per-variant live accumulators and the set of folded jobs.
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
                .map(|v| VariantAgg {
                    name: v.name.clone(),
                    shear: v.sim.shear,
                    live: PoissonBootstrap::with_step(
                        v.sim.shear,
                        v.measure.step(),
                        live_replicates,
                        live_seed,
                    ),
                    rows: 0,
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

    /// Names and shears of the variants, in index order.
    pub fn names(&self) -> Vec<(String, f64)> {
        self.variants
            .iter()
            .map(|v| (v.name.clone(), v.shear))
            .collect()
    }
}

/// What [`final_estimates`] did.
#[derive(Debug, Default)]
pub struct FinalReport {
    /// Per variant: the estimate (None: no object survived) and whether it is exact.
    pub estimates: Vec<(Option<BiasSummary>, bool)>,
    /// Row files that could not be read (skipped; their objects are incomplete and dropped).
    pub unreadable: Vec<(JobKey, RowFileError)>,
}

/// How the final estimate is made (from `[output]` of the campaign).
#[derive(Clone, Copy, Debug)]
pub struct FinalSettings {
    /// Bootstrap replicates (< 2: point estimate only, for the exact estimator).
    pub replicates: usize,
    /// Bootstrap seed.
    pub seed: u64,
    /// Estimator choice.
    pub estimator: FinalEstimator,
    /// Largest object count per variant for which `Auto` takes the exact estimator.
    pub exact_max_objects: u64,
    /// Objects per variant in the campaign (regions × objects per region).
    pub objects_per_variant: u64,
}

/// The final estimate per variant from the committed row files of `keys` in `rows_dir`,
/// streamed region by region (see the module docs).
pub fn final_estimates(
    variants: &[VariantSpec],
    rows_dir: &Path,
    keys: &[JobKey],
    fs: FinalSettings,
) -> FinalReport {
    let (replicates, seed) = (fs.replicates, fs.seed);
    let exact = fs
        .estimator
        .use_exact(fs.objects_per_variant, fs.exact_max_objects);
    let mut by_region: BTreeMap<u64, Vec<JobKey>> = BTreeMap::new();
    for &k in keys {
        by_region.entry(k.region).or_default().push(k);
    }
    let mut accs: Vec<BiasAccumulator> = variants
        .iter()
        .map(|v| BiasAccumulator::with_step(v.sim.shear, v.measure.step()))
        .collect();
    let mut pois: Vec<PoissonBootstrap> = variants
        .iter()
        .map(|v| PoissonBootstrap::with_step(v.sim.shear, v.measure.step(), replicates, seed))
        .collect();
    let mut unreadable = Vec::new();
    for (_, mut ks) in by_region {
        ks.sort();
        // (variant, object) → the rows of the four realisations.
        let mut objects: BTreeMap<(u16, u32), [Option<ShapeRow>; 4]> = BTreeMap::new();
        for k in ks {
            let path = rowfile::path_for(rows_dir, k);
            // Verify first, so that a file failing its digest contributes nothing.
            if let Err(e) = rowfile::verify(&path) {
                unreadable.push((k, e));
                continue;
            }
            let res = rowfile::for_each_row(&path, |r| {
                if (r.variant as usize) >= variants.len() {
                    return;
                }
                if exact {
                    accs[r.variant as usize].add(&r);
                } else if (r.realisation as usize) < 4 {
                    let slot = r.realisation as usize;
                    objects.entry((r.variant, r.object)).or_default()[slot] = Some(r);
                }
            });
            if let Err(e) = res {
                unreadable.push((k, e));
            }
        }
        for ((v, _), rows) in objects {
            if let [Some(a), Some(b), Some(c), Some(d)] = rows {
                // Cannot fail: the four rows are one object's four realisations.
                let _ = pois[v as usize].add_object(&[a, b, c, d]);
            }
        }
    }
    let estimates = if exact {
        accs.iter()
            .map(|a| {
                let e = if a.is_empty() {
                    None
                } else if replicates >= 2 {
                    a.bootstrap(replicates, seed)
                } else {
                    a.estimate()
                };
                (e, true)
            })
            .collect()
    } else {
        pois.iter().map(|p| (p.summary(), false)).collect()
    };
    FinalReport {
        estimates,
        unreadable,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shearfarm::job::{JobSpec, measure_object};

    fn spec(region: u64, realisation: u8, n: u32) -> JobSpec {
        let mut sim = shearfarm::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(32);
        sim.ring = true;
        JobSpec {
            campaign_seed: 7,
            region,
            realisation,
            n_objects: n,
            variants: vec![VariantSpec {
                name: "v".into(),
                sim,
                measure: Default::default(),
            }],
            meds: None,
        }
    }

    fn settings(replicates: usize, seed: u64, max: u64, n: u64) -> FinalSettings {
        FinalSettings {
            replicates,
            seed,
            estimator: FinalEstimator::Auto,
            exact_max_objects: max,
            objects_per_variant: n,
        }
    }

    /// Writes the four realisation files of `regions` (n objects each) and returns the keys.
    fn write_jobs(dir: &Path, regions: &[u64], n: u32) -> (Vec<VariantSpec>, Vec<JobKey>) {
        let mut keys = Vec::new();
        let mut variants = Vec::new();
        for &region in regions {
            for r in 0..4u8 {
                let s = spec(region, r, n);
                let key = JobKey {
                    region,
                    realisation: r,
                };
                let mut w = rowfile::RowFileWriter::create(dir, key, 1, 1, 7).unwrap();
                for o in 0..n {
                    w.push(&measure_object(&s, 0, o)).unwrap();
                }
                w.finish().unwrap();
                keys.push(key);
                variants = s.variants.clone();
            }
        }
        (variants, keys)
    }

    /// The exact final estimate from files equals the accumulator fed the same rows in memory
    /// (bit for bit: same estimator, same seed), and the Poisson path gives the same point
    /// estimate (weights 1) with a finite error.
    #[test]
    fn final_from_files_matches_in_memory() {
        let d = tempfile::tempdir().unwrap();
        let (variants, keys) = write_jobs(d.path(), &[3, 5], 6);
        let mut acc = BiasAccumulator::with_step(0.02, variants[0].measure.step());
        for k in &keys {
            let (_, rows) = rowfile::read_all(&rowfile::path_for(d.path(), *k)).unwrap();
            rows.iter().for_each(|r| acc.add(r));
        }
        let want = acc.bootstrap(20, 11).unwrap();
        let ex = final_estimates(&variants, d.path(), &keys, settings(20, 11, 1000, 12));
        assert!(ex.unreadable.is_empty());
        let (got, exact) = ex.estimates[0].clone();
        assert!(exact);
        assert_eq!(got.unwrap(), want);
        let po = final_estimates(&variants, d.path(), &keys, settings(20, 11, 5, 12));
        let (p, exact) = po.estimates[0].clone();
        assert!(!exact);
        let p = p.unwrap();
        assert!((p.m1 - want.m1).abs() < 1e-12, "{} vs {}", p.m1, want.m1);
        assert!((p.c2 - want.c2).abs() < 1e-12);
        assert!(p.m1_err.is_finite() && p.m1_err > 0.0);
    }

    /// A corrupt file is reported and its region's objects are dropped from the Poisson
    /// estimate (all-four rule), not half-counted.
    #[test]
    fn corrupt_file_is_reported_and_skipped() {
        let d = tempfile::tempdir().unwrap();
        let (variants, keys) = write_jobs(d.path(), &[3, 5], 4);
        let bad = rowfile::path_for(d.path(), keys[1]);
        let mut bytes = std::fs::read(&bad).unwrap();
        let n = bytes.len();
        bytes[n - 10] ^= 0xFF;
        std::fs::write(&bad, bytes).unwrap();
        let all = final_estimates(&variants, d.path(), &keys, settings(10, 1, 0, 8));
        assert_eq!(all.unreadable.len(), 1);
        assert_eq!(all.unreadable[0].0, keys[1]);
        let good: Vec<JobKey> = keys.iter().copied().filter(|k| k.region == 5).collect();
        let only5 = final_estimates(&variants, d.path(), &good, settings(10, 1, 0, 8));
        let m1 = |r: &FinalReport| r.estimates[0].0.as_ref().unwrap().m1;
        assert_eq!(m1(&all), m1(&only5));
    }

    #[test]
    fn auto_threshold() {
        assert!(FinalEstimator::Auto.use_exact(10, 10));
        assert!(!FinalEstimator::Auto.use_exact(11, 10));
        assert!(FinalEstimator::Exact.use_exact(u64::MAX, 0));
        assert!(!FinalEstimator::Poisson.use_exact(0, 10));
    }
}
