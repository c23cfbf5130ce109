//! The Poisson bootstrap: O(replicates) memory, mergeable by addition, for live errors at scale.
//!
//! Replicate b gives resampling unit (region, unit) the weight `w = Poisson1(u)`, with the
//! uniform `u` hashed (SplitMix64 finaliser, defined below, so the weights never change with a
//! dependency) from `(seed, region, unit, b)`; the unit is the object, or the ring pair (2k, 2k+1)
//! keyed by 2k. The weight does not depend on the realisation, so an object carries the same
//! weight in all four and the pairing survives (farm-patterns.md §5.2). Each replicate keeps the
//! 16 weighted sums of [`super::Sums`]; since `ĝ = 2·step·Σw g / Σw Δ` is a ratio, the random
//! total weight of the Poisson bootstrap cancels. As N grows this converges to the multinomial
//! bootstrap (Hanley & MacGibbon 2006; Chamandy et al. 2012).
//!
//! Pairing caveat: [`PoissonBootstrap::add_row`] sees one row at a time, so it can only drop a
//! flagged row from its own realisation; an object flagged in one realisation but not the others
//! then contributes to the others. That is exact when flags are the same in all realisations
//! (the usual case: rendering and noise are shared) and otherwise a small approximation; feed
//! complete objects with [`PoissonBootstrap::add_object`] to apply the all-four rule exactly.

use super::accumulator::{row_values, unit_key};
use super::{BiasSummary, DEFAULT_STEP, NSUM, Stat, Sums, put_stat, replicate_std, stat_from_sums};
use crate::error::{Error, Result};
use crate::row::ShapeRow;
use serde::{Deserialize, Serialize};

#[inline]
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

const N_TABLE: usize = 19;

/// Cumulative distribution of Poisson(1): `P(K ≤ k) = e^{-1} Σ_{j≤k} 1/j!`, k = 0..19.
const POISSON1_CDF: [f64; N_TABLE] = {
    let mut cdf = [0.0; N_TABLE];
    let mut p = 1.0 / std::f64::consts::E;
    let mut acc = 0.0;
    let mut k = 0;
    while k < N_TABLE {
        acc += p;
        cdf[k] = acc;
        p /= (k + 1) as f64;
        k += 1;
    }
    cdf
};

/// A Poisson(1) deviate from a uniform `u` in [0, 1) by inversion of the tabulated CDF
/// (values above 18 have probability < 1e-17 and are returned as 18).
#[inline]
pub fn poisson1_from_uniform(u: f64) -> u32 {
    let mut k = 0;
    while k < N_TABLE - 1 && u >= POISSON1_CDF[k] {
        k += 1;
    }
    k as u32
}

/// The hashed weight of a unit in replicate `b`.
#[inline]
pub(crate) fn weight(unit_hash: u64, b: u64) -> u32 {
    let z = mix(unit_hash ^ (b.wrapping_add(1)).wrapping_mul(0xD6E8_FEB8_6659_FD93));
    poisson1_from_uniform((z >> 11) as f64 * (1.0 / (1u64 << 53) as f64))
}

#[inline]
pub(crate) fn unit_hash(seed: u64, region: u64, unit: u32) -> u64 {
    mix(mix(mix(seed ^ 0x504F_4953_534F_4E31) ^ region) ^ unit as u64)
}

/// Poisson-bootstrap accumulator of one variant (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoissonBootstrap {
    shear: f64,
    step: f64,
    seed: u64,
    /// Unweighted sums (the point estimate).
    central: Sums,
    /// Rows added per realisation.
    counts: [u64; 4],
    /// Rows skipped (flagged, non-finite, bad realisation index, incomplete object).
    skipped: u64,
    /// Weighted sums, one per replicate.
    reps: Vec<Sums>,
}

impl PoissonBootstrap {
    /// An empty accumulator: applied shear magnitude, `n` replicates, seed; step 0.01.
    pub fn new(shear: f64, n: usize, seed: u64) -> Self {
        Self::with_step(shear, DEFAULT_STEP, n, seed)
    }

    /// An empty accumulator with an explicit metacal step.
    pub fn with_step(shear: f64, step: f64, n: usize, seed: u64) -> Self {
        Self {
            shear,
            step,
            seed,
            central: [0.0; NSUM],
            counts: [0; 4],
            skipped: 0,
            reps: vec![[0.0; NSUM]; n],
        }
    }

    /// Number of replicates.
    pub fn n_replicates(&self) -> usize {
        self.reps.len()
    }

    /// Rows skipped so far (flagged, non-finite, bad realisation index, incomplete object).
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    fn add_vals(&mut self, region: u64, object: u32, twin: bool, s: usize, v: &[f64; 6]) {
        let (r, u) = unit_key(region, object, twin);
        let h = unit_hash(self.seed, r, u);
        for (c, x) in self.central[4 * s..4 * s + 4].iter_mut().zip(v) {
            *c += x;
        }
        self.counts[s] += 1;
        for (b, rep) in self.reps.iter_mut().enumerate() {
            let w = weight(h, b as u64);
            if w != 0 {
                let w = w as f64;
                for k in 0..4 {
                    rep[4 * s + k] += w * v[k];
                }
            }
        }
    }

    /// Folds in one row; a flagged or non-finite row is skipped (in its own realisation only,
    /// see the module docs). Cost O(replicates).
    pub fn add_row(&mut self, row: &ShapeRow) {
        let s = row.realisation as usize;
        match row_values(row) {
            Some(v) if s < 4 => self.add_vals(row.region, row.object, row.ring_twin, s, &v),
            _ => self.skipped += 1,
        }
    }

    /// Folds in one object measured in all four realisations (rows in any order); when any
    /// row is flagged the whole object is skipped (the estimator's all-four rule). Returns
    /// whether it was added.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] when the rows are not the four realisations of one object.
    pub fn add_object(&mut self, rows: &[ShapeRow; 4]) -> Result<bool> {
        let (region, object) = (rows[0].region, rows[0].object);
        let mut seen = 0u8;
        for r in rows {
            if r.region != region || r.object != object || r.realisation >= 4 {
                return Err(Error::InvalidInput(format!(
                    "add_object: row (region {}, object {}, realisation {}) does not belong to object ({region}, {object})",
                    r.region, r.object, r.realisation
                )));
            }
            seen |= 1 << r.realisation;
        }
        if seen != 0xF {
            return Err(Error::InvalidInput(format!(
                "add_object: object ({region}, {object}) needs realisations 0..4 once each"
            )));
        }
        let vals: Vec<Option<[f64; 6]>> = rows.iter().map(row_values).collect();
        if vals.iter().any(|v| v.is_none()) {
            self.skipped += 4;
            return Ok(false);
        }
        let twin = rows.iter().any(|r| r.ring_twin);
        for (r, v) in rows.iter().zip(vals) {
            self.add_vals(
                region,
                object,
                twin,
                r.realisation as usize,
                &v.expect("checked"),
            );
        }
        Ok(true)
    }

    /// Adds another accumulator's sums (jobs aggregated separately).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] when shear, step, seed or replicate count differ.
    pub fn merge(&mut self, other: &PoissonBootstrap) -> Result<()> {
        if self.shear.to_bits() != other.shear.to_bits()
            || self.step.to_bits() != other.step.to_bits()
            || self.seed != other.seed
            || self.reps.len() != other.reps.len()
        {
            return Err(Error::InvalidInput(
                "merging Poisson bootstraps with different shear, step, seed or replicates".into(),
            ));
        }
        for k in 0..NSUM {
            self.central[k] += other.central[k];
        }
        for (a, b) in self.reps.iter_mut().zip(&other.reps) {
            for k in 0..NSUM {
                a[k] += b[k];
            }
        }
        for s in 0..4 {
            self.counts[s] += other.counts[s];
        }
        self.skipped += other.skipped;
        Ok(())
    }

    /// Point estimate and Poisson-bootstrap errors. `n_objects` is the smallest per-realisation
    /// row count; `n_units` is not known here and stays 0; R12 and R21 are not tracked (0).
    /// `None` when a realisation has no row or a response sum is zero.
    pub fn summary(&self) -> Option<BiasSummary> {
        if self.counts.contains(&0) {
            return None;
        }
        let mut sum = BiasSummary {
            n_objects: *self.counts.iter().min().expect("4 counts"),
            ..Default::default()
        };
        let st = stat_from_sums(&self.central, self.shear, self.step)?;
        put_stat(&mut sum, &st, false);
        let r = |i: usize| {
            (0..4)
                .map(|s| self.central[4 * s + 2 + i] / (self.counts[s] as f64 * 2.0 * self.step))
                .sum::<f64>()
                / 4.0
        };
        sum.r11 = r(0);
        sum.r22 = r(1);
        let reps: Vec<Option<Stat>> = self
            .reps
            .iter()
            .map(|t| stat_from_sums(t, self.shear, self.step))
            .collect();
        if let Some(err) = replicate_std(&reps) {
            put_stat(&mut sum, &err, true);
            sum.n_replicates = reps.iter().flatten().count() as u64;
        }
        Some(sum)
    }
}

/// The weight of unit (region 0, `unit`) in replicate `b` for `seed` (test hook).
#[cfg(test)]
pub(crate) fn tests_weight(seed: u64, unit: u64, b: u64) -> u32 {
    weight(unit_hash(seed, 0, unit as u32), b)
}
