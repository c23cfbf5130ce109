//! `shearfarm-worker measure-meds FILE`: measure every object of one MEDS file without a
//! coordinator and write a FITS shape catalog (see `shearfarm::catalog`).
//!
//! The measurement is the campaign default (`MeasureConfig::default()`: the paper's metacal +
//! LM `gauss` fit) unless `--variant-preset` or `--measure-config` says otherwise. Objects are
//! measured in parallel (rayon) in chunks, so memory is bounded by the chunk size; a failure
//! to read or measure one object becomes flags on its row (`BAD_INPUT`, `METACAL_FAILURE`...),
//! never an abort. When the file has a `noise_cutouts` HDU its noise images are used for
//! metacal's noise symmetrisation (ngmix's `use_noise_image`; `metacal.use_noise_image = true`
//! is the default), else a noise field is drawn from the weight map with the object's
//! `(seed, region, id, variant)` stream, as in simulated jobs.
//!
//! The row's `object` is the file's `id` (which must lie in `0..2^32`; see
//! `shearfarm::job_meds`), `region` is `--region` (default 0), `realisation` is
//! `--realisation` (default 0), truth columns are NaN.

use anyhow::{Context, bail};
use shearfarm::ShapeRow;
use shearfarm::catalog::{CatalogMeta, CatalogWriter};
use shearfarm::job_meds::{MedsJob, MedsJobReader, MedsPsf, ReadFailure};
use shearfarm::measure::{MeasureConfig, Method};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// PSF source on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PsfArg {
    /// The file's `psf` HDU.
    FromFile,
    /// The built-in Roman PSF model, by the file's `sca` column.
    Roman,
}

/// Measurement presets of `--variant-preset`.
pub const PRESETS: &[&str] = &["default", "admom"];

/// Arguments of `measure-meds`.
#[derive(Clone, Debug, clap::Args)]
pub struct MeasureMedsArgs {
    /// MEDS file (`.fits`, `.fits.gz`, `.fits.fz`).
    pub file: PathBuf,
    /// PSF source.
    #[arg(long, value_enum, default_value = "from-file")]
    pub psf: PsfArg,
    /// Measurement preset: `default` (the paper's: metacal + LM gauss fit) or `admom`.
    #[arg(long, conflicts_with = "measure_config")]
    pub variant_preset: Option<String>,
    /// Measurement configuration file (TOML; the fields of a campaign's `[variants.measure]`).
    #[arg(long)]
    pub measure_config: Option<PathBuf>,
    /// File rows to measure: `A..B` (B excluded), `A..=B`, `A..`, `..B` or one index `A`.
    #[arg(long)]
    pub objects: Option<String>,
    /// Output catalog (default `<FILE name without .fits…>_shapes.fits` in the current dir).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Measure the coadd cutout (index 0) instead of the single-epoch cutouts.
    #[arg(long)]
    pub use_coadd: bool,
    /// Seed of the metacal noise streams.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Region id written into the rows.
    #[arg(long, default_value_t = 0)]
    pub region: u64,
    /// Shear realisation written into the rows (0..3).
    #[arg(long, default_value_t = 0)]
    pub realisation: u8,
    /// Compute threads (default: all available).
    #[arg(long)]
    pub threads: Option<usize>,
    /// No progress line.
    #[arg(long)]
    pub quiet: bool,
}

/// Parses `--objects` against `n` rows.
pub fn parse_range(s: &str, n: usize) -> anyhow::Result<std::ops::Range<usize>> {
    let num = |t: &str| -> anyhow::Result<usize> {
        t.trim()
            .parse()
            .with_context(|| format!("--objects {s}: `{t}` is not an index"))
    };
    let r = if let Some((a, b)) = s.split_once("..=") {
        let a = if a.is_empty() { 0 } else { num(a)? };
        a..num(b)? + 1
    } else if let Some((a, b)) = s.split_once("..") {
        let a = if a.is_empty() { 0 } else { num(a)? };
        let b = if b.is_empty() { n } else { num(b)? };
        a..b
    } else {
        let a = num(s)?;
        a..a + 1
    };
    if r.start > r.end || r.end > n {
        bail!("--objects {s}: range {r:?} not within the file's {n} objects");
    }
    Ok(r)
}

/// The measurement configuration the arguments ask for.
pub fn measure_config(a: &MeasureMedsArgs) -> anyhow::Result<MeasureConfig> {
    if let Some(p) = &a.measure_config {
        let text = std::fs::read_to_string(p).with_context(|| format!("{}", p.display()))?;
        return shearfarm::job_meds::measure_config_from_toml(&text)
            .with_context(|| format!("{}", p.display()));
    }
    match a.variant_preset.as_deref() {
        None | Some("default") => Ok(MeasureConfig::default()),
        Some("admom") => Ok(MeasureConfig {
            method: Method::Admom,
            ..MeasureConfig::default()
        }),
        Some(x) => bail!(
            "--variant-preset {x}: unknown (known: {})",
            PRESETS.join(", ")
        ),
    }
}

fn default_out(file: &Path) -> PathBuf {
    let name = file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "meds".into());
    let stem = [".fits.fz", ".fits.gz", ".fits", ".fz"]
        .iter()
        .find_map(|s| name.strip_suffix(s))
        .unwrap_or(&name);
    PathBuf::from(format!("{stem}_shapes.fits"))
}

/// Summary of a `measure-meds` run.
#[derive(Clone, Debug, PartialEq)]
pub struct MeasureSummary {
    /// Catalog written.
    pub out: PathBuf,
    /// Objects measured.
    pub objects: u64,
    /// Objects with any flag set.
    pub flagged: u64,
    /// Flag counts by bit and the first read-failure reasons.
    pub tally: shearfarm::job_meds::FlagTally,
    /// Mean R11 = ⟨(g1[1p] − g1[1m]) / 2·step⟩ over unflagged objects (NaN when none).
    pub r11: f64,
    /// Mean R22 likewise.
    pub r22: f64,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// Measures the file and writes the catalog (the library entry point of the subcommand).
///
/// # Errors
/// An unreadable file (named), bad arguments, a failure writing the catalog. Per-object
/// problems are flags, not errors.
pub fn measure_file(a: &MeasureMedsArgs) -> anyhow::Result<MeasureSummary> {
    use rayon::prelude::*;
    let t0 = Instant::now();
    let cfg = measure_config(a)?;
    cfg.validate().context("measurement configuration")?;
    if a.realisation >= shearfarm::job::N_REALISATIONS {
        bail!("--realisation {} not in 0..=3", a.realisation);
    }
    let job = MedsJob {
        files: vec![a.file.clone()],
        psf: match a.psf {
            PsfArg::FromFile => MedsPsf::FromFile,
            PsfArg::Roman => MedsPsf::Roman,
        },
        use_coadd: a.use_coadd,
    };
    let reader = MedsJobReader::open(&job)?;
    let n = reader.n_rows();
    let range = match &a.objects {
        Some(s) => parse_range(s, n)?,
        None => 0..n,
    };
    let out = a.out.clone().unwrap_or_else(|| default_out(&a.file));
    let meta = CatalogMeta {
        campaign: "measure-meds".into(),
        seed: a.seed,
        shear_step: cfg.step(),
        source: "meds".into(),
        variants: vec![(
            a.variant_preset.clone().unwrap_or_else(|| "default".into()),
            f64::NAN,
        )],
    };
    let mut writer = CatalogWriter::create(&out, &meta)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()
        .context("building the thread pool")?;
    let done = AtomicU64::new(0);
    let total = range.len() as u64;
    let (mut flagged, mut r11, mut r22, mut n_ok) = (0u64, 0.0, 0.0, 0u64);
    let mut tally = shearfarm::job_meds::FlagTally::default();
    let step = cfg.step();
    let mut last_print = Instant::now();
    let chunk = 4 * shearfarm::catalog::CHUNK_ROWS;
    let mut start = range.start;
    while start < range.end {
        let end = (start + chunk).min(range.end);
        let rows: Vec<(ShapeRow, Option<ReadFailure>)> = pool.install(|| {
            (start..end)
                .into_par_iter()
                .map(|row| {
                    let r = reader.measure_row_why(row, &cfg, a.seed, a.region, a.realisation, 0);
                    done.fetch_add(1, Ordering::Relaxed);
                    r
                })
                .collect()
        });
        for (r, why) in &rows {
            tally.add(r.flags(), why.as_ref());
            writer.push(r)?;
            if r.flags() != 0 {
                flagged += 1;
            } else {
                let (p, m) = (
                    r.get(shearfarm::MetacalType::P1),
                    r.get(shearfarm::MetacalType::M1),
                );
                let (p2, m2) = (
                    r.get(shearfarm::MetacalType::P2),
                    r.get(shearfarm::MetacalType::M2),
                );
                r11 += (p.g[0] - m.g[0]) / (2.0 * step);
                r22 += (p2.g[1] - m2.g[1]) / (2.0 * step);
                n_ok += 1;
            }
        }
        if !a.quiet && (last_print.elapsed() > Duration::from_secs(1) || end == range.end) {
            last_print = Instant::now();
            let d = done.load(Ordering::Relaxed);
            let rate = d as f64 / t0.elapsed().as_secs_f64().max(1e-9);
            eprint!("\rmeasured {d}/{total} objects ({rate:.1}/s), {flagged} flagged   ");
        }
        start = end;
    }
    if !a.quiet {
        eprintln!();
    }
    let objects = writer.count();
    writer.finish()?;
    let k = n_ok.max(1) as f64;
    let nan_if_none = |x: f64| if n_ok == 0 { f64::NAN } else { x / k };
    Ok(MeasureSummary {
        out,
        objects,
        flagged,
        tally,
        r11: nan_if_none(r11),
        r22: nan_if_none(r22),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Runs the subcommand: measures, writes the catalog, prints the summary.
///
/// # Errors
/// As [`measure_file`].
pub fn run(a: MeasureMedsArgs) -> anyhow::Result<()> {
    let s = measure_file(&a)?;
    println!(
        "{}: {} objects, {} flagged, mean R11 {:.4}, R22 {:.4}, {:.1} s -> {}",
        a.file.display(),
        s.objects,
        s.flagged,
        s.r11,
        s.r22,
        s.seconds,
        s.out.display()
    );
    for line in flag_report(&s.tally) {
        println!("{line}");
    }
    Ok(())
}

/// The lines after the summary: flag counts by bit, the first reasons, and the `--use-coadd`
/// hint when no object has single-epoch cutouts (empty when nothing was flagged).
pub fn flag_report(t: &shearfarm::job_meds::FlagTally) -> Vec<String> {
    let mut out = Vec::new();
    if t.flagged == 0 {
        return out;
    }
    out.push(format!("flagged objects by flag: {}", t.counts_line()));
    if !t.reasons.is_empty() {
        out.push(format!("first {} reasons:", t.reasons.len()));
        out.extend(t.reasons.iter().map(|r| format!("  {r}")));
    }
    if t.no_epoch_cutouts() {
        out.push(
            "no object has single-epoch cutouts (every object has only the coadd, cutout 0): rerun with --use-coadd to measure the coadd".into(),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges() {
        assert_eq!(parse_range("2..5", 10).unwrap(), 2..5);
        assert_eq!(parse_range("2..=5", 10).unwrap(), 2..6);
        assert_eq!(parse_range("..3", 10).unwrap(), 0..3);
        assert_eq!(parse_range("7..", 10).unwrap(), 7..10);
        assert_eq!(parse_range("4", 10).unwrap(), 4..5);
        assert!(parse_range("4..11", 10).is_err());
        assert!(parse_range("x", 10).is_err());
        assert!(parse_range("5..2", 10).is_err());
    }

    #[test]
    fn default_output_names() {
        assert_eq!(
            default_out(Path::new("/d/f_123.fits.fz")),
            PathBuf::from("f_123_shapes.fits")
        );
        assert_eq!(
            default_out(Path::new("g.fits.gz")),
            PathBuf::from("g_shapes.fits")
        );
    }
}
