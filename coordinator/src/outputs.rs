//! Final outputs in the campaign's output directory: `summary.json` and `summary.md` (the
//! paper's Table 3 layout: m × 10², c × 10⁴ with bootstrap errors), and `campaign.json` (the
//! resolved campaign: every variant's simulation and measurement, the seed, the regions), which
//! `shearfarm-coordinator report` and `inspect` read.

use crate::campaign::ResolvedCampaign;
use crate::error::CoordinatorError;
use serde::{Deserialize, Serialize};
use shearfarm::job::VariantSpec;
use shearfarm::stats::BiasSummary;
use std::path::Path;

mod paired;
pub use paired::{PairedReport, paired_markdown, paired_reports};

/// File name of the resolved campaign in the output directory.
pub const CAMPAIGN_JSON: &str = "campaign.json";

/// Format version of [`CampaignRecord`] (`campaign.json`).
pub const CAMPAIGN_JSON_VERSION: u32 = 1;

/// `campaign.json`: the campaign as the coordinator resolved it (presets expanded into full
/// simulation specs), so that reports know each variant's galaxy, PSF, shear and sky level and
/// can re-render any object bit for bit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CampaignRecord {
    /// [`CAMPAIGN_JSON_VERSION`].
    pub format_version: u32,
    /// Campaign name.
    pub name: String,
    /// Campaign seed (every random draw of every job is keyed by it).
    pub seed: u64,
    /// Shear realisations per region (1..=4).
    pub realisations: u8,
    /// Objects per region (per variant).
    pub objects_per_region: u32,
    /// Region ids (HEALPix nside-512 nested pixels) in campaign order.
    pub regions: Vec<u64>,
    /// Variants in index order (the `variant` column of the rows).
    pub variants: Vec<VariantSpec>,
    /// Replicates of the final bootstrap.
    pub bootstrap_replicates: usize,
    /// Seed of the final bootstrap.
    pub bootstrap_seed: u64,
}

impl CampaignRecord {
    /// The record of a resolved campaign.
    pub fn from_resolved(rc: &ResolvedCampaign) -> Self {
        CampaignRecord {
            format_version: CAMPAIGN_JSON_VERSION,
            name: rc.campaign.name.clone(),
            seed: rc.campaign.seed,
            realisations: rc.campaign.realisations,
            objects_per_region: rc.campaign.objects_per_region,
            regions: rc.regions.clone(),
            variants: rc.variants.clone(),
            bootstrap_replicates: rc.campaign.output.bootstrap_replicates,
            bootstrap_seed: rc.campaign.bootstrap_seed(),
        }
    }
}

/// `summary.json` writes a NaN (no estimate) as `null`; read it back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// One variant of `summary.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VariantReport {
    /// Variant name.
    pub name: String,
    /// Applied shear magnitude.
    pub shear: f64,
    /// Objects kept by the estimator.
    pub n_objects: u64,
    /// Mean response R11.
    #[serde(rename = "R11")]
    #[serde(deserialize_with = "nan_if_null")]
    pub r11: f64,
    /// Mean response R22.
    #[serde(rename = "R22")]
    #[serde(deserialize_with = "nan_if_null")]
    pub r22: f64,
    /// m1.
    #[serde(deserialize_with = "nan_if_null")]
    pub m1: f64,
    /// Bootstrap error of m1.
    #[serde(deserialize_with = "nan_if_null")]
    pub m1_err: f64,
    /// m2.
    #[serde(deserialize_with = "nan_if_null")]
    pub m2: f64,
    /// Bootstrap error of m2.
    #[serde(deserialize_with = "nan_if_null")]
    pub m2_err: f64,
    /// c1.
    #[serde(deserialize_with = "nan_if_null")]
    pub c1: f64,
    /// Bootstrap error of c1.
    #[serde(deserialize_with = "nan_if_null")]
    pub c1_err: f64,
    /// c2.
    #[serde(deserialize_with = "nan_if_null")]
    pub c2: f64,
    /// Bootstrap error of c2.
    #[serde(deserialize_with = "nan_if_null")]
    pub c2_err: f64,
    /// Jobs in the campaign.
    pub jobs_total: u64,
    /// Jobs committed.
    pub jobs_done: u64,
    /// Jobs failed permanently.
    pub jobs_failed: u64,
    /// False when no estimate could be made (the numbers are then NaN, written as null).
    pub has_estimate: bool,
}

impl VariantReport {
    /// The wire form (`GetSummary`); the inverse of [`VariantReport::from_pb`] except for the
    /// shear, which the wire form does not carry.
    pub fn to_pb(&self) -> shearfarm_proto::pb::VariantSummary {
        shearfarm_proto::pb::VariantSummary {
            name: self.name.clone(),
            n_objects: self.n_objects,
            r11: self.r11,
            r22: self.r22,
            m1: self.m1,
            m1_err: self.m1_err,
            m2: self.m2,
            m2_err: self.m2_err,
            c1: self.c1,
            c1_err: self.c1_err,
            c2: self.c2,
            c2_err: self.c2_err,
            jobs_total: self.jobs_total,
            jobs_done: self.jobs_done,
            jobs_failed: self.jobs_failed,
            has_estimate: self.has_estimate,
        }
    }

    /// From the wire form, with the variant's applied `shear` (from the campaign file).
    pub fn from_pb(v: &shearfarm_proto::pb::VariantSummary, shear: f64) -> VariantReport {
        VariantReport {
            name: v.name.clone(),
            shear,
            n_objects: v.n_objects,
            r11: v.r11,
            r22: v.r22,
            m1: v.m1,
            m1_err: v.m1_err,
            m2: v.m2,
            m2_err: v.m2_err,
            c1: v.c1,
            c1_err: v.c1_err,
            c2: v.c2,
            c2_err: v.c2_err,
            jobs_total: v.jobs_total,
            jobs_done: v.jobs_done,
            jobs_failed: v.jobs_failed,
            has_estimate: v.has_estimate,
        }
    }

    /// A report line from an estimate (None: no estimate, NaN numbers).
    pub fn new(name: &str, shear: f64, s: Option<&BiasSummary>, jobs: (u64, u64, u64)) -> Self {
        let nan = f64::NAN;
        let d = BiasSummary {
            r11: nan,
            r22: nan,
            m1: nan,
            m1_err: nan,
            m2: nan,
            m2_err: nan,
            c1: nan,
            c1_err: nan,
            c2: nan,
            c2_err: nan,
            n_objects: 0,
            ..Default::default()
        };
        let b = s.unwrap_or(&d);
        VariantReport {
            name: name.to_owned(),
            shear,
            n_objects: b.n_objects,
            r11: b.r11,
            r22: b.r22,
            m1: b.m1,
            m1_err: b.m1_err,
            m2: b.m2,
            m2_err: b.m2_err,
            c1: b.c1,
            c1_err: b.c1_err,
            c2: b.c2,
            c2_err: b.c2_err,
            jobs_total: jobs.0,
            jobs_done: jobs.1,
            jobs_failed: jobs.2,
            has_estimate: s.is_some(),
        }
    }
}

/// `summary.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Campaign name.
    pub campaign: String,
    /// Campaign seed.
    pub seed: u64,
    /// Bootstrap replicates of the errors.
    pub bootstrap_replicates: usize,
    /// Bootstrap seed.
    pub bootstrap_seed: u64,
    /// Whether this is the final summary of a complete campaign.
    pub is_final: bool,
    /// One entry per variant.
    pub variants: Vec<VariantReport>,
    /// Paired differences of every variant against the reference variant (absent with fewer
    /// than two variants; see [`PairedReport`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub paired: Vec<PairedReport>,
}

fn pm(x: f64, e: f64, scale: f64) -> String {
    if x.is_finite() && e.is_finite() {
        format!("{:.2} ± {:.2}", x * scale, e * scale)
    } else {
        "–".into()
    }
}

/// The paper's Table 3 layout in Markdown.
pub fn table_markdown(s: &Summary) -> String {
    let mut out = format!("# {}\n\n", s.campaign);
    out.push_str("| variant | shear | objects | m1 × 10² | m2 × 10² | c1 × 10⁴ | c2 × 10⁴ |\n");
    out.push_str("|---|---|---|---|---|---|---|\n");
    for v in &s.variants {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            v.name,
            v.shear,
            v.n_objects,
            pm(v.m1, v.m1_err, 1e2),
            pm(v.m2, v.m2_err, 1e2),
            pm(v.c1, v.c1_err, 1e4),
            pm(v.c2, v.c2_err, 1e4),
        ));
    }
    let v0 = s.variants.first();
    out.push_str(&format!(
        "\nErrors: {}-replicate paired bootstrap (seed {}), objects resampled jointly across the four shear realisations. Jobs: {} done, {} failed of {}.{}\n",
        s.bootstrap_replicates,
        s.bootstrap_seed,
        v0.map_or(0, |v| v.jobs_done),
        v0.map_or(0, |v| v.jobs_failed),
        v0.map_or(0, |v| v.jobs_total),
        if s.is_final { "" } else { " (not final: campaign incomplete)" },
    ));
    out.push_str(&paired_markdown(&s.paired));
    out
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CoordinatorError> {
    let io = |source| CoordinatorError::Io {
        what: format!("writing {}", path.display()),
        source,
    };
    let tmp = path.with_extension("tmp");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(bytes).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)
}

/// Writes `campaign.json` into `dir` (atomically).
pub fn write_campaign(dir: &Path, rc: &ResolvedCampaign) -> Result<(), CoordinatorError> {
    std::fs::create_dir_all(dir).map_err(|source| CoordinatorError::Io {
        what: format!("creating {}", dir.display()),
        source,
    })?;
    let json = serde_json::to_string_pretty(&CampaignRecord::from_resolved(rc))
        .expect("campaign serialises");
    write_atomic(&dir.join(CAMPAIGN_JSON), json.as_bytes())
}

/// Writes `campaign.json`, `summary.json` and `summary.md` into `dir` (atomically each; the
/// campaign first, so a directory with a summary always has its campaign).
pub fn write_outputs(
    dir: &Path,
    s: &Summary,
    rc: &ResolvedCampaign,
) -> Result<(), CoordinatorError> {
    write_campaign(dir, rc)?;
    write_summary(dir, s)
}

/// Writes `summary.json` and `summary.md` into `dir` (atomically each).
pub fn write_summary(dir: &Path, s: &Summary) -> Result<(), CoordinatorError> {
    std::fs::create_dir_all(dir).map_err(|source| CoordinatorError::Io {
        what: format!("creating {}", dir.display()),
        source,
    })?;
    let json = serde_json::to_string_pretty(s).expect("summary serialises");
    write_atomic(&dir.join("summary.json"), json.as_bytes())?;
    write_atomic(&dir.join("summary.md"), table_markdown(s).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary() -> Summary {
        let b = BiasSummary {
            n_objects: 1000,
            r11: 0.8,
            r22: 0.81,
            m1: 0.0001,
            m1_err: 0.001,
            m2: -0.0002,
            m2_err: 0.001,
            c1: -2e-6,
            c1_err: 1.4e-5,
            c2: 1.06e-4,
            c2_err: 1.4e-5,
            ..Default::default()
        };
        Summary {
            campaign: "t".into(),
            seed: 1,
            bootstrap_replicates: 200,
            bootstrap_seed: 1,
            is_final: true,
            paired: Vec::new(),
            variants: vec![
                VariantReport::new("basic-0.02", 0.02, Some(&b), (32, 31, 1)),
                VariantReport::new("empty", 0.05, None, (32, 31, 1)),
            ],
        }
    }

    /// The wire form round-trips every field but the shear, which `from_pb` takes separately.
    #[test]
    fn variant_report_wire_round_trip() {
        // Debug text compares NaN fields (no estimate) as equal, unlike `==`.
        for v in &summary().variants {
            let back = VariantReport::from_pb(&v.to_pb(), v.shear);
            assert_eq!(format!("{back:?}"), format!("{v:?}"));
        }
        let mut v = summary().variants[0].clone();
        v.jobs_failed = 3;
        v.has_estimate = false;
        let w = v.to_pb();
        assert_eq!((w.jobs_failed, w.has_estimate), (3, false));
    }

    #[test]
    fn table_layout_scales_like_the_paper() {
        let md = table_markdown(&summary());
        // m × 10²: 1e-4 → 0.01; c × 10⁴: 1.06e-4 → 1.06 (the paper's Basic-0.02 c2 entry format).
        assert!(md.contains("| basic-0.02 | 0.02 | 1000 | 0.01 ± 0.10 | -0.02 ± 0.10 | -0.02 ± 0.14 | 1.06 ± 0.14 |"), "{md}");
        assert!(md.contains("| empty | 0.05 | 0 | – | – | – | – |"), "{md}");
        assert!(md.contains("31 done, 1 failed of 32"));
    }

    #[test]
    fn json_has_the_documented_keys() {
        let d = tempfile::tempdir().unwrap();
        write_summary(d.path(), &summary()).unwrap();
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.path().join("summary.json")).unwrap()).unwrap();
        let v0 = &v["variants"][0];
        for k in [
            "name",
            "n_objects",
            "R11",
            "R22",
            "m1",
            "m1_err",
            "m2",
            "m2_err",
            "c1",
            "c1_err",
            "c2",
            "c2_err",
            "jobs_total",
            "jobs_done",
            "jobs_failed",
        ] {
            assert!(!v0[k].is_null(), "missing {k}");
        }
        assert_eq!(v0["R11"], 0.8);
        assert!(v["variants"][1]["m1"].is_null());
        // ... and reads back, null as NaN.
        let back: Summary =
            serde_json::from_slice(&std::fs::read(d.path().join("summary.json")).unwrap()).unwrap();
        assert_eq!(back.variants[0], summary().variants[0]);
        assert!(back.variants[1].m1.is_nan() && !back.variants[1].has_estimate);
        assert!(d.path().join("summary.md").exists());
    }

    #[test]
    fn campaign_json_round_trips_the_resolved_variants() {
        let c = crate::Campaign::from_toml(
            "name = \"t\"\nseed = 7\n[[variants]]\nname = \"a\"\npreset = \"basic-0.05\"\n[[variants]]\nname = \"b\"\npreset = \"doublesky-0.02\"\n[regions]\ncount = 3\n",
        )
        .unwrap();
        let rc = c.resolve().unwrap();
        let d = tempfile::tempdir().unwrap();
        write_outputs(d.path(), &summary(), &rc).unwrap();
        let back: CampaignRecord =
            serde_json::from_slice(&std::fs::read(d.path().join(CAMPAIGN_JSON)).unwrap()).unwrap();
        assert_eq!(back, CampaignRecord::from_resolved(&rc));
        assert_eq!(back.seed, 7);
        assert_eq!(back.regions, rc.regions);
        assert_eq!(back.variants[1].sim.sky_level, 11428.72);
        assert_eq!(back.variants[0].sim.shear, 0.05);
        assert!(d.path().join("summary.json").exists());
        assert!(!d.path().join("campaign.tmp").exists());
    }
}
