//! Reading what a report needs: `summary.json`, the campaign (`campaign.json`, else
//! `campaign.toml`, else names only) and the row files.

use super::{ReportError, Result};
use crate::campaign::{Campaign, SimOverrides};
use crate::outputs::{CAMPAIGN_JSON, CampaignRecord, PairedReport, Summary, VariantReport};
use shearfarm::job::VariantSpec;
use shearfarm::measure::MeasureConfig;
use shearfarm::sim::SimSpec;
use std::path::{Path, PathBuf};

/// Where the variants' specifications came from.
#[derive(Clone, Debug, PartialEq)]
pub enum CampaignSource {
    /// `campaign.json` written by the coordinator.
    Json(PathBuf),
    /// A campaign file (TOML), e.g. the `campaign.toml` of `run`, or the coordinator's
    /// `GetCampaign` answer.
    Toml(String),
    /// Neither: only the names and shears of the summary are known.
    NamesOnly,
}

/// One variant of a report: its summary line and, when known, its specification.
#[derive(Clone, Debug)]
pub struct ReportVariant {
    /// Index of the variant in the campaign (the `variant` column of the rows).
    pub index: usize,
    /// The summary entry (m, c, errors, objects).
    pub summary: VariantReport,
    /// Simulation and measurement (None when the campaign is unknown).
    pub spec: Option<VariantSpec>,
}

impl ReportVariant {
    /// Variant name.
    pub fn name(&self) -> &str {
        &self.summary.name
    }

    /// The metacal step of the variant (the default 0.01 when the campaign is unknown).
    pub fn step(&self) -> f64 {
        self.spec
            .as_ref()
            .map_or(MeasureConfig::default().step(), |s| s.measure.step())
    }
}

/// Everything a report draws from.
#[derive(Clone, Debug)]
pub struct ReportData {
    /// Campaign name.
    pub campaign: String,
    /// Whether the summary is final (campaign complete).
    pub is_final: bool,
    /// Replicates of the bootstrap behind the errors (0 when unknown, e.g. a live summary).
    pub bootstrap_replicates: usize,
    /// Variants in campaign order.
    pub variants: Vec<ReportVariant>,
    /// Where the specifications came from.
    pub source: CampaignSource,
    /// The resolved campaign, when known.
    pub record: Option<CampaignRecord>,
    /// `<out>/rows` when reading an output directory (None from `--addr`).
    pub rows_dir: Option<PathBuf>,
    /// Messages about fallbacks (shown by the command and in `report.md`).
    pub notes: Vec<String>,
    /// Paired differences against the reference variant (`summary.json` `paired`; empty
    /// from a live summary or with one variant).
    pub paired: Vec<PairedReport>,
}

impl ReportData {
    /// Builds the report data from a summary and an optional resolved campaign. Checks that at
    /// least one variant has an estimate.
    ///
    /// # Errors
    /// [`ReportError::NoFinishedVariants`] (naming `summary_path`) when none has.
    pub fn new(
        summary: Summary,
        record: Option<CampaignRecord>,
        source: CampaignSource,
        summary_path: &Path,
    ) -> Result<ReportData> {
        let mut notes = Vec::new();
        let mut variants = Vec::with_capacity(summary.variants.len());
        for (i, v) in summary.variants.iter().enumerate() {
            let (index, spec) = match &record {
                Some(r) => match r.variants.iter().position(|s| s.name == v.name) {
                    Some(k) => (k, Some(r.variants[k].clone())),
                    None => {
                        notes.push(format!(
                            "variant `{}` of the summary is not in the campaign; its specification is unknown",
                            v.name
                        ));
                        (i, None)
                    }
                },
                None => (i, None),
            };
            variants.push(ReportVariant {
                index,
                summary: v.clone(),
                spec,
            });
        }
        if !variants.iter().any(|v| v.summary.has_estimate) {
            let detail = if variants.is_empty() {
                "it lists no variants".to_string()
            } else {
                variants
                    .iter()
                    .map(|v| {
                        format!(
                            "`{}`: {} objects kept, {} of {} jobs done, {} failed",
                            v.name(),
                            v.summary.n_objects,
                            v.summary.jobs_done,
                            v.summary.jobs_total,
                            v.summary.jobs_failed
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ")
            };
            return Err(ReportError::NoFinishedVariants {
                path: summary_path.to_owned(),
                detail,
            });
        }
        if source == CampaignSource::NamesOnly {
            notes.push(
                "no campaign.json or campaign.toml: galaxy, PSF and sky level are unknown (shown as `?`)"
                    .into(),
            );
        }
        Ok(ReportData {
            campaign: summary.campaign,
            is_final: summary.is_final,
            bootstrap_replicates: summary.bootstrap_replicates,
            variants,
            source,
            record,
            rows_dir: None,
            notes,
            paired: summary.paired,
        })
    }

    /// The variants that have an estimate.
    pub fn finished(&self) -> impl Iterator<Item = &ReportVariant> {
        self.variants.iter().filter(|v| v.summary.has_estimate)
    }
}

fn read_text(path: &Path, what: &str) -> Result<Option<String>> {
    match std::fs::read_to_string(path) {
        Ok(t) => Ok(Some(t)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(ReportError::Parse {
            path: path.to_owned(),
            message: format!("cannot read {what}: {e}"),
        }),
    }
}

/// Reads `summary.json` of an output directory.
///
/// # Errors
/// [`ReportError::Missing`] when it does not exist (the campaign has not finished, or `dir` is
/// not an output directory), [`ReportError::Parse`] when it does not parse.
pub fn read_summary(dir: &Path) -> Result<Summary> {
    let path = dir.join("summary.json");
    let text = read_text(&path, "the summary")?.ok_or_else(|| ReportError::Missing {
        path: path.clone(),
        what: "the final m/c summary, written when a campaign finishes; is the campaign finished and is this its output directory?".into(),
    })?;
    serde_json::from_str(&text).map_err(|e| ReportError::Parse {
        path,
        message: format!("not a shearfarm summary: {e}"),
    })
}

/// Expands a campaign file into its record, like [`Campaign::resolve`] but without validating
/// the simulation specs (so a report can describe a variant this build cannot simulate, e.g. a
/// PSF it does not implement). Resolution errors other than validation still fail.
///
/// # Errors
/// Parse errors and unknown presets, as text.
pub fn record_from_toml(text: &str) -> std::result::Result<CampaignRecord, String> {
    let c = Campaign::from_toml(text).map_err(|e| e.to_string())?;
    if let Ok(rc) = c.resolve() {
        return Ok(CampaignRecord::from_resolved(&rc));
    }
    // Lenient expansion: presets and specs as written, defaults as `resolve` applies them.
    let lookup = |preset: Option<&str>,
                  sim: Option<&SimOverrides>,
                  inherited: Option<&SimSpec>|
     -> Option<SimSpec> {
        let base = match preset {
            Some(p) => shearfarm::sim::preset(p),
            None => inherited.cloned(),
        };
        match sim {
            Some(t) => base.unwrap_or_default().overlaid(&t.0).ok(),
            None => base,
        }
    };
    let default_sim = lookup(c.preset.as_deref(), c.sim.as_ref(), None);
    let mut variants = Vec::new();
    if c.variants.is_empty() {
        let sim = default_sim
            .clone()
            .ok_or("no variants and no known top-level preset or sim")?;
        variants.push(VariantSpec {
            name: c.preset.clone().unwrap_or_else(|| c.name.clone()),
            sim,
            measure: MeasureConfig::default(),
        });
    }
    for (i, v) in c.variants.iter().enumerate() {
        let sim =
            lookup(v.preset.as_deref(), v.sim.as_ref(), default_sim.as_ref()).ok_or_else(|| {
                format!(
                    "variants[{i}] (`{}`): unknown preset {:?} and no sim",
                    v.name, v.preset
                )
            })?;
        variants.push(VariantSpec {
            name: v.name.clone(),
            sim,
            measure: v.measure.clone(),
        });
    }
    let regions = match &c.regions.pixels {
        Some(p) => p.clone(),
        None => {
            crate::campaign::regions_near(c.regions.centre[0], c.regions.centre[1], c.regions.count)
        }
    };
    let objects = match c.density_per_arcmin2 {
        Some(d) => (d * crate::campaign::NSIDE512_PIXEL_AREA_ARCMIN2).round() as u32,
        None => c.objects_per_region,
    };
    Ok(CampaignRecord {
        format_version: crate::outputs::CAMPAIGN_JSON_VERSION,
        name: c.name.clone(),
        seed: c.seed,
        realisations: c.realisations,
        objects_per_region: objects,
        regions,
        variants,
        bootstrap_replicates: c.output.bootstrap_replicates,
        bootstrap_seed: c.bootstrap_seed(),
    })
}

/// Reads the campaign of an output directory: `campaign.json`, else `campaign.toml`, else
/// nothing (names only). A file that exists but does not parse is an error naming it.
///
/// # Errors
/// [`ReportError::Parse`].
pub fn read_campaign(dir: &Path) -> Result<(Option<CampaignRecord>, CampaignSource)> {
    let json = dir.join(CAMPAIGN_JSON);
    if let Some(text) = read_text(&json, "the campaign")? {
        let r: CampaignRecord = serde_json::from_str(&text).map_err(|e| ReportError::Parse {
            path: json.clone(),
            message: format!("not a shearfarm campaign record: {e}"),
        })?;
        return Ok((Some(r), CampaignSource::Json(json)));
    }
    let toml_path = dir.join("campaign.toml");
    if let Some(text) = read_text(&toml_path, "the campaign file")? {
        let r = record_from_toml(&text).map_err(|message| ReportError::Parse {
            path: toml_path.clone(),
            message,
        })?;
        return Ok((
            Some(r),
            CampaignSource::Toml(toml_path.display().to_string()),
        ));
    }
    Ok((None, CampaignSource::NamesOnly))
}

/// Reads an output directory: summary, campaign, and the location of the rows.
///
/// # Errors
/// See [`read_summary`], [`read_campaign`], [`ReportData::new`].
pub fn load_dir(dir: &Path) -> Result<ReportData> {
    let summary = read_summary(dir)?;
    let (record, source) = read_campaign(dir)?;
    let mut data = ReportData::new(summary, record, source, &dir.join("summary.json"))?;
    data.rows_dir = Some(dir.join("rows"));
    Ok(data)
}

/// The row files of the report's output directory.
///
/// # Errors
/// [`ReportError::Invalid`] without an output directory (report from `--addr`),
/// [`ReportError::Missing`] when `rows/` holds no row file.
pub fn row_files(data: &ReportData) -> Result<Vec<PathBuf>> {
    let dir = data.rows_dir.as_ref().ok_or_else(|| {
        ReportError::Invalid(
            "the binned residuals, histograms and inspect need the row files: run the report on the output directory (--out DIR), not --addr".into(),
        )
    })?;
    let files = crate::rowfile::readable_files(dir)?;
    if files.is_empty() {
        return Err(ReportError::Missing {
            path: dir.join("job-*.rows"),
            what: "the committed rows of the campaign".into(),
        });
    }
    Ok(files)
}
