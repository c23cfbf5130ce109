//! `shearfarm-coordinator report` and `inspect`: the paper's tables and figures from a finished
//! output directory (or, for the tables and the summary plots, from a running coordinator).
//!
//! # What is read
//! * `summary.json` (m, c and bootstrap errors per variant; required);
//! * `campaign.json` (the resolved campaign the coordinator writes beside the summary: every
//!   variant's [`shearfarm::sim::SimSpec`] and [`shearfarm::measure::MeasureConfig`], seed,
//!   regions), else `campaign.toml` (what `run` writes), else only the variant names;
//! * `rows/job-*.rows` for the binned residuals and the histograms (two streaming passes,
//!   constant memory in the number of rows).
//!
//! # What is written (into `--dest`, default `<out>/report`)
//! * `table3.{md,tex,csv}`: the paper's Table 3 layout (variant, galaxy profile, PSF, shear, sky
//!   level, m1 × 10², m2 × 10², c1 × 10⁴, c2 × 10⁴ with bootstrap errors);
//! * `table5.{md,tex,csv}` when some variant is a "realistic" one (the `roman-hlis`
//!   simulation, the Roman PSF or a band other than H158): variant, sampling factor Q, m and
//!   c — Q from [`SAMPLING_FACTOR`], over the coadd's pixel factor for a coadd, N/A for a
//!   multi-band variant;
//! * `table6.{md,csv}` for `roman-hlis` variants: CPU hours per region (from `--costs`) and
//!   catalog sizes beside the paper's Table 6 ([`table6`]);
//! * `fig1_m_vs_shear`, `fig6_bias_per_variant`, `fig7_residuals`, `fig7_response`, `fig5_histograms`
//!   (`.png`/`.svg`), and `report.md` linking everything;
//! * with two or more variants, `paired.{md,tex,csv}` (Δm, Δc of every variant against the
//!   reference variant, from `summary.json` `paired`) and `fig_paired_dm`.
//!
//! [`inspect`] redraws one object (stamp, PSF and the five metacal images, paper Fig. 3).

pub mod bins;
mod cmd;
pub mod font;
pub mod inspect;
pub mod load;
pub mod paired_fig;
pub mod plots;
pub mod table6;
pub mod tables;
#[cfg(test)]
mod tests;

pub use cmd::{InspectArgs, ReportArgs, inspect_cmd, report_cmd};
pub use load::{CampaignSource, ReportData, ReportVariant};

use crate::error::RowFileError;
use shearfarm::sim::Band;
use std::path::PathBuf;

/// The sampling factor `Q = λ_min N_f / p` of a band (paper eq. 1), for the Q column of the
/// Table 5 layout.
pub type SamplingFactor = fn(Band) -> f64;

/// The source of the Q column: [`shearfarm::roman::sampling_factor`] (λ_min at the blue
/// half-maximum edge of the band's effective area). A report built with `None` says "n/a"
/// in the Q column with a note; no number is made up.
pub const SAMPLING_FACTOR: Option<SamplingFactor> = Some(shearfarm::roman::sampling_factor);

/// Errors of the report and inspect commands; each names the file or the plot concerned.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file the report needs does not exist.
    #[error("{}: missing ({what})", path.display())]
    Missing {
        /// The file.
        path: PathBuf,
        /// What it is needed for.
        what: String,
    },
    /// A file exists but does not parse.
    #[error("{}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// No variant of the summary has an estimate.
    #[error("{}: no finished variant (no variant of summary.json has an m/c estimate: {detail})", path.display())]
    NoFinishedVariants {
        /// The summary file.
        path: PathBuf,
        /// Per-variant reason.
        detail: String,
    },
    /// Nothing could be drawn in a figure.
    #[error("nothing to plot in {plot}: {reason}")]
    NothingToPlot {
        /// The figure.
        plot: String,
        /// Why (e.g. every bin has too few objects).
        reason: String,
    },
    /// A row file is unreadable or corrupt.
    #[error(transparent)]
    RowFile(#[from] RowFileError),
    /// The plotting backend failed.
    #[error("drawing {}: {message}", path.display())]
    Draw {
        /// The output file.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
    /// A file could not be written.
    #[error("writing {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Invalid request (unknown variant, object out of range, bad format list...).
    #[error("{0}")]
    Invalid(String),
}

/// Result of the report functions.
pub type Result<T> = std::result::Result<T, ReportError>;

/// Output formats of `report --format`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Formats {
    /// Markdown tables (and `report.md`).
    pub md: bool,
    /// LaTeX tables.
    pub tex: bool,
    /// CSV tables.
    pub csv: bool,
    /// PNG figures.
    pub png: bool,
    /// SVG figures.
    pub svg: bool,
}

impl Formats {
    /// Every format.
    pub const ALL: Formats = Formats {
        md: true,
        tex: true,
        csv: true,
        png: true,
        svg: true,
    };

    /// Parses a comma-separated list (`md,tex,csv,png,svg`).
    ///
    /// # Errors
    /// [`ReportError::Invalid`] naming an unknown format, or for an empty list.
    pub fn parse(list: &str) -> Result<Formats> {
        let mut f = Formats::default();
        for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match item.to_ascii_lowercase().as_str() {
                "md" | "markdown" => f.md = true,
                "tex" | "latex" => f.tex = true,
                "csv" => f.csv = true,
                "png" => f.png = true,
                "svg" => f.svg = true,
                other => {
                    return Err(ReportError::Invalid(format!(
                        "--format: unknown format `{other}` (known: md, tex, csv, png, svg)"
                    )));
                }
            }
        }
        if f == Formats::default() {
            return Err(ReportError::Invalid("--format: empty list".into()));
        }
        Ok(f)
    }

    /// Whether any figure format is asked for.
    pub fn any_figure(&self) -> bool {
        self.png || self.svg
    }
}

/// Options of a report.
#[derive(Clone, Debug)]
pub struct ReportOptions {
    /// Formats to write.
    pub formats: Formats,
    /// Bins per property in the residual figure (equal-count bins).
    pub bins: usize,
    /// Bins with fewer rows than this are skipped (with a message).
    pub min_per_bin: u64,
    /// Groups of the delete-a-group jackknife behind the binned error bars.
    pub jackknife_groups: usize,
    /// Bins of each histogram.
    pub hist_bins: usize,
    /// Source of the Q column (see [`SAMPLING_FACTOR`]).
    pub sampling_factor: Option<SamplingFactor>,
    /// Per-variant CPU costs for Table 6 (`--costs`, see [`table6`]).
    pub costs: Option<table6::Costs>,
}

impl Default for ReportOptions {
    fn default() -> Self {
        ReportOptions {
            formats: Formats::ALL,
            bins: 6,
            min_per_bin: 50,
            jackknife_groups: 40,
            hist_bins: 30,
            sampling_factor: SAMPLING_FACTOR,
            costs: None,
        }
    }
}

/// What a report wrote, and what it skipped (with the reason).
#[derive(Clone, Debug, Default)]
pub struct ReportOutcome {
    /// Files written.
    pub written: Vec<PathBuf>,
    /// Messages about skipped bins, panels or figures.
    pub notes: Vec<String>,
    /// The sample against the paper's numbers (realistic HLIS campaigns; Markdown, also
    /// written as `sample.md`).
    pub sample: Option<String>,
}

pub use cmd::{report_addr, report_dir, write_report};
