//! The paper's Table 6 layout: CPU time per region and catalog size per measurement variant.
//!
//! The CPU column comes from a costs file written by the benchmark
//! (`cargo bench -p shearfarm --bench hlis -- --variants --json FILE`, passed as
//! `report --costs FILE`): the worker measures all variants of an object in one pass, sharing
//! the render, so a campaign's own job times cannot be split by variant. Without the file the
//! table gives the catalog sizes and says where the CPU column comes from. Catalog sizes are
//! exact: rows × the FITS row width of `shearfarm-coordinator export`
//! ([`shearfarm::catalog::row_bytes`]), which holds the five metacal types side by side, as
//! the paper's five catalogs of one shear set do.

use super::load::{ReportData, ReportVariant};
use super::{ReportError, Result};
use serde::Deserialize;
use std::fmt::Write as _;
use std::path::Path;

/// Objects per region in the paper (its regions hold about 1,900 galaxies).
pub const PAPER_OBJECTS_PER_REGION: f64 = 1900.0;
/// Regions of the paper's full campaign.
pub const PAPER_REGIONS: f64 = 480.0;

/// One variant's cost in a costs file.
#[derive(Clone, Debug, Deserialize)]
pub struct VariantCost {
    /// Variant name (matched to the campaign's variants by name).
    pub variant: String,
    /// CPU seconds per object in one shear realisation, render included.
    pub cpu_s_per_object: f64,
}

/// A costs file (see the module docs).
#[derive(Clone, Debug, Deserialize)]
pub struct Costs {
    /// The command that measured it.
    pub source: String,
    /// Objects timed.
    pub objects: u64,
    /// Per variant.
    pub variants: Vec<VariantCost>,
}

/// Reads a costs file.
///
/// # Errors
/// [`ReportError::Missing`] or [`ReportError::Parse`] naming the file.
pub fn load_costs(path: &Path) -> Result<Costs> {
    let text = std::fs::read_to_string(path).map_err(|_| ReportError::Missing {
        path: path.to_path_buf(),
        what: "the costs file of --costs (cargo bench -p shearfarm --bench hlis -- --variants --json FILE)".into(),
    })?;
    serde_json::from_str(&text).map_err(|e| ReportError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The paper's Table 6 row for a variant: (kind, CPU hours per region, catalog GB), from
/// whether it coadds and how many bands it measures.
fn paper_row(v: &ReportVariant) -> Option<(&'static str, f64, f64)> {
    let s = v.spec.as_ref()?;
    s.sim.hlis.as_ref()?;
    let coadd = s.measure.input.coadd.is_some();
    let nband = super::tables::measured_bands(s).len();
    Some(match (nband > 1, coadd) {
        (false, false) => ("single-band multi-epoch", 3.7, 3.9),
        (false, true) => ("single-band coadd", 2.9, 3.8),
        (true, false) => ("multi-band multi-epoch", 4.8, 3.8),
        (true, true) => ("multi-band coadd", 5.0, 3.8),
    })
}

fn size(bytes: f64) -> String {
    if bytes >= 1e9 {
        format!("{:.2} GB", bytes / 1e9)
    } else if bytes >= 1e6 {
        format!("{:.1} MB", bytes / 1e6)
    } else {
        format!("{:.0} kB", bytes / 1e3)
    }
}

/// One Table 6 line: (variant, paper kind, ours CPU h per region, paper CPU h, catalog bytes
/// of this campaign, catalog bytes at the paper's size, paper GB).
struct Line<'a> {
    name: &'a str,
    kind: &'static str,
    cpu_h: Option<f64>,
    paper_h: f64,
    ours_bytes: Option<f64>,
    full_bytes: f64,
    paper_gb: f64,
}

fn lines<'a>(data: &'a ReportData, costs: Option<&Costs>) -> Vec<Line<'a>> {
    let row = shearfarm::catalog::row_bytes() as f64;
    let rows_per_variant = data
        .record
        .as_ref()
        .map(|r| r.regions.len() as f64 * r.objects_per_region as f64 * r.realisations as f64);
    data.variants
        .iter()
        .filter_map(|v| {
            let (kind, paper_h, paper_gb) = paper_row(v)?;
            let cpu_h = costs.and_then(|c| {
                c.variants
                    .iter()
                    .find(|x| x.variant == v.name())
                    .map(|x| x.cpu_s_per_object * PAPER_OBJECTS_PER_REGION / 3600.0)
            });
            Some(Line {
                name: v.name(),
                kind,
                cpu_h,
                paper_h,
                ours_bytes: rows_per_variant.map(|n| n * row),
                full_bytes: PAPER_REGIONS * PAPER_OBJECTS_PER_REGION * row,
                paper_gb,
            })
        })
        .collect()
}

/// Table 6 in Markdown (None without realistic HLIS variants).
pub fn table6_markdown(data: &ReportData, costs: Option<&Costs>) -> Option<String> {
    let ls = lines(data, costs);
    if ls.is_empty() {
        return None;
    }
    let mut o = format!("## Table 6 layout: {}\n\n", data.campaign);
    o.push_str("| measurement | paper's kind | CPU h per region (1,900 objects, one shear set) | paper CPU h | paper / ours | catalog, this campaign | catalog, 480 regions × 1,900 (one shear set) | paper catalog |\n|---|---|---|---|---|---|---|---|\n");
    for l in &ls {
        let _ = writeln!(
            o,
            "| {} | {} | {} | {:.1} | {} | {} | {} | {:.1} GB |",
            l.name,
            l.kind,
            l.cpu_h.map_or("–".into(), |h| format!("{h:.2}")),
            l.paper_h,
            l.cpu_h
                .map_or("–".into(), |h| format!("{:.1}", l.paper_h / h)),
            l.ours_bytes.map_or("–".into(), size),
            size(l.full_bytes),
            l.paper_gb
        );
    }
    match costs {
        Some(c) => {
            let _ = write!(
                o,
                "\nCPU: {} ({} objects, one thread, render included in every line although one pass renders once for all variants).",
                c.source, c.objects
            );
        }
        None => o.push_str("\nCPU: not given. Measure it with `cargo bench -p shearfarm --bench hlis -- --variants --json \"$PWD/costs.json\"` and pass `--costs costs.json`."),
    }
    let _ = writeln!(
        o,
        " Catalog sizes: rows × {} bytes (the FITS row of `export`, five metacal types per row); the paper's catalogs are five files of one shear set.",
        shearfarm::catalog::row_bytes()
    );
    Some(o)
}

/// Table 6 as CSV (None without realistic HLIS variants; empty cells where unknown).
pub fn table6_csv(data: &ReportData, costs: Option<&Costs>) -> Option<String> {
    let ls = lines(data, costs);
    if ls.is_empty() {
        return None;
    }
    let mut o = String::from(
        "variant,paper_kind,cpu_h_per_region,paper_cpu_h_per_region,catalog_bytes,catalog_bytes_full,paper_catalog_gb\n",
    );
    for l in &ls {
        let _ = writeln!(
            o,
            "\"{}\",{},{},{},{},{},{}",
            l.name.replace('"', "\"\""),
            l.kind,
            l.cpu_h.map_or(String::new(), |h| format!("{h:.4}")),
            l.paper_h,
            l.ours_bytes.map_or(String::new(), |b| format!("{b:.0}")),
            l.full_bytes,
            l.paper_gb
        );
    }
    Some(o)
}
