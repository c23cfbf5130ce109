//! `shearfarm-coordinator export`: shape catalogs (FITS or CSV) from the committed row files.
//!
//! Reads `DIR/rows/job-*.rows` one row at a time ([`rowfile::for_each_row`]) and streams the
//! rows into a merged catalog (default `DIR/catalog.fits`) and optionally one catalog per job
//! (`PER_JOB/job-<region>-<r>.fits`, named like the row files). Memory does not grow with the
//! number of rows: the FITS writer buffers one chunk ([`shearfarm::catalog::CHUNK_ROWS`]).
//! The columns and header are described in [`shearfarm::catalog`]; the CSV has the same
//! columns with vector columns split into `name_0`, `name_1`, ...
//!
//! The header's campaign name, seed, metacal step and variant names/shears come from
//! `--campaign FILE` when given, else from `DIR/summary.json` (step assumed 0.01, the default),
//! else from the row files alone (seed; variants named `variant<k>`, shear NaN).
//!
//! Every output is written to a temporary file and renamed into place: a corrupt row file
//! stops the export with an error naming it, and no catalog is left half-written.

use crate::campaign::Campaign;
use crate::rowfile;
use anyhow::{Context, bail};
use shearfarm::ShapeRow;
use shearfarm::catalog::{CatalogMeta, CatalogWriter, Column, Kind, columns};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Output format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// FITS binary table (see `shearfarm::catalog`).
    Fits,
    /// Comma-separated values with a header line.
    Csv,
}

/// Arguments of `export`.
#[derive(Clone, Debug, clap::Args)]
pub struct ExportArgs {
    /// Campaign output directory (holding `rows/`).
    #[arg(long)]
    pub out: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value = "fits")]
    pub format: Format,
    /// Merged catalog path (default `<out>/catalog.fits` or `.csv`).
    #[arg(long)]
    pub dest: Option<PathBuf>,
    /// Also write one catalog per job into this directory.
    #[arg(long)]
    pub per_job: Option<PathBuf>,
    /// Only rows of this variant (by name).
    #[arg(long)]
    pub variant: Option<String>,
    /// Campaign file, for the header (name, seed, step, variant names and shears).
    #[arg(long)]
    pub campaign: Option<PathBuf>,
}

/// What an export wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExportReport {
    /// Merged catalog.
    pub dest: PathBuf,
    /// Rows in the merged catalog.
    pub rows: u64,
    /// Row files read.
    pub jobs: usize,
}

fn meta_from_campaign(path: &Path) -> anyhow::Result<CatalogMeta> {
    let (c, _) = Campaign::load(path)?;
    let r = c
        .resolve()
        .with_context(|| format!("campaign {}", path.display()))?;
    let step = r.variants.first().map_or(0.01, |v| v.measure.step());
    Ok(CatalogMeta {
        campaign: r.campaign.name.clone(),
        seed: r.campaign.seed,
        shear_step: step,
        source: if r.campaign.source.is_some() {
            "meds".into()
        } else {
            "simulation".into()
        },
        variants: r
            .variants
            .iter()
            .map(|v| (v.name.clone(), v.sim.shear))
            .collect(),
    })
}

fn meta_from_summary(path: &Path) -> anyhow::Result<CatalogMeta> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let s: crate::outputs::Summary =
        serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
    Ok(CatalogMeta {
        campaign: s.campaign,
        seed: s.seed,
        shear_step: 0.01,
        source: "unknown".into(),
        variants: s
            .variants
            .iter()
            .map(|v| (v.name.clone(), v.shear))
            .collect(),
    })
}

/// The header metadata: from the campaign file, else `summary.json`, else the row files.
fn meta(a: &ExportArgs, files: &[PathBuf]) -> anyhow::Result<CatalogMeta> {
    if let Some(c) = &a.campaign {
        return meta_from_campaign(c);
    }
    let summary = a.out.join("summary.json");
    if summary.exists() {
        return meta_from_summary(&summary);
    }
    let seed = match files.first() {
        Some(f) => rowfile::read_header(f)?.campaign_seed,
        None => 0,
    };
    tracing::warn!("no --campaign and no summary.json: variant names and shears unknown");
    Ok(CatalogMeta {
        campaign: "unknown".into(),
        seed,
        shear_step: f64::NAN,
        source: "unknown".into(),
        variants: Vec::new(),
    })
}

/// A catalog being written in either format.
enum Sink {
    Fits(CatalogWriter),
    Csv(CsvWriter),
}

impl Sink {
    fn create(format: Format, dest: &Path, meta: &CatalogMeta) -> anyhow::Result<Sink> {
        Ok(match format {
            Format::Fits => Sink::Fits(CatalogWriter::create(dest, meta)?),
            Format::Csv => Sink::Csv(CsvWriter::create(dest, meta)?),
        })
    }

    fn push(&mut self, r: &ShapeRow) -> anyhow::Result<()> {
        match self {
            Sink::Fits(w) => w.push(r)?,
            Sink::Csv(w) => w.push(r)?,
        }
        Ok(())
    }

    fn finish(self) -> anyhow::Result<u64> {
        Ok(match self {
            Sink::Fits(w) => w.finish()?,
            Sink::Csv(w) => w.finish()?,
        })
    }
}

/// CSV with the catalog's columns, written to a temporary file and renamed by `finish`.
struct CsvWriter {
    dest: PathBuf,
    tmp: PathBuf,
    out: Option<std::io::BufWriter<std::fs::File>>,
    columns: Vec<Column>,
    meta: CatalogMeta,
    vals: Vec<f64>,
    line: String,
    rows: u64,
}

fn tmp_path(dest: &Path) -> PathBuf {
    let name = dest
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    dest.with_file_name(format!(".tmp-{}-{name}", std::process::id()))
}

impl CsvWriter {
    fn create(dest: &Path, meta: &CatalogMeta) -> anyhow::Result<Self> {
        let tmp = tmp_path(dest);
        let f = std::fs::File::create(&tmp).with_context(|| format!("{}", tmp.display()))?;
        let mut out = std::io::BufWriter::with_capacity(1 << 20, f);
        let columns = columns();
        let mut names = Vec::new();
        for c in &columns {
            if c.repeat == 1 {
                names.push(c.name.clone());
            } else {
                names.extend((0..c.repeat).map(|j| format!("{}_{j}", c.name)));
            }
        }
        writeln!(out, "{}", names.join(",")).with_context(|| format!("{}", tmp.display()))?;
        Ok(CsvWriter {
            dest: dest.to_owned(),
            tmp,
            out: Some(out),
            columns,
            meta: meta.clone(),
            vals: Vec::new(),
            line: String::new(),
            rows: 0,
        })
    }

    fn push(&mut self, r: &ShapeRow) -> anyhow::Result<()> {
        use std::fmt::Write as _;
        self.line.clear();
        for (i, c) in self.columns.iter().enumerate() {
            self.vals.clear();
            c.values(r, &self.meta, &mut self.vals);
            for (j, v) in self.vals.iter().enumerate() {
                if i + j > 0 {
                    self.line.push(',');
                }
                // Integers print exactly; floats in the shortest form that reads back exactly.
                let _ = match c.kind {
                    Kind::F64 => write!(self.line, "{v:?}"),
                    _ => write!(self.line, "{}", *v as i64),
                };
            }
        }
        self.line.push('\n');
        let out = self.out.as_mut().expect("open until finish");
        out.write_all(self.line.as_bytes())
            .with_context(|| format!("{}", self.tmp.display()))?;
        self.rows += 1;
        Ok(())
    }

    fn finish(mut self) -> anyhow::Result<u64> {
        let out = self.out.take().expect("open until finish");
        let f = out
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("{}", self.tmp.display()))?;
        f.sync_all()
            .with_context(|| format!("{}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.dest)
            .with_context(|| format!("renaming to {}", self.dest.display()))?;
        Ok(self.rows)
    }
}

impl Drop for CsvWriter {
    fn drop(&mut self) {
        if self.out.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Runs the export.
///
/// # Errors
/// Missing or corrupt row files (named), an unknown `--variant`, write failures.
pub fn export(a: &ExportArgs) -> anyhow::Result<ExportReport> {
    let rows_dir = a.out.join("rows");
    let files = rowfile::readable_files(&rows_dir)?;
    if files.is_empty() {
        bail!(
            "no committed row files in {} (is --out the output directory of a campaign that committed jobs?)",
            rows_dir.display()
        );
    }
    let meta = meta(a, &files)?;
    let variant = match &a.variant {
        None => None,
        Some(name) => Some(
            meta.variants
                .iter()
                .position(|(n, _)| n == name)
                .with_context(|| {
                    format!(
                        "--variant {name}: not a variant of this campaign (known: {})",
                        meta.variants
                            .iter()
                            .map(|v| v.0.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })? as u16,
        ),
    };
    let ext = match a.format {
        Format::Fits => "fits",
        Format::Csv => "csv",
    };
    let dest = a
        .dest
        .clone()
        .unwrap_or_else(|| a.out.join(format!("catalog.{ext}")));
    if let Some(d) = &a.per_job {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let mut merged = Sink::create(a.format, &dest, &meta)?;
    for path in &files {
        let mut per_job = match &a.per_job {
            Some(d) => {
                let stem = path.file_stem().unwrap_or_default().to_string_lossy();
                Some(Sink::create(
                    a.format,
                    &d.join(format!("{stem}.{ext}")),
                    &meta,
                )?)
            }
            None => None,
        };
        let mut err = None;
        rowfile::for_each_row(path, |r| {
            if err.is_some() || variant.is_some_and(|v| v != r.variant) {
                return;
            }
            let res = merged
                .push(&r)
                .and_then(|_| per_job.as_mut().map_or(Ok(()), |p| p.push(&r)));
            if let Err(e) = res {
                err = Some(e);
            }
        })
        .with_context(|| format!("reading {}", path.display()))?;
        if let Some(e) = err {
            return Err(e);
        }
        if let Some(p) = per_job {
            p.finish()?;
        }
    }
    let rows = merged.finish()?;
    Ok(ExportReport {
        dest,
        rows,
        jobs: files.len(),
    })
}

#[cfg(test)]
#[path = "export_tests.rs"]
mod tests;
