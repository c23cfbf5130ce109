//! The `paired` list of `summary.json` and its table in `summary.md`: every variant's
//! Δm1, Δm2, Δc1, Δc2 against the reference variant, measured on the same objects and noise,
//! with errors from one joint bootstrap (see `shearfarm::stats::paired` and
//! `docs/science.md`, "Testing a setting: paired experiments").

use super::nan_if_null;
use crate::aggregate::PairedEstimate;
use serde::{Deserialize, Serialize};

/// One entry of `summary.json`'s `paired` list: Δ = variant − reference.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PairedReport {
    /// Variant name.
    pub variant: String,
    /// Reference variant name.
    pub reference: String,
    /// Objects the difference rests on: unflagged in all four realisations of both variants.
    pub n_objects: u64,
    /// Objects usable in the reference only (exact estimator; 0 with the Poisson one).
    pub n_reference_only: u64,
    /// Objects usable in the variant only (exact estimator; 0 with the Poisson one).
    pub n_variant_only: u64,
    /// Joint-bootstrap replicates behind the errors.
    pub n_replicates: u64,
    /// `exact` (paired multinomial bootstrap) or `poisson`.
    pub estimator: String,
    /// Δm1 = m1(variant) − m1(reference) on the common objects.
    #[serde(deserialize_with = "nan_if_null")]
    pub dm1: f64,
    /// Joint-bootstrap error of Δm1.
    #[serde(deserialize_with = "nan_if_null")]
    pub dm1_err: f64,
    /// Δm2.
    #[serde(deserialize_with = "nan_if_null")]
    pub dm2: f64,
    /// Joint-bootstrap error of Δm2.
    #[serde(deserialize_with = "nan_if_null")]
    pub dm2_err: f64,
    /// Δc1.
    #[serde(deserialize_with = "nan_if_null")]
    pub dc1: f64,
    /// Joint-bootstrap error of Δc1.
    #[serde(deserialize_with = "nan_if_null")]
    pub dc1_err: f64,
    /// Δc2.
    #[serde(deserialize_with = "nan_if_null")]
    pub dc2: f64,
    /// Joint-bootstrap error of Δc2.
    #[serde(deserialize_with = "nan_if_null")]
    pub dc2_err: f64,
    /// The reference's own m1 error on the same objects and replicates (for comparison).
    #[serde(deserialize_with = "nan_if_null")]
    pub ref_m1_err: f64,
    /// The reference's own m2 error on the same objects and replicates.
    #[serde(deserialize_with = "nan_if_null")]
    pub ref_m2_err: f64,
    /// False when there is no estimate (numbers NaN, written as null; see `note`).
    pub has_estimate: bool,
    /// Why the pair has no estimate (different shear, no common object).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// The `paired` list from the final estimate; `names` are the variants' (name, shear) in
/// index order.
pub fn paired_reports(names: &[(String, f64)], paired: &[PairedEstimate]) -> Vec<PairedReport> {
    let name = |i: usize| {
        names
            .get(i)
            .map_or_else(|| format!("#{i}"), |n| n.0.clone())
    };
    paired
        .iter()
        .map(|p| {
            let nan = f64::NAN;
            let mut r = PairedReport {
                variant: name(p.variant),
                reference: name(p.reference),
                estimator: if p.exact { "exact" } else { "poisson" }.into(),
                dm1: nan,
                dm1_err: nan,
                dm2: nan,
                dm2_err: nan,
                dc1: nan,
                dc1_err: nan,
                dc2: nan,
                dc2_err: nan,
                ref_m1_err: nan,
                ref_m2_err: nan,
                note: p.note.clone(),
                ..Default::default()
            };
            if let Some(e) = &p.estimate {
                r.n_objects = e.n_objects;
                r.n_reference_only = e.n_reference_only;
                r.n_variant_only = e.n_variant_only;
                r.n_replicates = e.n_replicates;
                (r.dm1, r.dm1_err, r.dm2, r.dm2_err) = (e.dm1, e.dm1_err, e.dm2, e.dm2_err);
                (r.dc1, r.dc1_err, r.dc2, r.dc2_err) = (e.dc1, e.dc1_err, e.dc2, e.dc2_err);
                (r.ref_m1_err, r.ref_m2_err) = (e.ref_m1_err, e.ref_m2_err);
                r.has_estimate = true;
            }
            r
        })
        .collect()
}

fn pm(x: f64, e: f64, scale: f64) -> String {
    if x.is_finite() && e.is_finite() {
        format!("{:.2} ± {:.2}", x * scale, e * scale)
    } else {
        "–".into()
    }
}

fn val(x: f64, scale: f64) -> String {
    if x.is_finite() {
        format!("{:.2}", x * scale)
    } else {
        "–".into()
    }
}

/// The paired table of `summary.md` (empty without pairs): Δm × 10⁴, Δc × 10⁵ with
/// joint-bootstrap errors, and the reference's own σ(m) on the same objects for comparison.
pub fn paired_markdown(paired: &[PairedReport]) -> String {
    if paired.is_empty() {
        return String::new();
    }
    let mut out = String::from(
        "\n## Paired differences (variant − reference, same objects and noise)\n\n| variant | reference | objects | Δm1 × 10⁴ | Δm2 × 10⁴ | Δc1 × 10⁵ | Δc2 × 10⁵ | σ(m1), σ(m2) × 10⁴ of the reference alone |\n|---|---|---|---|---|---|---|---|\n",
    );
    for p in paired {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {}, {} |\n",
            p.variant,
            p.reference,
            p.n_objects,
            pm(p.dm1, p.dm1_err, 1e4),
            pm(p.dm2, p.dm2_err, 1e4),
            pm(p.dc1, p.dc1_err, 1e5),
            pm(p.dc2, p.dc2_err, 1e5),
            val(p.ref_m1_err, 1e4),
            val(p.ref_m2_err, 1e4),
        ));
    }
    let reps = paired.iter().map(|p| p.n_replicates).max().unwrap_or(0);
    out.push_str(&format!(
        "\nErrors: {reps}-replicate joint bootstrap, the same resampled objects for both variants; an object counts only where both variants measured it without flags in all four realisations.\n"
    ));
    for p in paired {
        if let Some(n) = &p.note {
            out.push_str(&format!("- `{}`: {n}\n", p.variant));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::{Summary, VariantReport, table_markdown, write_summary};
    use super::*;
    use shearfarm::stats::PairedSummary;

    fn estimates() -> Vec<PairedEstimate> {
        vec![
            PairedEstimate {
                variant: 1,
                reference: 0,
                estimate: Some(PairedSummary {
                    n_objects: 1000,
                    n_units: 500,
                    n_reference_only: 2,
                    n_variant_only: 1,
                    n_replicates: 200,
                    dm1: 1.23e-4,
                    dm1_err: 0.4e-4,
                    dm2: -2e-5,
                    dm2_err: 0.41e-4,
                    dc1: 3e-6,
                    dc1_err: 1e-6,
                    dc2: -1e-6,
                    dc2_err: 1e-6,
                    ref_m1_err: 6.5e-3,
                    ref_m2_err: 6.4e-3,
                }),
                exact: true,
                note: None,
            },
            PairedEstimate {
                variant: 2,
                reference: 0,
                estimate: None,
                exact: true,
                note: Some("not paired with `a`: applied shear 0.05 differs".into()),
            },
        ]
    }

    fn summary(paired: Vec<PairedReport>) -> Summary {
        Summary {
            campaign: "t".into(),
            seed: 1,
            bootstrap_replicates: 200,
            bootstrap_seed: 1,
            is_final: true,
            variants: vec![VariantReport::new("a", 0.02, None, (4, 4, 0))],
            paired,
        }
    }

    #[test]
    fn summary_json_lists_the_pairs_and_reads_back() {
        let names = [
            ("a".to_string(), 0.02),
            ("w".into(), 0.02),
            ("s".into(), 0.05),
        ];
        let reps = paired_reports(&names, &estimates());
        assert_eq!(
            (reps[0].variant.as_str(), reps[0].reference.as_str()),
            ("w", "a")
        );
        assert_eq!(reps[0].estimator, "exact");
        let d = tempfile::tempdir().unwrap();
        write_summary(d.path(), &summary(reps.clone())).unwrap();
        let text = std::fs::read_to_string(d.path().join("summary.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let p0 = &v["paired"][0];
        for k in [
            "variant",
            "reference",
            "n_objects",
            "dm1",
            "dm1_err",
            "dm2",
            "dm2_err",
            "dc1",
            "dc1_err",
            "dc2",
            "dc2_err",
            "ref_m1_err",
            "has_estimate",
        ] {
            assert!(!p0[k].is_null(), "missing {k}");
        }
        assert_eq!(p0["dm1"], 1.23e-4);
        assert_eq!(p0["n_objects"], 1000);
        assert!(p0.get("note").is_none());
        assert!(v["paired"][1]["dm1"].is_null());
        assert!(v["paired"][1]["note"].as_str().unwrap().contains("0.05"));
        let back: Summary = serde_json::from_str(&text).unwrap();
        assert_eq!(back.paired[0], reps[0]);
        assert!(back.paired[1].dm1.is_nan() && !back.paired[1].has_estimate);
        // Deterministic: the same summary writes the same bytes.
        let d2 = tempfile::tempdir().unwrap();
        write_summary(d2.path(), &summary(reps)).unwrap();
        assert_eq!(
            text,
            std::fs::read_to_string(d2.path().join("summary.json")).unwrap()
        );
    }

    /// Without pairs the summary is written exactly as before: no `paired` key, no table.
    #[test]
    fn no_pairs_no_key() {
        let s = summary(Vec::new());
        let text = serde_json::to_string_pretty(&s).unwrap();
        assert!(!text.contains("paired"), "{text}");
        assert!(!table_markdown(&s).contains("Paired"));
        // A summary.json written before this field existed still reads.
        let back: Summary = serde_json::from_str(&text).unwrap();
        assert!(back.paired.is_empty());
    }

    #[test]
    fn markdown_table_scales_dm_by_1e4() {
        let names = [
            ("a".to_string(), 0.02),
            ("w".into(), 0.02),
            ("s".into(), 0.05),
        ];
        let md = table_markdown(&summary(paired_reports(&names, &estimates())));
        assert!(
            md.contains("| w | a | 1000 | 1.23 ± 0.40 | -0.20 ± 0.41 | 0.30 ± 0.10 | -0.10 ± 0.10 | 65.00, 64.00 |"),
            "{md}"
        );
        assert!(md.contains("| s | a | 0 | – | – | – | – | –, – |"), "{md}");
        assert!(md.contains("- `s`: not paired with `a`"), "{md}");
        assert!(md.contains("200-replicate joint bootstrap"));
    }
}
