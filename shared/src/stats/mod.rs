//! Shear-bias estimators (m, c) and the paired bootstrap.
//!
//! PLACEHOLDER (interface only, being implemented): the contract the coordinator codes against.

use crate::row::ShapeRow;
use serde::{Deserialize, Serialize};

/// m and c of one variant with bootstrap errors (the `summary.json` entry).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BiasSummary {
    /// Objects kept (unflagged in all four realisations).
    pub n_objects: u64,
    /// Mean response R11 over realisations.
    pub r11: f64,
    /// Mean response R22 over realisations.
    pub r22: f64,
    /// Multiplicative bias, component 1.
    pub m1: f64,
    /// Bootstrap error of m1.
    pub m1_err: f64,
    /// Multiplicative bias, component 2.
    pub m2: f64,
    /// Bootstrap error of m2.
    pub m2_err: f64,
    /// Additive bias, component 1.
    pub c1: f64,
    /// Bootstrap error of c1.
    pub c1_err: f64,
    /// Additive bias, component 2.
    pub c2: f64,
    /// Bootstrap error of c2.
    pub c2_err: f64,
}

/// Incremental estimator of one variant: fold rows in as jobs commit, estimate at any time.
#[derive(Clone, Debug, Default)]
pub struct BiasAccumulator {
    shear: f64,
}

impl BiasAccumulator {
    /// An empty accumulator for applied shear magnitude `shear`.
    pub fn new(shear: f64) -> Self {
        Self { shear }
    }

    /// Folds in one row (any realisation, any order).
    pub fn add(&mut self, _row: &ShapeRow) {
        let _ = self.shear;
        unimplemented!("placeholder: stats being implemented")
    }

    /// Point estimate without errors (cheap; for live progress).
    pub fn estimate(&self) -> Option<BiasSummary> {
        unimplemented!("placeholder: stats being implemented")
    }

    /// Full paired bootstrap with `n` replicates and a seed.
    pub fn bootstrap(&self, _n: usize, _seed: u64) -> Option<BiasSummary> {
        unimplemented!("placeholder: stats being implemented")
    }
}
