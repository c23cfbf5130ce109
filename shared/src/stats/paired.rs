//! Paired experiments: the difference of two variants' m and c on the same objects, with
//! errors from one joint bootstrap.
//!
//! A campaign's variants share every random draw (keyed by seed, region, object and purpose,
//! never by variant), so variant A and reference B measure the same galaxies under the same
//! pixel noise. Shape noise and most pixel noise are then common to both, and the difference
//! `Δm1 = m1(A) − m1(B)` (likewise Δm2, Δc1, Δc2) has an error far smaller than either m's:
//! with per-replicate values `m_A,b` and `m_B,b`,
//! `σ²(Δm) = σ²(m_A) + σ²(m_B) − 2 ρ σ(m_A) σ(m_B)`, and ρ is close to 1 when the setting
//! changes the measurement only slightly. That is how a setting's effect on m is measured at
//! the 1e-4 level without the 1e8 objects m itself would need.
//!
//! # The estimator
//! * **Objects.** An object counts only where *both* variants measured it without flags in all
//!   four realisations (the estimator's all-four rule, applied to the pair); the difference
//!   rests on those objects only ([`PairedSummary::n_objects`]; objects usable in one variant
//!   only are counted in `n_reference_only` / `n_variant_only`). The point values are the two
//!   variants' m and c on that common set, so they can differ slightly from the difference of
//!   the two per-variant summaries when the variants flag different objects.
//! * **Replicates.** Each bootstrap replicate draws one set of resampling units (the object, or
//!   the ring pair 2k, 2k+1) and applies it to both variants and jointly to all four
//!   realisations; each variant's responses and m, c are recomputed from its own resampled
//!   sums (with its own metacal step), and the replicate's Δ is their difference. The error is
//!   the standard deviation (N − 1) of the replicate Δs.
//! * **Exact** ([`paired_bootstrap`]): the multinomial draws of
//!   [`BiasAccumulator::bootstrap`] (`SfRng::for_key(seed, Purpose::Bootstrap, &[b])`), so when
//!   both variants keep the same units each replicate is the very replicate of either
//!   variant's own bootstrap. Memory: 256 bytes per common unit while it runs.
//! * **Poisson** ([`PairedPoisson`]): the weights of [`PoissonBootstrap`] (hashed from seed,
//!   region and unit, never from the variant), so the same object gets the same weight in both
//!   variants; O(replicates) memory, mergeable by addition, fed whole objects of both variants.
//!
//! Known answers (tests in `paired_tests.rs`): two identical variants give Δ = 0 with σ = 0
//! exactly; a variant whose noshear shapes are the reference's times (1 + ε) gives
//! Δm = ε (1 + m_ref) and Δc = ε c_ref to rounding, with σ(Δm) = ε σ(m_ref).
//!
//! [`PoissonBootstrap`]: super::PoissonBootstrap

use super::accumulator::{BATCH, RowVals, row_values, unit_key};
use super::poisson::{unit_hash, weight};
use super::{BiasAccumulator, NSUM, Stat, Sums, replicate_std, stat_from_sums};
use crate::error::{Error, Result};
use crate::rng::{Purpose, SfRng};
use crate::row::ShapeRow;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;

/// Δ = variant − reference of m and c on the common objects, with joint-bootstrap errors.
///
/// Errors are 0 in a point estimate (fewer than two replicates).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PairedSummary {
    /// Objects the difference rests on: unflagged in all four realisations of both variants.
    pub n_objects: u64,
    /// Resampling units of those objects (ring pairs counted once; 0 when not tracked, as in
    /// the Poisson bootstrap).
    pub n_units: u64,
    /// Objects usable in the reference but not in the variant (flagged or incomplete there).
    pub n_reference_only: u64,
    /// Objects usable in the variant but not in the reference.
    pub n_variant_only: u64,
    /// Bootstrap replicates behind the errors (0 for a point estimate).
    pub n_replicates: u64,
    /// Δm1 = m1(variant) − m1(reference).
    pub dm1: f64,
    /// Joint-bootstrap error of Δm1.
    pub dm1_err: f64,
    /// Δm2.
    pub dm2: f64,
    /// Joint-bootstrap error of Δm2.
    pub dm2_err: f64,
    /// Δc1.
    pub dc1: f64,
    /// Joint-bootstrap error of Δc1.
    pub dc1_err: f64,
    /// Δc2.
    pub dc2: f64,
    /// Joint-bootstrap error of Δc2.
    pub dc2_err: f64,
    /// The reference's own m1 error on the same objects and replicates (what σ(Δm1) is to be
    /// compared with).
    pub ref_m1_err: f64,
    /// The reference's own m2 error on the same objects and replicates.
    pub ref_m2_err: f64,
}

impl PairedSummary {
    fn from_stats(
        counts: [u64; 4],
        point: (&Stat, &Stat),
        reps: &[(Option<Stat>, Option<Stat>)],
    ) -> PairedSummary {
        let (r, v) = point;
        let mut s = PairedSummary {
            n_objects: counts[0],
            n_units: counts[1],
            n_reference_only: counts[2],
            n_variant_only: counts[3],
            dm1: v[0] - r[0],
            dm2: v[1] - r[1],
            dc1: v[2] - r[2],
            dc2: v[3] - r[3],
            ..Default::default()
        };
        let deltas: Vec<Option<Stat>> = reps
            .iter()
            .map(|(a, b)| match (a, b) {
                (Some(a), Some(b)) => Some(std::array::from_fn(|k| b[k] - a[k])),
                _ => None,
            })
            .collect();
        if let Some(e) = replicate_std(&deltas) {
            s.dm1_err = e[0];
            s.dm2_err = e[1];
            s.dc1_err = e[2];
            s.dc2_err = e[3];
            s.n_replicates = deltas.iter().flatten().count() as u64;
            let refs: Vec<Option<Stat>> = deltas
                .iter()
                .zip(reps)
                .map(|(d, (a, _))| d.and(*a))
                .collect();
            if let Some(er) = replicate_std(&refs) {
                s.ref_m1_err = er[0];
                s.ref_m2_err = er[1];
            }
        }
        s
    }
}

/// Adds one object's values of one variant into unit sums (layout of [`Sums`]).
fn add_vals(acc: &mut [f64], vals: &[RowVals; 4]) {
    for (s, v) in vals.iter().enumerate() {
        for k in 0..4 {
            acc[4 * s + k] += v[k];
        }
    }
}

/// Per-unit sums of the reference (`[0..16]`) and the variant (`[16..32]`) over the objects
/// kept in both, in (region, unit) order, and the counts (common objects, units, reference
/// only, variant only).
fn common_units(a: &BiasAccumulator, b: &BiasAccumulator) -> (Vec<[f64; 2 * NSUM]>, [u64; 4]) {
    let mut units: Vec<[f64; 2 * NSUM]> = Vec::new();
    let mut counts = [0u64; 4];
    let mut last_unit = None;
    let (mut ia, mut ib) = (a.kept_objects().peekable(), b.kept_objects().peekable());
    loop {
        let ord = match (ia.peek(), ib.peek()) {
            (None, None) => break,
            (Some(_), None) => Ordering::Less,
            (None, Some(_)) => Ordering::Greater,
            (Some(x), Some(y)) => x.0.cmp(&y.0),
        };
        match ord {
            Ordering::Less => {
                counts[2] += 1;
                ia.next();
            }
            Ordering::Greater => {
                counts[3] += 1;
                ib.next();
            }
            Ordering::Equal => {
                let ((region, object), ta, va) = ia.next().expect("peeked");
                let (_, tb, vb) = ib.next().expect("peeked");
                counts[0] += 1;
                let u = unit_key(region, object, ta || tb);
                if last_unit != Some(u) {
                    units.push([0.0; 2 * NSUM]);
                    counts[1] += 1;
                    last_unit = Some(u);
                }
                let acc = units.last_mut().expect("pushed above");
                add_vals(&mut acc[..NSUM], va);
                add_vals(&mut acc[NSUM..], vb);
            }
        }
    }
    (units, counts)
}

fn halves(t: &[f64; 2 * NSUM]) -> (Sums, Sums) {
    let mut r = [0.0; NSUM];
    let mut v = [0.0; NSUM];
    r.copy_from_slice(&t[..NSUM]);
    v.copy_from_slice(&t[NSUM..]);
    (r, v)
}

/// The exact joint (paired multinomial) bootstrap of Δ = `variant` − `reference` with `n`
/// replicates and `seed` (see the module docs). `n < 2` gives the point estimate with zero
/// errors. `Ok(None)` when no object is usable in both, or a response sum of the common set
/// is zero.
///
/// Cost: one pass over both accumulators, then O(n · units) like
/// [`BiasAccumulator::bootstrap`], with twice the sums per unit.
///
/// # Errors
/// [`Error::InvalidInput`] when the two variants' applied shears differ (their Δm would not
/// measure a setting's effect).
pub fn paired_bootstrap(
    reference: &BiasAccumulator,
    variant: &BiasAccumulator,
    n: usize,
    seed: u64,
) -> Result<Option<PairedSummary>> {
    if reference.shear().to_bits() != variant.shear().to_bits() {
        return Err(Error::InvalidInput(format!(
            "paired difference of variants with applied shear {} and {}: only variants with the same shear can be paired",
            reference.shear(),
            variant.shear()
        )));
    }
    let (units, counts) = common_units(reference, variant);
    if units.is_empty() {
        return Ok(None);
    }
    let shear = reference.shear();
    let (step_r, step_v) = (reference.step(), variant.step());
    let stats = |t: &[f64; 2 * NSUM]| {
        let (r, v) = halves(t);
        (
            stat_from_sums(&r, shear, step_r),
            stat_from_sums(&v, shear, step_v),
        )
    };
    let mut tot = [0.0; 2 * NSUM];
    for u in &units {
        for (t, x) in tot.iter_mut().zip(u) {
            *t += x;
        }
    }
    let (Some(pr), Some(pv)) = stats(&tot) else {
        return Ok(None);
    };
    if n < 2 {
        return Ok(Some(PairedSummary::from_stats(counts, (&pr, &pv), &[])));
    }
    let nu = units.len();
    let batches: Vec<std::ops::Range<usize>> = (0..n)
        .step_by(BATCH)
        .map(|b0| b0..(b0 + BATCH).min(n))
        .collect();
    let reps: Vec<(Option<Stat>, Option<Stat>)> = batches
        .into_par_iter()
        .flat_map_iter(|range| {
            // The draws of `BiasAccumulator::bootstrap` (paired): replicate b resamples `nu`
            // units from SfRng::for_key(seed, Bootstrap, [b]); each replicate sums its units in
            // order, so the result does not depend on threads or batching.
            let mut counts = vec![vec![0u32; nu]; range.len()];
            for (c, b) in counts.iter_mut().zip(range.clone()) {
                let mut rng = SfRng::for_key(seed, Purpose::Bootstrap, &[b as u64]);
                for _ in 0..nu {
                    c[rng.below(nu as u64) as usize] += 1;
                }
            }
            let mut tots = vec![[0.0; 2 * NSUM]; range.len()];
            for (u, vals) in units.iter().enumerate() {
                for (tot, c) in tots.iter_mut().zip(&counts) {
                    let c = c[u];
                    if c != 0 {
                        let w = c as f64;
                        for (t, x) in tot.iter_mut().zip(vals) {
                            *t += w * x;
                        }
                    }
                }
            }
            tots.into_iter().map(move |t| stats(&t))
        })
        .collect();
    Ok(Some(PairedSummary::from_stats(counts, (&pr, &pv), &reps)))
}

/// The Poisson joint bootstrap of Δ = variant − reference: O(replicates) memory, mergeable by
/// addition, fed whole objects of both variants ([`PairedPoisson::add_object`]).
///
/// Replicate b gives unit (region, unit) the weight of [`super::PoissonBootstrap`] (hashed from
/// seed, region, unit and b; not from the variant), in both variants and all four
/// realisations; each replicate keeps the 16 weighted sums of each variant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedPoisson {
    shear: f64,
    step: [f64; 2],
    seed: u64,
    /// Unweighted sums, reference then variant.
    central: [Sums; 2],
    /// Objects added (usable in both variants).
    n_objects: u64,
    /// Objects skipped because a row of either variant was flagged or non-finite.
    skipped: u64,
    /// Weighted sums per replicate, reference then variant.
    reps: Vec<[Sums; 2]>,
}

impl PairedPoisson {
    /// An empty accumulator: applied shear (common to both variants), metacal steps of the
    /// reference and the variant, `n` replicates, seed.
    pub fn new(shear: f64, step_reference: f64, step_variant: f64, n: usize, seed: u64) -> Self {
        PairedPoisson {
            shear,
            step: [step_reference, step_variant],
            seed,
            central: [[0.0; NSUM]; 2],
            n_objects: 0,
            skipped: 0,
            reps: vec![[[0.0; NSUM]; 2]; n],
        }
    }

    /// Objects added so far.
    pub fn n_objects(&self) -> u64 {
        self.n_objects
    }

    /// Objects skipped so far (some row of either variant flagged or non-finite).
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Folds in one object: its four realisation rows in the reference and in the variant
    /// (any order within each). When any of the eight rows is flagged or non-finite the object
    /// is skipped (the all-four rule, applied to the pair). Returns whether it was added.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] when the rows are not the four realisations of one object in
    /// each variant, or the two sets are different objects.
    pub fn add_object(
        &mut self,
        reference: &[ShapeRow; 4],
        variant: &[ShapeRow; 4],
    ) -> Result<bool> {
        let (region, object) = (reference[0].region, reference[0].object);
        for (side, rows) in [("reference", reference), ("variant", variant)] {
            let mut seen = 0u8;
            for r in rows.iter() {
                if r.region != region || r.object != object || r.realisation >= 4 {
                    return Err(Error::InvalidInput(format!(
                        "PairedPoisson::add_object: {side} row (region {}, object {}, realisation {}) does not belong to object ({region}, {object})",
                        r.region, r.object, r.realisation
                    )));
                }
                seen |= 1 << r.realisation;
            }
            if seen != 0xF {
                return Err(Error::InvalidInput(format!(
                    "PairedPoisson::add_object: {side} rows of object ({region}, {object}) need realisations 0..4 once each"
                )));
            }
        }
        let mut vals = [[[0.0; 6]; 4]; 2];
        for (side, rows) in [reference, variant].into_iter().enumerate() {
            for r in rows {
                match row_values(r) {
                    Some(v) => vals[side][r.realisation as usize] = v,
                    None => {
                        self.skipped += 1;
                        return Ok(false);
                    }
                }
            }
        }
        let twin = reference.iter().chain(variant).any(|r| r.ring_twin);
        let (ru, uu) = unit_key(region, object, twin);
        let h = unit_hash(self.seed, ru, uu);
        for (c, v) in self.central.iter_mut().zip(&vals) {
            add_vals(c, v);
        }
        for (b, rep) in self.reps.iter_mut().enumerate() {
            let w = weight(h, b as u64);
            if w != 0 {
                let w = w as f64;
                for side in 0..2 {
                    for (s, v) in vals[side].iter().enumerate() {
                        for k in 0..4 {
                            rep[side][4 * s + k] += w * v[k];
                        }
                    }
                }
            }
        }
        self.n_objects += 1;
        Ok(true)
    }

    /// Adds another accumulator's sums (objects aggregated separately).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] when shear, steps, seed or replicate count differ.
    pub fn merge(&mut self, other: &PairedPoisson) -> Result<()> {
        if self.shear.to_bits() != other.shear.to_bits()
            || self.step.map(f64::to_bits) != other.step.map(f64::to_bits)
            || self.seed != other.seed
            || self.reps.len() != other.reps.len()
        {
            return Err(Error::InvalidInput(
                "merging paired Poisson bootstraps with different shear, steps, seed or replicates"
                    .into(),
            ));
        }
        for side in 0..2 {
            for k in 0..NSUM {
                self.central[side][k] += other.central[side][k];
            }
        }
        for (a, b) in self.reps.iter_mut().zip(&other.reps) {
            for side in 0..2 {
                for k in 0..NSUM {
                    a[side][k] += b[side][k];
                }
            }
        }
        self.n_objects += other.n_objects;
        self.skipped += other.skipped;
        Ok(())
    }

    /// Point Δ and Poisson-bootstrap errors; `n_units`, `n_reference_only` and
    /// `n_variant_only` are not tracked here (0). `None` without objects or when a response
    /// sum is zero.
    pub fn summary(&self) -> Option<PairedSummary> {
        if self.n_objects == 0 {
            return None;
        }
        let st = |s: &[Sums; 2]| {
            (
                stat_from_sums(&s[0], self.shear, self.step[0]),
                stat_from_sums(&s[1], self.shear, self.step[1]),
            )
        };
        let (Some(pr), Some(pv)) = st(&self.central) else {
            return None;
        };
        let reps: Vec<(Option<Stat>, Option<Stat>)> = self.reps.iter().map(st).collect();
        Some(PairedSummary::from_stats(
            [self.n_objects, 0, 0, 0],
            (&pr, &pv),
            &reps,
        ))
    }
}
