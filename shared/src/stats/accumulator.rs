//! The exact, incremental estimator: per-object storage, point estimate, multinomial bootstrap.

use super::{BiasSummary, DEFAULT_STEP, NSUM, Stat, Sums, put_stat, replicate_std, stat_from_sums};
use crate::error::{Error, Result};
use crate::rng::{Purpose, SfRng};
use crate::row::{MetacalType, ShapeRow};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Count arrays per pass over the unit sums (replicates per batch when paired).
pub const BATCH: usize = 8;

/// How the bootstrap draws resampling units across the four realisations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Resampling {
    /// One draw of units per replicate, used in all four realisations (keeps the pairing; default).
    #[default]
    Paired,
    /// Each realisation resampled on its own (the paper's `des_analysis.py` convention;
    /// conservative, because it ignores the noise shared between realisations). Unlike that
    /// script, the response is still recomputed in every replicate.
    Independent,
}

/// Values kept per object and realisation: `[g1, g2, Δ11, Δ22, Δ12, Δ21]` of the row, with
/// `Δ11 = g1[1p] − g1[1m]`, `Δ22 = g2[2p] − g2[2m]`, `Δ12 = g1[2p] − g1[2m]`,
/// `Δ21 = g2[1p] − g2[1m]` (not divided by `2·step`).
pub(crate) type RowVals = [f64; 6];

#[derive(Clone, Debug, Default)]
struct ObjEntry {
    vals: [RowVals; 4],
    /// Bit s set once realisation s has been added.
    seen: u8,
    /// Flagged (or non-finite) in some realisation: dropped from all.
    flagged: bool,
    /// Row had `ring_twin` set: this object (2k+1) shares a resampling unit with object 2k.
    twin: bool,
}

impl ObjEntry {
    fn kept(&self) -> bool {
        self.seen == 0xF && !self.flagged
    }
}

/// Extracts the stored values of a row, or `None` when it is flagged or non-finite.
pub(crate) fn row_values(row: &ShapeRow) -> Option<RowVals> {
    if row.flags() != 0 {
        return None;
    }
    let g = |t: MetacalType, i: usize| row.get(t).g[i];
    let v = [
        g(MetacalType::NoShear, 0),
        g(MetacalType::NoShear, 1),
        g(MetacalType::P1, 0) - g(MetacalType::M1, 0),
        g(MetacalType::P2, 1) - g(MetacalType::M2, 1),
        g(MetacalType::P2, 0) - g(MetacalType::M2, 0),
        g(MetacalType::P1, 1) - g(MetacalType::M1, 1),
    ];
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// The resampling-unit key of an object: ring twin 2k+1 joins unit (region, 2k).
pub(crate) fn unit_key(region: u64, object: u32, twin: bool) -> (u64, u32) {
    if twin && object > 0 {
        (region, object - 1)
    } else {
        (region, object)
    }
}

/// Incremental estimator of one variant: fold rows in as jobs commit (one job at a time, any
/// order, any realisation), estimate at any time.
///
/// Memory: about 220 bytes per object (six f64 per realisation plus the key), kept in a
/// `BTreeMap` so every sum runs in (region, object) order and the result is bit-for-bit
/// independent of the order rows arrived in. A row added twice for the same (region, object,
/// realisation) replaces the first; deduplicating jobs is the coordinator's business.
#[derive(Clone, Debug, Default)]
pub struct BiasAccumulator {
    shear: f64,
    step: f64,
    resampling: Resampling,
    objects: BTreeMap<(u64, u32), ObjEntry>,
    rejected_rows: u64,
}

impl BiasAccumulator {
    /// An empty accumulator for applied shear magnitude `shear`, metacal step 0.01, paired
    /// resampling.
    pub fn new(shear: f64) -> Self {
        Self::with_step(shear, DEFAULT_STEP)
    }

    /// An empty accumulator with an explicit metacal step (the `step` of `MeasureConfig`).
    pub fn with_step(shear: f64, step: f64) -> Self {
        Self {
            shear,
            step,
            resampling: Resampling::Paired,
            objects: BTreeMap::new(),
            rejected_rows: 0,
        }
    }

    /// Sets the resampling used by [`bootstrap`](Self::bootstrap).
    pub fn with_resampling(mut self, resampling: Resampling) -> Self {
        self.resampling = resampling;
        self
    }

    /// The applied shear magnitude.
    pub fn shear(&self) -> f64 {
        self.shear
    }

    /// The metacal step.
    pub fn step(&self) -> f64 {
        self.step
    }

    /// Objects tracked (kept, flagged or incomplete).
    pub fn len(&self) -> usize {
        self.objects.len()
    }

    /// Whether no row was added.
    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// Rows ignored because their realisation index was not in 0..4.
    pub fn rejected_rows(&self) -> u64 {
        self.rejected_rows
    }

    /// Folds in one row (any realisation, any order). A flagged row, or one with a non-finite
    /// shape, drops the object from all four realisations.
    pub fn add(&mut self, row: &ShapeRow) {
        let s = row.realisation as usize;
        if s >= 4 {
            self.rejected_rows += 1;
            return;
        }
        let e = self.objects.entry((row.region, row.object)).or_default();
        e.seen |= 1 << s;
        e.twin |= row.ring_twin;
        match row_values(row) {
            Some(v) => e.vals[s] = v,
            None => {
                e.flagged = true;
                e.vals[s] = [0.0; 6];
            }
        }
    }

    /// Merges another accumulator (e.g. one built from a different set of jobs).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] when the shear or step differ.
    pub fn merge(&mut self, other: &BiasAccumulator) -> Result<()> {
        if self.shear.to_bits() != other.shear.to_bits()
            || self.step.to_bits() != other.step.to_bits()
        {
            return Err(Error::InvalidInput(format!(
                "merging accumulators with shear/step {}/{} and {}/{}",
                self.shear, self.step, other.shear, other.step
            )));
        }
        for (k, o) in &other.objects {
            let e = self.objects.entry(*k).or_default();
            for s in 0..4 {
                if o.seen & (1 << s) != 0 {
                    e.vals[s] = o.vals[s];
                }
            }
            e.seen |= o.seen;
            e.flagged |= o.flagged;
            e.twin |= o.twin;
        }
        self.rejected_rows += other.rejected_rows;
        Ok(())
    }

    /// Counts (kept, flagged, incomplete) and the totals of the kept objects, plus the
    /// off-diagonal response sums `[ΣΔ12, ΣΔ21]` per realisation.
    fn totals(&self) -> (BiasSummary, Sums, [[f64; 2]; 4]) {
        let mut sum = BiasSummary::default();
        let mut tot = [0.0; NSUM];
        let mut off = [[0.0; 2]; 4];
        let mut last_unit = None;
        for (&(region, object), e) in &self.objects {
            if e.flagged {
                sum.n_flagged += 1;
                continue;
            }
            if !e.kept() {
                sum.n_incomplete += 1;
                continue;
            }
            sum.n_objects += 1;
            let u = unit_key(region, object, e.twin);
            if last_unit != Some(u) {
                sum.n_units += 1;
                last_unit = Some(u);
            }
            for s in 0..4 {
                let v = &e.vals[s];
                for k in 0..4 {
                    tot[4 * s + k] += v[k];
                }
                off[s][0] += v[4];
                off[s][1] += v[5];
            }
        }
        (sum, tot, off)
    }

    /// Point estimate without errors (cheap: one pass over the objects, no allocation).
    /// `None` when no object is kept or a response sum is zero.
    pub fn estimate(&self) -> Option<BiasSummary> {
        let (mut sum, tot, off) = self.totals();
        if sum.n_objects == 0 {
            return None;
        }
        let st = stat_from_sums(&tot, self.shear, self.step)?;
        put_stat(&mut sum, &st, false);
        let norm = 1.0 / (4.0 * sum.n_objects as f64 * 2.0 * self.step);
        sum.r11 = (0..4).map(|s| tot[4 * s + 2]).sum::<f64>() * norm;
        sum.r22 = (0..4).map(|s| tot[4 * s + 3]).sum::<f64>() * norm;
        sum.r12 = off.iter().map(|o| o[0]).sum::<f64>() * norm;
        sum.r21 = off.iter().map(|o| o[1]).sum::<f64>() * norm;
        Some(sum)
    }

    /// The kept objects (unflagged in all four realisations) in (region, object) order: key,
    /// ring-twin flag and the stored values per realisation (for [`super::paired`]).
    pub(crate) fn kept_objects(&self) -> impl Iterator<Item = ((u64, u32), bool, &[RowVals; 4])> {
        self.objects
            .iter()
            .filter(|(_, e)| e.kept())
            .map(|(k, e)| (*k, e.twin, &e.vals))
    }

    /// Per-unit sums of the kept objects, in (region, unit) order (ring twins summed together).
    fn unit_sums(&self) -> Vec<Sums> {
        let mut units: Vec<Sums> = Vec::new();
        let mut last_unit = None;
        for (&(region, object), e) in &self.objects {
            if !e.kept() {
                continue;
            }
            let u = unit_key(region, object, e.twin);
            if last_unit != Some(u) {
                units.push([0.0; NSUM]);
                last_unit = Some(u);
            }
            let acc = units.last_mut().expect("pushed above");
            for s in 0..4 {
                for k in 0..4 {
                    acc[4 * s + k] += e.vals[s][k];
                }
            }
        }
        units
    }

    /// Full bootstrap with `n` replicates and a seed, using the accumulator's [`Resampling`]
    /// (paired by default). `None` when no object is kept or fewer than two replicates gave a
    /// statistic.
    pub fn bootstrap(&self, n: usize, seed: u64) -> Option<BiasSummary> {
        self.bootstrap_with(n, seed, self.resampling)
    }

    /// Full bootstrap with an explicit resampling scheme.
    ///
    /// Replicate b draws `U` units with replacement (U = number of kept units) from
    /// `SfRng::for_key(seed, Purpose::Bootstrap, &[b])` (paired) or, per realisation s, from
    /// `&[b, s + 1]` (independent), recomputes the responses and the statistics from the
    /// resampled sums. Replicates run in batches of `BATCH` (`BATCH/4` when independent;
    /// one pass over the unit sums serves a whole batch, which keeps the memory traffic down)
    /// in parallel with rayon; each replicate sums its units in order, so the result does not
    /// depend on the thread count or the batching. Cost: O(n·U) time; memory 128 bytes per
    /// unit plus `4·BATCH` bytes per unit for each running batch. Measured with
    /// `timing_bootstrap_1e6`: 10⁶ units, 200 paired replicates, 3.6–7.7 s on 2 shared cores
    /// (independent: 4× the draws, ≈ 18 s).
    pub fn bootstrap_with(
        &self,
        n: usize,
        seed: u64,
        resampling: Resampling,
    ) -> Option<BiasSummary> {
        let mut sum = self.estimate()?;
        let units = self.unit_sums();
        let nu = units.len();
        let (shear, step) = (self.shear, self.step);
        let ns = match resampling {
            Resampling::Paired => 1,
            Resampling::Independent => 4,
        };
        // BATCH count arrays per batch: BATCH replicates paired, BATCH/4 independent.
        let per = (BATCH / ns).max(1);
        let batches: Vec<std::ops::Range<usize>> = (0..n)
            .step_by(per)
            .map(|b0| b0..(b0 + per).min(n))
            .collect();
        let reps: Vec<Option<Stat>> = batches
            .into_par_iter()
            .flat_map_iter(|range| {
                let nb = range.len();
                // counts[j·ns + s][u]: draws of unit u in replicate range.start + j (realisation
                // s when independent). Each array is filled on its own so its random increments
                // stay in cache; the pass below then streams the units once for the batch.
                let mut counts = vec![vec![0u32; nu]; nb * ns];
                for (j, b) in range.clone().enumerate() {
                    for s in 0..ns {
                        let key: &[u64] = match resampling {
                            Resampling::Paired => &[b as u64],
                            Resampling::Independent => &[b as u64, s as u64 + 1],
                        };
                        let mut rng = SfRng::for_key(seed, Purpose::Bootstrap, key);
                        let c = &mut counts[j * ns + s];
                        for _ in 0..nu {
                            c[rng.below(nu as u64) as usize] += 1;
                        }
                    }
                }
                let mut tots = vec![[0.0; NSUM]; nb];
                for (u, vals) in units.iter().enumerate() {
                    for (j, tot) in tots.iter_mut().enumerate() {
                        if ns == 1 {
                            let c = counts[j][u];
                            if c != 0 {
                                let w = c as f64;
                                for k in 0..NSUM {
                                    tot[k] += w * vals[k];
                                }
                            }
                        } else {
                            for s in 0..4 {
                                let c = counts[j * 4 + s][u];
                                if c != 0 {
                                    let w = c as f64;
                                    for k in 4 * s..4 * s + 4 {
                                        tot[k] += w * vals[k];
                                    }
                                }
                            }
                        }
                    }
                }
                tots.into_iter()
                    .map(move |t| stat_from_sums(&t, shear, step))
            })
            .collect();
        let err = replicate_std(&reps)?;
        put_stat(&mut sum, &err, true);
        sum.n_replicates = reps.iter().flatten().count() as u64;
        Some(sum)
    }
}
