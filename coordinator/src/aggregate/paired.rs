//! The paired differences of the final summary: Δm1, Δm2, Δc1, Δc2 of every variant against
//! the campaign's reference variant ([`crate::campaign::paired`]), on the objects both
//! measured without flags, with errors from one joint bootstrap (`shearfarm::stats::paired`),
//! computed from the same row pass as the per-variant estimates:
//! * exact estimator: [`paired_bootstrap`] on the variants' [`BiasAccumulator`]s (256 bytes per
//!   common resampling unit while one pair is computed);
//! * Poisson estimator: one [`PairedPoisson`] per pair, fed whole objects region by region
//!   (O(replicates) memory).

use crate::campaign::paired::unpairable;
use shearfarm::job::VariantSpec;
use shearfarm::row::ShapeRow;
use shearfarm::stats::{BiasAccumulator, PairedPoisson, PairedSummary, paired_bootstrap};
use std::collections::BTreeMap;

/// One paired difference of [`super::FinalReport`].
#[derive(Clone, Debug, PartialEq)]
pub struct PairedEstimate {
    /// Index of the variant.
    pub variant: usize,
    /// Index of the reference variant.
    pub reference: usize,
    /// Δ (variant − reference) with joint-bootstrap errors; None: not paired or no common
    /// object (see `note`).
    pub estimate: Option<PairedSummary>,
    /// Whether the exact (multinomial) bootstrap was used (else the Poisson bootstrap).
    pub exact: bool,
    /// Why there is no estimate, when there is none.
    pub note: Option<String>,
}

/// The pairs (variant, reference, reason it cannot be paired) of a campaign, in variant order.
fn plan(variants: &[VariantSpec], reference: Option<usize>) -> Vec<(usize, usize, Option<String>)> {
    let Some(r) = reference.filter(|&r| r < variants.len()) else {
        return Vec::new();
    };
    (0..variants.len())
        .filter(|&v| v != r)
        .map(|v| (v, r, unpairable(&variants[r], &variants[v])))
        .collect()
}

const NO_COMMON: &str =
    "no object measured without flags in all four realisations of both variants";

/// The exact paired differences from the per-variant accumulators.
pub(crate) fn exact(
    variants: &[VariantSpec],
    reference: Option<usize>,
    accs: &[BiasAccumulator],
    replicates: usize,
    seed: u64,
) -> Vec<PairedEstimate> {
    plan(variants, reference)
        .into_iter()
        .map(|(v, r, skip)| {
            let (estimate, note) = match skip {
                Some(n) => (None, Some(n)),
                None => match paired_bootstrap(&accs[r], &accs[v], replicates, seed) {
                    Ok(Some(e)) => (Some(e), None),
                    Ok(None) => (None, Some(NO_COMMON.to_string())),
                    Err(e) => (None, Some(e.to_string())),
                },
            };
            PairedEstimate {
                variant: v,
                reference: r,
                estimate,
                exact: true,
                note,
            }
        })
        .collect()
}

/// Paired Poisson accumulators, fed one region at a time.
pub(crate) struct PoissonPairs {
    pairs: Vec<(usize, usize, Option<String>, PairedPoisson)>,
}

impl PoissonPairs {
    pub(crate) fn new(
        variants: &[VariantSpec],
        reference: Option<usize>,
        replicates: usize,
        seed: u64,
    ) -> Self {
        let pairs = plan(variants, reference)
            .into_iter()
            .map(|(v, r, skip)| {
                let p = PairedPoisson::new(
                    variants[r].sim.shear,
                    variants[r].measure.step(),
                    variants[v].measure.step(),
                    replicates,
                    seed,
                );
                (v, r, skip, p)
            })
            .collect();
        PoissonPairs { pairs }
    }

    /// Folds the objects of one region: `(variant, object)` → the rows of its realisations.
    pub(crate) fn fold_region(&mut self, objects: &BTreeMap<(u16, u32), [Option<ShapeRow>; 4]>) {
        for (v, r, skip, acc) in &mut self.pairs {
            if skip.is_some() {
                continue;
            }
            let (v, r) = (*v as u16, *r as u16);
            for ((_, object), rows) in objects.range((r, 0)..=(r, u32::MAX)) {
                let Some(vrows) = objects.get(&(v, *object)) else {
                    continue;
                };
                if let (
                    [Some(a), Some(b), Some(c), Some(d)],
                    [Some(e), Some(f), Some(g), Some(h)],
                ) = (rows, vrows)
                {
                    // Cannot fail: both are one object's four realisations.
                    let _ = acc.add_object(&[*a, *b, *c, *d], &[*e, *f, *g, *h]);
                }
            }
        }
    }

    pub(crate) fn finish(self) -> Vec<PairedEstimate> {
        self.pairs
            .into_iter()
            .map(|(v, r, skip, acc)| {
                let estimate = if skip.is_some() { None } else { acc.summary() };
                let note = match (&estimate, skip) {
                    (Some(_), _) => None,
                    (None, Some(n)) => Some(n),
                    (None, None) => Some(NO_COMMON.to_string()),
                };
                PairedEstimate {
                    variant: v,
                    reference: r,
                    estimate,
                    exact: false,
                    note,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::super::{FinalEstimator, FinalSettings, final_estimates};
    use crate::rowfile;
    use shearfarm::job::{JobSpec, VariantSpec, measure_object};
    use shearfarm::stats::{BiasAccumulator, paired_bootstrap};
    use shearfarm_proto::JobKey;
    use std::path::Path;

    /// Four variants on the same objects: `a` (reference), `b` = `a` under another name,
    /// `c` with the warm start, `d` at another shear.
    fn variants() -> Vec<VariantSpec> {
        let mut sim = shearfarm::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(32);
        sim.ring = true;
        let v = |name: &str| VariantSpec {
            name: name.into(),
            sim: sim.clone(),
            measure: Default::default(),
        };
        let mut c = v("c");
        c.measure.warm_start = true;
        let mut d = v("d");
        d.sim.shear = 0.05;
        vec![v("a"), v("b"), c, d]
    }

    fn write_jobs(dir: &Path, variants: &[VariantSpec], regions: &[u64], n: u32) -> Vec<JobKey> {
        let mut keys = Vec::new();
        for &region in regions {
            for realisation in 0..4u8 {
                let spec = JobSpec {
                    campaign_seed: 3,
                    region,
                    realisation,
                    n_objects: n,
                    variants: variants.to_vec(),
                    meds: None,
                };
                let key = JobKey {
                    region,
                    realisation,
                };
                let mut w = rowfile::RowFileWriter::create(dir, key, 1, 1, 3).unwrap();
                for o in 0..n {
                    for vi in 0..variants.len() {
                        let mut row = measure_object(&spec, vi, o);
                        row.variant = vi as u16;
                        w.push(&row).unwrap();
                    }
                }
                w.finish().unwrap();
                keys.push(key);
            }
        }
        keys
    }

    fn settings(max: u64, reference: Option<usize>) -> FinalSettings {
        FinalSettings {
            replicates: 20,
            seed: 5,
            estimator: FinalEstimator::Auto,
            exact_max_objects: max,
            objects_per_variant: 8,
            paired_reference: reference,
        }
    }

    /// From the row files: an identical variant gives Δ = 0 with σ = 0 exactly; the warm-start
    /// variant gives what `paired_bootstrap` gives on the same rows in memory (bit for bit);
    /// the Poisson path gives the same point Δ; the other shear is not paired, with a note;
    /// no reference, no pairs.
    #[test]
    fn paired_differences_from_files() {
        let d = tempfile::tempdir().unwrap();
        let vs = variants();
        let keys = write_jobs(d.path(), &vs, &[3, 5], 4);
        let ex = final_estimates(&vs, d.path(), &keys, settings(1000, Some(0)));
        assert_eq!(
            ex.paired
                .iter()
                .map(|p| (p.variant, p.reference))
                .collect::<Vec<_>>(),
            [(1, 0), (2, 0), (3, 0)]
        );
        let b = ex.paired[0].estimate.as_ref().unwrap();
        assert_eq!(b.n_objects, 8);
        assert_eq!((b.dm1, b.dm1_err, b.dc2, b.dc2_err), (0.0, 0.0, 0.0, 0.0));
        let mut accs = [BiasAccumulator::new(0.02), BiasAccumulator::new(0.02)];
        for k in &keys {
            let (_, rows) = rowfile::read_all(&rowfile::path_for(d.path(), *k)).unwrap();
            for r in rows.iter().filter(|r| r.variant == 0 || r.variant == 2) {
                accs[(r.variant / 2) as usize].add(r);
            }
        }
        let want = paired_bootstrap(&accs[0], &accs[1], 20, 5)
            .unwrap()
            .unwrap();
        let c = &ex.paired[1];
        assert!(c.exact && c.note.is_none());
        assert_eq!(c.estimate.as_ref().unwrap(), &want);
        assert!(want.dm1 != 0.0 && want.dm1_err > 0.0);
        let dn = &ex.paired[2];
        assert!(dn.estimate.is_none());
        assert!(dn.note.as_deref().unwrap().contains("shear"), "{dn:?}");
        let po = final_estimates(&vs, d.path(), &keys, settings(0, Some(0)));
        let pc = po.paired[1].estimate.as_ref().unwrap();
        assert!(!po.paired[1].exact);
        assert_eq!(pc.n_objects, want.n_objects);
        assert!((pc.dm1 - want.dm1).abs() < 1e-12 && (pc.dc1 - want.dc1).abs() < 1e-12);
        assert!(pc.dm1_err > 0.0);
        let pb = po.paired[0].estimate.as_ref().unwrap();
        assert_eq!((pb.dm1, pb.dm1_err), (0.0, 0.0));
        assert!(po.paired[2].note.is_some());
        // Another reference: pairs are (a, c), (b, c), (d, c).
        let other = final_estimates(&vs, d.path(), &keys, settings(1000, Some(2)));
        let pa = other.paired[0].estimate.as_ref().unwrap();
        assert_eq!((other.paired[0].variant, other.paired[0].reference), (0, 2));
        assert!((pa.dm1 + want.dm1).abs() < 1e-15);
        assert!(
            final_estimates(&vs, d.path(), &keys, settings(1000, None))
                .paired
                .is_empty()
        );
    }
}
