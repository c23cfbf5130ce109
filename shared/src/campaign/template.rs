//! The commented campaign file that `shearfarm-coordinator campaign` prints (see
//! [`template`]): every field with its default, the variants of a preset or campaign preset.

use super::*;

/// A serde value as commented-out TOML under the table `prefix` (nested table headers are
/// prefixed too), for the template.
fn commented_tables<T: Serialize>(v: &T, prefix: &str) -> String {
    let text = toml::to_string(v).unwrap_or_default();
    let mut out = String::new();
    for line in text.lines() {
        if let Some(h) = line.strip_prefix('[') {
            let h = h.trim_start_matches('[');
            let brackets = line.len() - h.len();
            let open = &line[..brackets];
            out.push_str(&format!("# {open}{prefix}.{h}\n"));
        } else if line.is_empty() {
            out.push_str("#\n");
        } else {
            out.push_str(&format!("# {line}\n"));
        }
    }
    out
}

/// Options of the `campaign` template command.
#[derive(Clone, Debug)]
pub struct TemplateOptions {
    /// Preset name.
    pub preset: String,
    /// Region count.
    pub regions: u32,
    /// Objects per region.
    pub objects_per_region: u32,
    /// Output directory.
    pub out: PathBuf,
}

/// The variants of the `paper-simple` campaign preset: the five rows of the paper's Table 3,
/// in its order, then `realsize-0.02` (basic-0.02 with Roman's weak-lensing galaxy sizes,
/// issue 14).
pub const PAPER_SIMPLE_VARIANTS: &[&str] = &[
    "basic-0.02",
    "basic-0.05",
    "basic-0.1",
    "doublesky-0.02",
    "romanpsf-0.02",
    "realsize-0.02",
];

/// Campaign presets: a name for several simulation presets run as the variants of one
/// campaign (`shearfarm-coordinator campaign --preset paper-simple`).
pub const CAMPAIGN_PRESETS: &[(&str, &[&str])] = &[("paper-simple", PAPER_SIMPLE_VARIANTS)];

/// The simulation presets behind a template name: the variants of a campaign preset, or the
/// one simulation preset. Second value: the members this build does not know (a campaign
/// preset may name a simulation preset that is added later, e.g. `romanpsf-0.02`).
fn template_variants(name: &str) -> Result<(Vec<&str>, Vec<&str>), CampaignError> {
    let unknown = |what: &str| {
        invalid(
            "preset",
            format!(
                "unknown preset `{what}` (known: {}; campaign presets: {})",
                crate::sim::PRESETS.join(", "),
                CAMPAIGN_PRESETS
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )
    };
    match CAMPAIGN_PRESETS.iter().find(|(n, _)| *n == name) {
        Some((_, members)) => {
            let (known, missing): (Vec<&str>, Vec<&str>) = members
                .iter()
                .partition(|m| crate::sim::preset(m).is_some());
            if known.is_empty() {
                return Err(unknown(members[0]));
            }
            Ok((known, missing))
        }
        None if crate::sim::preset(name).is_some() => Ok((vec![name], Vec::new())),
        None => Err(unknown(name)),
    }
}

/// A complete, commented campaign file for a simulation preset (one variant) or a campaign
/// preset such as `paper-simple` (one variant per member); it parses back with
/// [`Campaign::from_toml`]. Members of a campaign preset this build does not know are left in
/// as a commented-out block saying so.
///
/// # Errors
/// [`CampaignError::Invalid`] for an unknown preset.
pub fn template(opt: &TemplateOptions) -> Result<String, CampaignError> {
    let (members, missing) = template_variants(&opt.preset)?;
    let sim = crate::sim::preset(members[0]).expect("template_variants checked it");
    let mut more_variants = String::new();
    for m in &members[1..] {
        more_variants.push_str(&format!(
            "\n[[variants]]\n# Name shown in tables.\nname = \"{m}\"\n# Simulation preset.\npreset = \"{m}\"\n"
        ));
    }
    for m in &missing {
        more_variants.push_str(&format!(
            "\n# Variant `{m}` (a row of the paper's Table 3) is left out: this build does not know the\n# preset `{m}`. Uncomment it once it does:\n# [[variants]]\n# name = \"{m}\"\n# preset = \"{m}\"\n"
        ));
    }
    let l = LeaseSettings::default();
    let o = OutputSettings::default();
    let m = MeasureConfig::default();
    let sim_commented = commented_tables(&sim, "variants.sim");
    let measure_commented = commented_tables(&m, "variants.measure");
    let out = opt
        .out
        .display()
        .to_string()
        .replace('\\', "\\\\")
        .replace('"', "\\\"");
    Ok(format!(
        r#"# shearfarm campaign file: regions x shear realisations = jobs, each job measured for every
# variant. Validate it with `shearfarm-coordinator serve --campaign FILE ...` (errors name the
# field). Every field below is shown with its default unless the command line set it.

# Campaign name, shown in progress displays and reports.
name = "{preset}"
# Campaign seed: every random draw (objects, noise, bootstrap) is keyed by it, so the same file
# gives the same rows and the same summary bit for bit.
seed = {seed}
# Shear realisations per region, 1..=4: (+g,0), (-g,0), (0,+g), (0,-g). m and c need all 4.
realisations = 4
# Objects simulated per region (per variant). The paper has ~1900 per nside-512 pixel.
objects_per_region = {objects}
# Or give a density instead, in objects per arcmin² (an nside-512 pixel is 47.21 arcmin²):
# density_per_arcmin2 = 40.0
# Paired experiments: the summary gives every other variant's dm1, dm2, dc1, dc2 against this
# reference variant, measured on the same objects and noise, with joint-bootstrap errors
# (docs/science.md). Default: the first variant.
# paired_reference = "{first}"

[regions]
# The `count` HEALPix nside-512 nested pixels nearest the field centre (one job per pixel and
# realisation). The paper's campaign is 480.
count = {regions}
# Field centre (longitude, latitude) in degrees.
centre = [{lon:?}, {lat:?}]
# Or an explicit list of nside-512 nested pixels, which overrides count and centre:
# pixels = [1234, 1235]

# One [[variants]] table per measurement variant (a row of the paper's Table 3). Each names a
# simulation `preset` ({presets}),
# may change some of its fields in a `[variants.sim]` table, and gives a measurement.
[[variants]]
# Name shown in tables.
name = "{first}"
# Simulation preset.
preset = "{first}"
# The preset expands to the following simulation spec (fields documented in
# shearfarm::sim::SimSpec). A [variants.sim] table changes only the fields it names (without a
# `preset`, those of the top-level `preset`, else of basic-0.02); uncomment and edit any:
# [variants.sim]
{sim_commented}
# The measurement (fields documented in shearfarm::measure::MeasureConfig; the defaults are
# the paper's: metacal step 0.01, Gaussian target, noise symmetrisation, LM `gauss` fit with
# priors). Uncomment and edit any of these defaults:
# [variants.measure]
{measure_commented}{more_variants}
[lease]
# Lease time-to-live, seconds: a job whose worker stops heartbeating for this long is requeued.
ttl_s = {ttl:?}
# Heartbeat interval workers are told to use, seconds (at most ttl_s / 2).
heartbeat_s = {hb:?}
# Job errors (a failure of the job itself) tolerated before the job fails for good.
max_attempts = {max_attempts}
# Lost leases (worker died, lease expired) tolerated before the job fails for good.
max_worker_lost = {max_lost}
# After a coordinator restart, leases still outstanding get at least this long, seconds, so
# workers that kept running can finish and upload.
restart_grace_s = {grace:?}

[output]
# Output directory: rows/ (one binary row file per job), summary.json, summary.md.
dir = "{out}"
# Replicates of the final paired bootstrap (objects resampled jointly across realisations).
bootstrap_replicates = {boot}
# Seed of the final bootstrap (default: the campaign seed).
# bootstrap_seed = {seed}
# Replicates of the Poisson bootstrap behind the live m +- error shown in progress (cost grows
# with it per row; 0 = point estimate only).
live_replicates = {live}
"#,
        preset = opt.preset,
        first = members[0],
        more_variants = more_variants,
        seed = default_seed(),
        objects = opt.objects_per_region,
        regions = opt.regions,
        lon = DEFAULT_CENTRE[0],
        lat = DEFAULT_CENTRE[1],
        presets = crate::sim::PRESETS.join(", "),
        sim_commented = sim_commented,
        measure_commented = measure_commented,
        ttl = l.ttl_s,
        hb = l.heartbeat_s,
        max_attempts = l.max_attempts,
        max_lost = l.max_worker_lost,
        grace = l.restart_grace_s,
        out = out,
        boot = o.bootstrap_replicates,
        live = o.live_replicates,
    ))
}
