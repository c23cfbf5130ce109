//! The campaign file (TOML): what to simulate and measure, where, how many times, and the
//! farm's timing. [`Campaign::from_toml`] parses, [`Campaign::resolve`] validates and expands it
//! into the job list; [`template`] prints a complete, commented file to start from.
//!
//! The campaign model is pure (no I/O beyond reading the file and, for a MEDS source, listing
//! its files), so both the coordinator and a worker running one job on its own
//! (`shearfarm-worker run-job`, batch mode) resolve a campaign file the same way; the
//! coordinator re-exports this module as `shearfarm_coordinator::campaign`.

use crate::job::{JobKey, JobSpec, VariantSpec};
use crate::measure::MeasureConfig;
use crate::sim::SimSpec;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

pub mod paired;
pub mod position;
pub mod source;
pub use source::{MedsLayout, SourceKind, SourceSettings};
pub mod limits;
mod template;
pub use template::{CAMPAIGN_PRESETS, PAPER_SIMPLE_VARIANTS, TemplateOptions, template};

/// HEALPix depth of a region: nside = 512 = 2^9.
pub const REGION_DEPTH: u8 = 9;
/// Number of nside-512 pixels on the sphere (12 · 512²).
pub const N_PIXELS: u64 = 12 * 512 * 512;
/// Default field centre (lon, lat) in degrees (an arbitrary southern-sky field, away from the
/// Galactic plane).
pub const DEFAULT_CENTRE: [f64; 2] = [9.5, -44.0];

/// A campaign file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// The file could not be read.
    #[error("cannot read campaign file {path} (check the path)")]
    Read {
        /// Path.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax or type error (names the key and line).
    #[error("campaign file: {0}")]
    Parse(#[source] Box<toml::de::Error>),
    /// A field has an invalid value.
    #[error("campaign field `{field}`: {reason}")]
    Invalid {
        /// Dotted field path, e.g. `lease.ttl_s`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// An error of a campaign file, with the file and (when known) the `:line:column` and the
    /// offending line (`campaign::position`).
    #[error("{}{at}: {message}", path.display())]
    File {
        /// The campaign file.
        path: PathBuf,
        /// `:line:column`, or empty.
        at: String,
        /// The error, with the offending line.
        message: String,
    },
}

/// Which estimator the final summary uses (`output.final_estimator`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FinalEstimator {
    /// Exact up to `output.exact_max_objects` objects per variant, Poisson above.
    #[default]
    Auto,
    /// Exact paired multinomial bootstrap (O(objects) memory while it runs).
    Exact,
    /// Poisson bootstrap over whole objects (O(replicates) memory).
    Poisson,
}

impl FinalEstimator {
    /// Whether the exact estimator is used for `objects` objects per variant.
    pub fn use_exact(self, objects: u64, exact_max_objects: u64) -> bool {
        match self {
            FinalEstimator::Exact => true,
            FinalEstimator::Poisson => false,
            FinalEstimator::Auto => objects <= exact_max_objects,
        }
    }
}

/// A campaign file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Campaign {
    /// Campaign name (shown in progress and reports).
    pub name: String,
    /// Campaign seed: every random draw of every job is keyed by it.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Reference variant of the paired differences (Δm, Δc of every other variant against it
    /// in the summary; see [`paired`]). Default: the first variant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paired_reference: Option<String>,
    /// Default simulation preset for variants that name neither `preset` nor `sim`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Default simulation: the fields of a `[sim]` table laid over `preset` (or over
    /// basic-0.02 when there is no `preset`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim: Option<SimOverrides>,
    /// Measurement variants (rows of the paper's Table 3). Empty: one variant named after the
    /// default preset, with the default measurement.
    #[serde(default)]
    pub variants: Vec<VariantEntry>,
    /// Sky regions.
    #[serde(default)]
    pub regions: Regions,
    /// Shear realisations per region, 1..=4 (indices 0..n of (+g,0), (−g,0), (0,+g), (0,−g));
    /// m and c need all 4.
    #[serde(default = "default_realisations")]
    pub realisations: u8,
    /// Objects simulated per region (per variant).
    #[serde(default = "default_objects")]
    pub objects_per_region: u32,
    /// Object density in objects per arcmin²; when set it replaces `objects_per_region` by
    /// `round(density × area of an nside-512 pixel)` (≈ 47.21 arcmin²; the paper's ~1900 per
    /// pixel is ≈ 40 per arcmin²).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub density_per_arcmin2: Option<f64>,
    /// Lease and retry timing.
    #[serde(default)]
    pub lease: LeaseSettings,
    /// Outputs and the final bootstrap.
    #[serde(default)]
    pub output: OutputSettings,
    /// Measure existing MEDS files instead of simulating (see [`source`]); regions and
    /// objects then come from the files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<SourceSettings>,
}

/// A `[sim]` or `[variants.sim]` table: the simulation fields it names, laid over a base
/// simulation ([`SimSpec::with_overrides`]: nested tables merge field by field unless their
/// `kind` changes). Fields it does not name keep the base's values, so a table cannot unset an
/// optional field the base sets (e.g. realsize-0.02's `size`): name another base instead.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SimOverrides(pub toml::Table);

impl From<&SimSpec> for SimOverrides {
    /// Every field of `spec` that it writes (its unset optional fields are not written, and
    /// so come from the base it is laid over).
    fn from(spec: &SimSpec) -> Self {
        SimOverrides(toml::Table::try_from(spec).expect("a SimSpec serialises to a TOML table"))
    }
}

/// One measurement variant of a campaign file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantEntry {
    /// Name shown in tables.
    pub name: String,
    /// Simulation preset (see `shearfarm::sim::PRESETS`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Simulation fields laid over the variant's `preset`, else over the campaign's default
    /// simulation (top-level `preset` and `[sim]`), else over basic-0.02: `[variants.sim]
    /// psf_oversample = 3` under `preset = "realsize-0.02"` is realsize-0.02 with that one
    /// field changed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim: Option<SimOverrides>,
    /// Measurement configuration.
    #[serde(default)]
    pub measure: MeasureConfig,
}

/// Which regions a campaign covers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Regions {
    /// The `count` nside-512 nested pixels nearest `centre` (ignored when `pixels` is set).
    #[serde(default = "default_region_count")]
    pub count: u32,
    /// Field centre (lon, lat) in degrees.
    #[serde(default = "default_centre")]
    pub centre: [f64; 2],
    /// Explicit nside-512 nested pixel list (overrides `count`/`centre`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixels: Option<Vec<u64>>,
}

impl Default for Regions {
    fn default() -> Self {
        Regions {
            count: default_region_count(),
            centre: DEFAULT_CENTRE,
            pixels: None,
        }
    }
}

/// Lease and retry timing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LeaseSettings {
    /// Lease time-to-live, seconds: a lease not heartbeated for this long is lost.
    pub ttl_s: f64,
    /// Heartbeat interval workers are told to use, seconds (≤ ttl_s / 2).
    pub heartbeat_s: f64,
    /// Job errors tolerated before a job fails permanently.
    pub max_attempts: u32,
    /// Lost leases (worker died) tolerated before a job fails permanently.
    pub max_worker_lost: u32,
    /// After a coordinator restart, outstanding leases get at least this long, seconds.
    pub restart_grace_s: f64,
    /// A heartbeat extends the lease only if the job's rows done advanced within this many
    /// seconds (a hung computation loses its lease); 0 = no progress check.
    pub stall_s: f64,
    /// Wall-time limit of one attempt, seconds: past it heartbeats no longer extend the
    /// lease, which then expires and counts as lost; 0 = no limit.
    pub max_job_s: f64,
}

impl Default for LeaseSettings {
    fn default() -> Self {
        LeaseSettings {
            ttl_s: 60.0,
            heartbeat_s: 15.0,
            max_attempts: 3,
            max_worker_lost: 10,
            restart_grace_s: 120.0,
            stall_s: 900.0,
            max_job_s: 0.0,
        }
    }
}

/// Outputs and the final bootstrap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputSettings {
    /// Output directory: `rows/`, `summary.json`, `summary.md`.
    pub dir: PathBuf,
    /// Replicates of the final paired bootstrap.
    pub bootstrap_replicates: usize,
    /// Seed of the final bootstrap (default: the campaign seed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bootstrap_seed: Option<u64>,
    /// Replicates of the Poisson bootstrap behind the live error shown in progress (cost
    /// O(replicates) per row; 0 = point estimate only).
    pub live_replicates: usize,
    /// Estimator of the final summary: `auto` (exact up to `exact_max_objects` objects per
    /// variant, Poisson bootstrap above), `exact` or `poisson`.
    pub final_estimator: FinalEstimator,
    /// Objects per variant up to which `auto` uses the exact paired bootstrap (its memory,
    /// about 220 bytes per object, is held while the final summary is computed).
    pub exact_max_objects: u64,
}

impl Default for OutputSettings {
    fn default() -> Self {
        OutputSettings {
            dir: PathBuf::from("shearfarm-out"),
            bootstrap_replicates: 200,
            bootstrap_seed: None,
            live_replicates: 50,
            final_estimator: FinalEstimator::Auto,
            exact_max_objects: 10_000_000,
        }
    }
}

fn default_seed() -> u64 {
    1
}
fn default_realisations() -> u8 {
    4
}
/// Area of one HEALPix nside-512 pixel in arcmin²: 4π sr / (12·512²).
pub const NSIDE512_PIXEL_AREA_ARCMIN2: f64 = 4.0
    * std::f64::consts::PI
    * (180.0 * 60.0 / std::f64::consts::PI)
    * (180.0 * 60.0 / std::f64::consts::PI)
    / (12.0 * 512.0 * 512.0);

fn default_objects() -> u32 {
    200
}
fn default_region_count() -> u32 {
    480
}
fn default_centre() -> [f64; 2] {
    DEFAULT_CENTRE
}

/// A validated campaign expanded into its regions, variants and jobs.
#[derive(Clone, Debug)]
pub struct ResolvedCampaign {
    /// The campaign as parsed.
    pub campaign: Campaign,
    /// Region ids in campaign order.
    pub regions: Vec<u64>,
    /// Variants in index order (the `variant` column of the rows).
    pub variants: Vec<VariantSpec>,
    /// The MEDS files of a `[source] kind = "meds"` campaign.
    pub meds: Option<MedsLayout>,
    /// Index of the reference variant of the paired differences (None: fewer than two
    /// variants).
    pub paired_reference: Option<usize>,
}

impl ResolvedCampaign {
    /// Every job key, region-major.
    pub fn job_keys(&self) -> Vec<JobKey> {
        let mut keys = Vec::with_capacity(self.regions.len() * self.campaign.realisations as usize);
        for &region in &self.regions {
            for realisation in 0..self.campaign.realisations {
                keys.push(JobKey {
                    region,
                    realisation,
                });
            }
        }
        keys
    }

    /// The spec of one job.
    pub fn job_spec(&self, key: JobKey) -> JobSpec {
        JobSpec {
            campaign_seed: self.campaign.seed,
            region: key.region,
            realisation: key.realisation,
            n_objects: self.campaign.objects_per_region,
            variants: self.variants.clone(),
            meds: self.meds.as_ref().and_then(|m| m.job(key)),
        }
    }

    /// Rows one job produces.
    pub fn rows_per_job(&self) -> u64 {
        self.campaign.objects_per_region as u64 * self.variants.len() as u64
    }

    /// Whether `key` is a job of this campaign.
    pub fn contains(&self, key: JobKey) -> bool {
        key.realisation < self.campaign.realisations && self.regions.contains(&key.region)
    }
}

/// The `count` nside-512 nested pixels nearest the field centre (lon, lat in degrees).
pub fn regions_near(lon_deg: f64, lat_deg: f64, count: u32) -> Vec<u64> {
    crate::sim::regions_near(lon_deg, lat_deg, count as usize)
}

/// Maps a `shearfarm` configuration error into a campaign error naming the full field path
/// (`variants[1].measure.metacal.step`); `what` is the section (`sim`, `measure`).
fn shared_err(prefix: &str, what: &str, e: crate::Error) -> CampaignError {
    match e {
        crate::Error::Config { field, message } => {
            let field = if field.starts_with(what) {
                field
            } else {
                format!("{what}.{field}")
            };
            invalid(format!("{prefix}{field}"), message)
        }
        e => invalid(format!("{prefix}{what}"), e.to_string()),
    }
}

pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> CampaignError {
    CampaignError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

/// The simulation of `preset` (else `inherited`, else basic-0.02 when `sim` is given) with the
/// fields of `sim` laid over it; `None` when there is neither a base nor a table.
fn resolve_sim(
    field: &str,
    preset: Option<&str>,
    sim: Option<&SimOverrides>,
    inherited: Option<&SimSpec>,
) -> Result<Option<SimSpec>, CampaignError> {
    let base = match preset {
        Some(p) => Some(crate::sim::preset(p).ok_or_else(|| {
            invalid(
                format!("{field}preset"),
                format!(
                    "unknown preset `{p}` (known: {})",
                    crate::sim::PRESETS.join(", ")
                ),
            )
        })?),
        None => inherited.cloned(),
    };
    match sim {
        None => Ok(base),
        Some(t) => base
            .unwrap_or_default()
            .with_overrides(&t.0)
            .map(Some)
            .map_err(|e| shared_err(field, "sim", e)),
    }
}

impl Campaign {
    /// Parses a campaign file (no validation beyond types; see [`resolve`](Self::resolve)).
    pub fn from_toml(text: &str) -> Result<Campaign, CampaignError> {
        toml::from_str(text).map_err(|e| CampaignError::Parse(Box::new(e)))
    }

    /// Reads and parses a campaign file (errors name the file and line: `position::in_file`).
    pub fn load(path: &std::path::Path) -> Result<(Campaign, String), CampaignError> {
        let text = std::fs::read_to_string(path).map_err(|source| CampaignError::Read {
            path: path.to_owned(),
            source,
        })?;
        let c = Campaign::from_toml(&text).map_err(|e| position::in_file(path, Some(&text), e))?;
        Ok((c, text))
    }

    /// [`Campaign::load`] and [`Campaign::validate`]: a validation error names the file and
    /// shows the offending line.
    pub fn load_valid(path: &std::path::Path) -> Result<(Campaign, String), CampaignError> {
        let (c, text) = Campaign::load(path)?;
        c.validate()
            .map_err(|e| position::in_file(path, Some(&text), e))?;
        Ok((c, text))
    }

    /// Validates every field; errors name the field (`lease.ttl_s`, `variants[1].preset`...).
    pub fn validate(&self) -> Result<(), CampaignError> {
        self.resolve().map(|_| ())
    }

    /// Validates and expands the campaign.
    pub fn resolve(&self) -> Result<ResolvedCampaign, CampaignError> {
        if self.name.trim().is_empty() {
            return Err(invalid("name", "must not be empty"));
        }
        let meds = match &self.source {
            Some(s) => Some(s.resolve(self.realisations.clamp(1, 4))?),
            None => None,
        };
        let mut default_sim = resolve_sim("", self.preset.as_deref(), self.sim.as_ref(), None)?;
        if meds.is_some() && default_sim.is_none() {
            // Only `shear` of the simulation spec is used for MEDS input (set below).
            default_sim = crate::sim::preset("basic-0.02");
        }
        let mut variants = Vec::new();
        if self.variants.is_empty() {
            let sim = default_sim.clone().ok_or_else(|| {
                invalid("variants", "no variants and no top-level `preset` or `sim`")
            })?;
            sim.validate().map_err(|e| shared_err("", "sim", e))?;
            let name = self.preset.clone().unwrap_or_else(|| self.name.clone());
            variants.push(VariantSpec {
                name,
                sim,
                measure: MeasureConfig::default(),
            });
        }
        for (i, v) in self.variants.iter().enumerate() {
            let field = format!("variants[{i}].");
            if v.name.trim().is_empty() {
                return Err(invalid(format!("{field}name"), "must not be empty"));
            }
            if self.variants[..i].iter().any(|w| w.name == v.name) {
                return Err(invalid(
                    format!("{field}name"),
                    format!("duplicate variant name `{}`", v.name),
                ));
            }
            let sim = resolve_sim(
                &field,
                v.preset.as_deref(),
                v.sim.as_ref(),
                default_sim.as_ref(),
            )?
            .ok_or_else(|| {
                invalid(
                    format!("{field}preset"),
                    "needs `preset` or `sim` (none at top level either)",
                )
            })?;
            sim.validate().map_err(|e| shared_err(&field, "sim", e))?;
            v.measure
                .validate()
                .map_err(|e| shared_err(&field, "measure", e))?;
            variants.push(VariantSpec {
                name: v.name.clone(),
                sim,
                measure: v.measure.clone(),
            });
        }
        let mut resolved_self = self.clone();
        if let (Some(src), Some(m)) = (&self.source, &meds) {
            for v in &mut variants {
                v.sim.shear = src.shear;
            }
            resolved_self.objects_per_region = m.n_objects;
        }
        if variants.len() > u16::MAX as usize {
            return Err(invalid("variants", "more than 65535 variants"));
        }
        if self.realisations == 0 || self.realisations > crate::job::N_REALISATIONS {
            return Err(invalid(
                "realisations",
                format!("{} not in 1..=4", self.realisations),
            ));
        }
        if let Some(d) = self.density_per_arcmin2.filter(|_| meds.is_none()) {
            if !(d.is_finite() && d > 0.0) {
                return Err(invalid(
                    "density_per_arcmin2",
                    format!("must be finite and > 0, got {d}"),
                ));
            }
            let n = (d * NSIDE512_PIXEL_AREA_ARCMIN2).round();
            if !(1.0..=u32::MAX as f64).contains(&n) {
                return Err(invalid(
                    "density_per_arcmin2",
                    format!("gives {n} objects per region; need 1..=2^32-1"),
                ));
            }
            resolved_self.objects_per_region = n as u32;
        }
        if resolved_self.objects_per_region == 0 {
            return Err(invalid("objects_per_region", "must be at least 1"));
        }
        let regions = match (&meds, &self.regions.pixels) {
            (Some(m), _) => m.regions(),
            (None, Some(p)) => {
                if p.is_empty() {
                    return Err(invalid(
                        "regions.pixels",
                        "must not be empty (omit it to use `count`)",
                    ));
                }
                let mut seen = std::collections::HashSet::new();
                for (i, &px) in p.iter().enumerate() {
                    if px >= N_PIXELS {
                        return Err(invalid(
                            format!("regions.pixels[{i}]"),
                            format!("{px} ≥ {N_PIXELS} (nside 512)"),
                        ));
                    }
                    if !seen.insert(px) {
                        return Err(invalid(
                            format!("regions.pixels[{i}]"),
                            format!("duplicate pixel {px}"),
                        ));
                    }
                }
                p.clone()
            }
            (None, None) => {
                let [lon, lat] = self.regions.centre;
                if !(lon.is_finite() && (0.0..360.0).contains(&lon)) {
                    return Err(invalid(
                        "regions.centre",
                        format!("longitude {lon} not in [0, 360)"),
                    ));
                }
                if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
                    return Err(invalid(
                        "regions.centre",
                        format!("latitude {lat} not in [-90, 90]"),
                    ));
                }
                if self.regions.count == 0 || self.regions.count as u64 > N_PIXELS {
                    return Err(invalid(
                        "regions.count",
                        format!("{} not in 1..={N_PIXELS}", self.regions.count),
                    ));
                }
                regions_near(lon, lat, self.regions.count)
            }
        };
        let l = &self.lease;
        if !(l.ttl_s.is_finite() && l.ttl_s >= 0.1) {
            return Err(invalid(
                "lease.ttl_s",
                format!("{} must be ≥ 0.1 s", l.ttl_s),
            ));
        }
        if !(l.heartbeat_s.is_finite() && l.heartbeat_s > 0.0 && l.heartbeat_s <= l.ttl_s / 2.0) {
            return Err(invalid(
                "lease.heartbeat_s",
                format!(
                    "{} must be in (0, ttl_s/2 = {}]",
                    l.heartbeat_s,
                    l.ttl_s / 2.0
                ),
            ));
        }
        if l.max_attempts == 0 {
            return Err(invalid("lease.max_attempts", "must be at least 1"));
        }
        if !(l.restart_grace_s.is_finite() && l.restart_grace_s >= 0.0) {
            return Err(invalid("lease.restart_grace_s", "must be ≥ 0"));
        }
        if !(l.stall_s.is_finite() && (l.stall_s == 0.0 || l.stall_s >= 2.0 * l.heartbeat_s)) {
            return Err(invalid(
                "lease.stall_s",
                format!(
                    "{} must be 0 (off) or at least 2 × heartbeat_s = {}",
                    l.stall_s,
                    2.0 * l.heartbeat_s
                ),
            ));
        }
        if !(l.max_job_s.is_finite() && l.max_job_s >= 0.0) {
            return Err(invalid("lease.max_job_s", "must be ≥ 0 (0 = no limit)"));
        }
        let o = &self.output;
        if o.dir.as_os_str().is_empty() {
            return Err(invalid("output.dir", "must not be empty"));
        }
        if o.bootstrap_replicates < 2 {
            return Err(invalid("output.bootstrap_replicates", "must be at least 2"));
        }
        let paired_reference =
            paired::reference_index(self.paired_reference.as_deref(), &variants)?;
        let rc = ResolvedCampaign {
            campaign: resolved_self,
            regions,
            variants,
            meds,
            paired_reference,
        };
        limits::check(&rc)?;
        Ok(rc)
    }

    /// Seed of the final bootstrap.
    pub fn bootstrap_seed(&self) -> u64 {
        self.output.bootstrap_seed.unwrap_or(self.seed)
    }
}

#[cfg(test)]
mod tests;
