//! Aggregation: a constant-memory live estimate while jobs commit, and the final estimate read
//! back from the committed row files.
//!
//! **Live.** Each committed job's rows are folded exactly once into one [`PoissonBootstrap`] per
//! variant (`output.live_replicates` replicates; weights hashed from the object id, so the
//! pairing across realisations holds), **one complete region at a time**: a job's rows are held
//! until all four realisations of its region are in, and then the region's objects are added
//! whole ([`PoissonBootstrap::add_object`], the estimator's all-four rule), so the live m ± σ
//! never mixes realisations of an incomplete region (which made it jump by more than its error
//! as jobs arrived) and rests on the objects of the complete regions only
//! ([`Aggregator::regions_complete`]). A committed job of an incomplete region is remembered by
//! its row file ([`Aggregator::fold_committed`]), not its rows: when the region's last
//! realisation arrives, the others are read back from their files
//! ([`Aggregator::files_completing`]). So the memory is O(replicates) per variant plus one
//! region's rows while it is added, whatever the number of regions in flight (1000 workers
//! with 11 variants hold about 250 partial regions of up to 33,000 rows each, which would be
//! gigabytes held; ARCHITECTURE "Scale"). Exactly once: the aggregator remembers the jobs it
//! folded (O(jobs)); after a restart every committed job is folded again from the result index.
//!
//! **Notes.** A job all of whose rows are flagged gets a one-line note (the flag bits common to
//! its rows and, for input problems, what to do; [`shearfarm::job_meds::FlagTally`]) that
//! `jobs` and `status` show, e.g. for a `[source] kind = "meds"` campaign over coadd-only files.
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
//!
//! **Paired.** The same pass gives every variant's Δm1, Δm2, Δc1, Δc2 against the campaign's
//! reference variant ([`FinalSettings::paired_reference`]) with joint-bootstrap errors, by the
//! same estimator ([`paired`]).

use crate::error::RowFileError;
use crate::rowfile;
use shearfarm::job::VariantSpec;
use shearfarm::row::ShapeRow;
use shearfarm::stats::{BiasAccumulator, BiasSummary, PoissonBootstrap};
use shearfarm_proto::JobKey;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

pub mod paired;
pub use paired::PairedEstimate;

/// Which estimator the final summary uses (defined with the campaign model).
pub use shearfarm::campaign::FinalEstimator;

/// The rows of several committed row files (those [`Aggregator::files_completing`] names), or
/// the first file that cannot be read and why.
pub fn read_rows(files: &[(JobKey, PathBuf)]) -> Result<Vec<ShapeRow>, (JobKey, RowFileError)> {
    let mut rows = Vec::new();
    for (k, p) in files {
        rows.extend(rowfile::read_all(p).map_err(|e| (*k, e))?.1);
    }
    Ok(rows)
}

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

/// The folded realisations of an incomplete region.
#[derive(Clone, Debug, Default)]
struct Partial {
    /// Bit r: realisation r folded.
    mask: u8,
    /// Rows given by [`Aggregator::fold`] (held in memory).
    held: Vec<ShapeRow>,
    /// Row files of the realisations given by [`Aggregator::fold_committed`] (read back when
    /// the region completes).
    files: Vec<(JobKey, PathBuf)>,
}

/// Per-variant live accumulators and the set of folded jobs.
#[derive(Clone, Debug)]
pub struct Aggregator {
    /// Variants in index order.
    pub variants: Vec<VariantAgg>,
    folded: HashSet<JobKey>,
    /// Regions with one to three realisations folded: which, and where their rows are.
    partial: HashMap<u64, Partial>,
    regions_complete: u64,
    notes: BTreeMap<JobKey, String>,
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
            partial: HashMap::new(),
            regions_complete: 0,
            notes: BTreeMap::new(),
        }
    }

    /// Regions whose four realisations are all folded (the live estimate's regions).
    pub fn regions_complete(&self) -> u64 {
        self.regions_complete
    }

    /// The note of a job all of whose rows were flagged (see the module docs).
    pub fn note(&self, key: JobKey) -> Option<&str> {
        self.notes.get(&key).map(String::as_str)
    }

    /// Every job note, in key order.
    pub fn notes(&self) -> &BTreeMap<JobKey, String> {
        &self.notes
    }

    /// Live estimates (point estimate ± Poisson-bootstrap error) per variant over the complete
    /// regions only (`n_objects`: the objects it rests on); cheap.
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
    /// The rows reach the live estimate when the fourth realisation of the region is folded
    /// (module docs). Rows of an unknown variant index or realisation are ignored (uploads are
    /// validated before commit).
    ///
    /// The rows of an incomplete region are held in memory until it completes;
    /// [`fold_committed`](Self::fold_committed) holds only the file.
    pub fn fold(&mut self, key: JobKey, rows: &[ShapeRow]) -> bool {
        self.fold_inner(key, rows, None, Vec::new())
    }

    /// The committed row files of the other realisations of `key`'s region, when folding `key`
    /// completes the region (empty otherwise): read them (outside any lock) and pass their
    /// rows to [`fold_committed`](Self::fold_committed).
    pub fn files_completing(&self, key: JobKey) -> Vec<(JobKey, PathBuf)> {
        if key.realisation >= 4 || self.has(key) {
            return Vec::new();
        }
        match self.partial.get(&key.region) {
            Some(p) if p.mask | (1 << key.realisation) == 0xF => p.files.clone(),
            _ => Vec::new(),
        }
    }

    /// As [`fold`](Self::fold), for a job whose rows are in the committed row file `path`: if
    /// its region is incomplete only the path is kept. `others` are the rows of the files
    /// [`files_completing`](Self::files_completing) named (`None` if one could not be read:
    /// the job is folded, but its region stays out of the live estimate).
    pub fn fold_committed(
        &mut self,
        key: JobKey,
        path: &Path,
        rows: &[ShapeRow],
        others: Option<Vec<ShapeRow>>,
    ) -> bool {
        let others = match others {
            Some(o) => o,
            None if self.files_completing(key).is_empty() => Vec::new(),
            None => {
                // Folded without the live region: drop its partial entry.
                if !self.folded.insert(key) {
                    return false;
                }
                self.partial.remove(&key.region);
                return true;
            }
        };
        self.fold_inner(key, rows, Some(path), others)
    }

    fn fold_inner(
        &mut self,
        key: JobKey,
        rows: &[ShapeRow],
        path: Option<&Path>,
        others: Vec<ShapeRow>,
    ) -> bool {
        if !self.folded.insert(key) {
            return false;
        }
        let mut tally = shearfarm::job_meds::FlagTally::default();
        for r in rows {
            tally.add(r.flags(), None);
        }
        if let Some(n) = tally.all_flagged_note() {
            self.notes.insert(key, n);
        }
        let nv = self.variants.len();
        let ok = |r: &&ShapeRow| (r.variant as usize) < nv && r.realisation < 4;
        for r in rows.iter().filter(ok) {
            self.variants[r.variant as usize].rows += 1;
        }
        if key.realisation >= 4 {
            return true;
        }
        let entry = self.partial.entry(key.region).or_default();
        entry.mask |= 1 << key.realisation;
        if entry.mask == 0xF {
            let p = self.partial.remove(&key.region).unwrap_or_default();
            let mut all = p.held;
            all.extend(others.into_iter().filter(|r| ok(&r)));
            all.extend(rows.iter().filter(ok).cloned());
            self.add_region(all);
        } else {
            match path {
                Some(path) => entry.files.push((key, path.to_owned())),
                None => entry.held.extend(rows.iter().filter(ok).cloned()),
            }
        }
        true
    }

    /// Adds the objects of a complete region (all four realisations) to the live bootstraps.
    fn add_region(&mut self, rows: Vec<ShapeRow>) {
        self.regions_complete += 1;
        let mut objects: BTreeMap<(u16, u32), [Option<ShapeRow>; 4]> = BTreeMap::new();
        for r in rows {
            let slot = r.realisation as usize;
            objects.entry((r.variant, r.object)).or_default()[slot] = Some(r);
        }
        for ((v, _), rows) in objects {
            if let [Some(a), Some(b), Some(c), Some(d)] = rows {
                // Cannot fail: the four rows are one object's four realisations.
                let _ = self.variants[v as usize].live.add_object(&[a, b, c, d]);
            }
        }
    }

    /// Reads a committed row file (fully checked) and folds it.
    pub fn fold_file(&mut self, key: JobKey, path: &Path) -> Result<bool, RowFileError> {
        if self.has(key) {
            return Ok(false);
        }
        let (_, rows) = rowfile::read_all(path)?;
        let others = read_rows(&self.files_completing(key)).map_err(|(_, e)| e)?;
        Ok(self.fold_committed(key, path, &rows, Some(others)))
    }

    /// Rows held in memory for incomplete regions (only those given by [`fold`](Self::fold)).
    pub fn rows_held(&self) -> usize {
        self.partial.values().map(|p| p.held.len()).sum()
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
    /// Paired differences against the reference variant, in variant order (empty with fewer
    /// than two variants).
    pub paired: Vec<PairedEstimate>,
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
    /// Reference variant of the paired differences (None: no paired differences).
    pub paired_reference: Option<usize>,
}

impl FinalSettings {
    /// The settings of a resolved campaign (its `[output]` and `paired_reference`).
    pub fn for_campaign(rc: &crate::campaign::ResolvedCampaign) -> FinalSettings {
        let c = &rc.campaign;
        FinalSettings {
            replicates: c.output.bootstrap_replicates,
            seed: c.bootstrap_seed(),
            estimator: c.output.final_estimator,
            exact_max_objects: c.output.exact_max_objects,
            objects_per_variant: rc.regions.len() as u64 * c.objects_per_region as u64,
            paired_reference: rc.paired_reference,
        }
    }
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
    let mut pois_pairs = paired::PoissonPairs::new(variants, fs.paired_reference, replicates, seed);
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
        if !exact {
            pois_pairs.fold_region(&objects);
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
    let paired = if exact {
        paired::exact(variants, fs.paired_reference, &accs, replicates, seed)
    } else {
        pois_pairs.finish()
    };
    FinalReport {
        estimates,
        unreadable,
        paired,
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
            paired_reference: None,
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

    /// The live estimate only ever covers complete regions: it is None until a region has all
    /// four realisations, then equals the whole-object Poisson estimate (same replicates and
    /// seed) of exactly the complete regions, whatever the folding order; a fourth realisation
    /// arriving moves its region in.
    #[test]
    fn live_estimate_never_includes_an_incomplete_region() {
        let d = tempfile::tempdir().unwrap();
        let (variants, keys) = write_jobs(d.path(), &[3, 5, 8], 5);
        let rows = |k: JobKey| {
            rowfile::read_all(&rowfile::path_for(d.path(), k))
                .unwrap()
                .1
        };
        let of = |region: u64| -> Vec<JobKey> {
            keys.iter()
                .copied()
                .filter(|k| k.region == region)
                .collect()
        };
        let want = |regions: &[u64]| {
            let ks: Vec<JobKey> = keys
                .iter()
                .copied()
                .filter(|k| regions.contains(&k.region))
                .collect();
            final_estimates(&variants, d.path(), &ks, settings(16, 9, 0, 15)).estimates[0]
                .0
                .clone()
                .unwrap()
        };
        let mut agg = Aggregator::new(&variants, 16, 9);
        // Interleave: three realisations of 5 and of 8 before region 3 completes.
        let (r3, r5, r8) = (of(3), of(5), of(8));
        for k in [
            r5[0], r8[2], r3[1], r5[3], r3[0], r8[0], r5[1], r3[3], r8[1],
        ] {
            assert!(agg.fold(k, &rows(k)));
            assert!(
                agg.live()[0].is_none(),
                "estimate before any region is complete"
            );
        }
        assert!(agg.fold(r3[2], &rows(r3[2])));
        assert_eq!(agg.regions_complete(), 1);
        let live = agg.live()[0].clone().unwrap();
        assert_eq!(live, want(&[3]));
        assert!(
            live.n_objects > 0 && live.n_objects <= 5,
            "{}",
            live.n_objects
        );
        assert!(live.m1_err.is_finite() && live.m1_err > 0.0);
        assert!(!agg.fold(r3[2], &rows(r3[2])), "folded twice");
        assert!(agg.fold(r8[3], &rows(r8[3])));
        assert_eq!(agg.live()[0].clone().unwrap(), want(&[3, 8]));
        assert!(agg.fold(r5[2], &rows(r5[2])));
        assert_eq!(agg.regions_complete(), 3);
        // Regions added in another order than the final's: equal up to summation order.
        let (got, all) = (agg.live()[0].clone().unwrap(), want(&[3, 5, 8]));
        assert_eq!(got.n_objects, all.n_objects);
        for (a, b) in [
            (got.m1, all.m1),
            (got.m2, all.m2),
            (got.c1, all.c1),
            (got.m1_err, all.m1_err),
        ] {
            assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
        assert!(agg.notes().is_empty(), "{:?}", agg.notes());
    }

    /// Folding committed files keeps no rows of incomplete regions in memory, rereads them when
    /// the region completes, and gives exactly the live estimate of folding the rows in memory;
    /// a file that cannot be reread keeps its region out of the live estimate, nothing else.
    #[test]
    fn folding_files_holds_no_rows_and_matches_folding_rows() {
        let d = tempfile::tempdir().unwrap();
        let (variants, keys) = write_jobs(d.path(), &[3, 5, 8], 5);
        let path = |k: JobKey| rowfile::path_for(d.path(), k);
        let order: Vec<JobKey> = [7, 0, 9, 3, 1, 11, 4, 2, 10, 5, 8, 6]
            .iter()
            .map(|&i| keys[i])
            .collect();
        let mut mem = Aggregator::new(&variants, 16, 9);
        let mut files = Aggregator::new(&variants, 16, 9);
        for &k in &order {
            assert!(mem.fold(k, &rowfile::read_all(&path(k)).unwrap().1));
            assert!(files.fold_file(k, &path(k)).unwrap());
            assert_eq!(files.rows_held(), 0, "rows held after {k}");
            assert_eq!(files.regions_complete(), mem.regions_complete());
            assert_eq!(files.live(), mem.live(), "after {k}");
        }
        assert!(mem.rows_held() == 0 && files.regions_complete() == 3);
        assert!(
            !files.fold_file(order[0], &path(order[0])).unwrap(),
            "folded twice"
        );

        // Region 5's first three files in; one of them vanishes before the fourth arrives.
        let mut agg = Aggregator::new(&variants, 16, 9);
        let r5: Vec<JobKey> = keys.iter().copied().filter(|k| k.region == 5).collect();
        for &k in &r5[..3] {
            assert!(agg.files_completing(k).is_empty());
            let rows = rowfile::read_all(&path(k)).unwrap().1;
            assert!(agg.fold_committed(k, &path(k), &rows, None));
        }
        assert_eq!(agg.files_completing(r5[3]).len(), 3);
        let rows = rowfile::read_all(&path(r5[3])).unwrap().1;
        assert!(agg.fold_committed(r5[3], &path(r5[3]), &rows, None));
        assert_eq!(agg.jobs_folded(), 4);
        assert_eq!(agg.regions_complete(), 0, "an unreadable region stays out");
        assert!(agg.live()[0].is_none());
    }

    /// A job whose rows are all flagged for one reason gets a note naming the flags and the fix.
    #[test]
    fn all_flagged_job_gets_a_note() {
        use shearfarm::row::flags::{BAD_INPUT, NO_EPOCH_CUTOUTS};
        let s = spec(4, 0, 3);
        let key = JobKey {
            region: 4,
            realisation: 0,
        };
        let flagged: Vec<ShapeRow> = (0..3)
            .map(|o| {
                let mut r = measure_object(&s, 0, o);
                for m in &mut r.mcal {
                    m.flags = BAD_INPUT | NO_EPOCH_CUTOUTS;
                }
                r
            })
            .collect();
        let mut agg = Aggregator::new(&s.variants, 4, 1);
        agg.fold(key, &flagged);
        let n = agg.note(key).unwrap();
        assert!(
            n.contains("all 3 objects flagged BAD_INPUT|NO_EPOCH_CUTOUTS")
                && n.contains("use_coadd"),
            "{n}"
        );
        let mut mixed = flagged.clone();
        mixed[1] = measure_object(&s, 0, 1);
        let other = JobKey {
            region: 4,
            realisation: 1,
        };
        agg.fold(other, &mixed);
        assert_eq!(agg.note(other), None);
    }

    #[test]
    fn auto_threshold() {
        assert!(FinalEstimator::Auto.use_exact(10, 10));
        assert!(!FinalEstimator::Auto.use_exact(11, 10));
        assert!(FinalEstimator::Exact.use_exact(u64::MAX, 0));
        assert!(!FinalEstimator::Poisson.use_exact(0, 10));
    }
}
