//! The `report` and `inspect` commands: arguments, and writing every output.

use super::bins::{self, Property, ScanVariant};
use super::inspect::{ObjectRef, format_inspection, inspect_object, write_inspection};
use super::load::{self, CampaignSource, ReportData};
use super::paired_fig::PairedFigure;
use super::plots::{self, BiasFigure, HistogramFigure, MShearFigure, ResidualFigure};
use super::{Formats, ReportError, ReportOptions, ReportOutcome, Result, tables};
use crate::outputs::{Summary, VariantReport};
use shearfarm_proto::pb;
use std::path::{Path, PathBuf};

/// Arguments of `shearfarm-coordinator report`.
#[derive(Clone, Debug, clap::Args)]
pub struct ReportArgs {
    /// Output directory of a finished campaign (summary.json, campaign.json, rows/).
    #[arg(long, required_unless_present = "addr", conflicts_with = "addr")]
    pub out: Option<PathBuf>,
    /// Read a running coordinator instead (tables and the summary figures only: the binned
    /// residuals and histograms need the row files of the output directory).
    #[arg(long)]
    pub addr: Option<String>,
    /// Bearer token file for --addr (else env SHEARFARM_TOKEN).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// Comma-separated formats: md, tex, csv (tables), png, svg (figures).
    #[arg(long, default_value = "md,tex,csv,png,svg")]
    pub format: String,
    /// Where to write [default: <out>/report, or ./shearfarm-report with --addr].
    #[arg(long)]
    pub dest: Option<PathBuf>,
    /// Equal-count bins per property in the residual figure.
    #[arg(long, default_value_t = 6)]
    pub bins: usize,
    /// Skip residual bins with fewer rows than this.
    #[arg(long, default_value_t = 50)]
    pub min_per_bin: u64,
    /// CPU cost per variant for Table 6 of a roman-hlis campaign: the JSON file of
    /// `cargo bench -p shearfarm --bench hlis -- --variants --json FILE`.
    #[arg(long)]
    pub costs: Option<PathBuf>,
}

/// Arguments of `shearfarm-coordinator inspect`.
#[derive(Clone, Debug, clap::Args)]
pub struct InspectArgs {
    /// Output directory of the campaign (campaign.json or campaign.toml; rows/ to compare).
    #[arg(long)]
    pub out: PathBuf,
    /// Region id (HEALPix nside-512 nested pixel of the campaign).
    #[arg(long)]
    pub region: u64,
    /// Object index within the region.
    #[arg(long)]
    pub object: u32,
    /// Variant name [default: the first variant].
    #[arg(long)]
    pub variant: Option<String>,
    /// Shear realisation 0..4.
    #[arg(long, default_value_t = 0)]
    pub realisation: u8,
    /// Where to write the figure [default: <out>/report].
    #[arg(long)]
    pub dest: Option<PathBuf>,
    /// Also write an SVG.
    #[arg(long)]
    pub svg: bool,
}

fn write_file(path: PathBuf, text: &str, out: &mut ReportOutcome) -> Result<()> {
    std::fs::write(&path, text).map_err(|source| ReportError::Write {
        path: path.clone(),
        source,
    })?;
    out.written.push(path);
    Ok(())
}

fn write_tables(
    data: &ReportData,
    dest: &Path,
    opts: &ReportOptions,
    out: &mut ReportOutcome,
) -> Result<()> {
    let f = opts.formats;
    let q = opts.sampling_factor;
    if f.md {
        write_file(dest.join("table3.md"), &tables::table3_markdown(data), out)?;
    }
    if f.tex {
        write_file(dest.join("table3.tex"), &tables::table3_latex(data), out)?;
    }
    if f.csv {
        write_file(dest.join("table3.csv"), &tables::table3_csv(data), out)?;
    }
    if tables::has_table5(data) {
        if let (true, Some(t)) = (f.md, tables::table5_markdown(data, q)) {
            write_file(dest.join("table5.md"), &t, out)?;
        }
        if let (true, Some(t)) = (f.tex, tables::table5_latex(data, q)) {
            write_file(dest.join("table5.tex"), &t, out)?;
        }
        if let (true, Some(t)) = (f.csv, tables::table5_csv(data, q)) {
            write_file(dest.join("table5.csv"), &t, out)?;
        }
    }
    let costs = opts.costs.as_ref();
    if let (true, Some(t)) = (f.md, super::table6::table6_markdown(data, costs)) {
        write_file(dest.join("table6.md"), &t, out)?;
    }
    if let (true, Some(t)) = (f.csv, super::table6::table6_csv(data, costs)) {
        write_file(dest.join("table6.csv"), &t, out)?;
    }
    if let (true, Some(t)) = (f.md, tables::paired_markdown(data)) {
        write_file(dest.join("paired.md"), &t, out)?;
    }
    if let (true, Some(t)) = (f.tex, tables::paired_latex(data)) {
        write_file(dest.join("paired.tex"), &t, out)?;
    }
    if let (true, Some(t)) = (f.csv, tables::paired_csv(data)) {
        write_file(dest.join("paired.csv"), &t, out)?;
    }
    Ok(())
}

/// Runs one figure: written files on success; a figure with nothing to plot is recorded as a
/// failure and the report goes on.
fn figure(
    res: Result<Vec<PathBuf>>,
    out: &mut ReportOutcome,
    failed: &mut Vec<ReportError>,
) -> Result<()> {
    match res {
        Ok(files) => {
            out.written.extend(files);
            Ok(())
        }
        Err(e @ ReportError::NothingToPlot { .. }) => {
            out.notes.push(e.to_string());
            failed.push(e);
            Ok(())
        }
        Err(e) => Err(e),
    }
}

/// Writes every requested table and figure of `data` into `dest`.
///
/// Figures that cannot be drawn at all (nothing to plot) do not stop the others; they are
/// listed in the outcome's notes and the call returns the first of them as the error after
/// everything else is written.
///
/// # Errors
/// Missing or corrupt inputs (named), write failures, and then any figure with nothing to plot.
pub fn write_report(data: &ReportData, dest: &Path, opts: &ReportOptions) -> Result<ReportOutcome> {
    std::fs::create_dir_all(dest).map_err(|source| ReportError::Write {
        path: dest.to_owned(),
        source,
    })?;
    let mut out = ReportOutcome {
        notes: data.notes.clone(),
        ..Default::default()
    };
    for v in data.variants.iter().filter(|v| !v.summary.has_estimate) {
        out.notes.push(format!(
            "variant `{}` has no estimate ({} objects kept): shown as – in the tables, left out of the figures",
            v.name(),
            v.summary.n_objects
        ));
    }
    write_tables(data, dest, opts, &mut out)?;
    if tables::has_table5(data) && opts.sampling_factor.is_none() {
        out.notes.push("table5: the Q column says n/a: the sampling factor is not wired into this build (report::SAMPLING_FACTOR)".into());
    }
    let mut failed = Vec::new();
    let f = opts.formats;
    if f.any_figure() {
        figure(
            MShearFigure::from_data(data)
                .and_then(|fig| plots::save(&fig, dest, "fig1_m_vs_shear", f)),
            &mut out,
            &mut failed,
        )?;
        figure(
            BiasFigure::from_data(data)
                .and_then(|fig| plots::save(&fig, dest, "fig6_bias_per_variant", f)),
            &mut out,
            &mut failed,
        )?;
        if !data.paired.iter().any(|p| p.has_estimate) {
            if !data.paired.is_empty() {
                out.notes.push(
                    "fig_paired_dm skipped: no paired difference has an estimate (see paired.md)"
                        .into(),
                );
            }
        } else {
            figure(
                PairedFigure::from_data(data)
                    .and_then(|fig| plots::save(&fig, dest, "fig_paired_dm", f)),
                &mut out,
                &mut failed,
            )?;
        }
        if data.rows_dir.is_none() {
            out.notes.push("fig5_histograms and fig7_residuals skipped: they need the row files; run `report --out DIR` on the output directory".into());
        } else {
            let files = load::row_files(data)?;
            let variants: Vec<ScanVariant> = data
                .finished()
                .map(|v| (v.index, v.name().to_string(), v.summary.shear, v.step()))
                .collect();
            let rows = bins::scan(
                &files,
                &variants,
                opts.bins,
                opts.hist_bins,
                opts.jackknife_groups,
            )?;
            let (fig7, notes) = ResidualFigure::from_rows(&rows, opts.min_per_bin);
            out.notes.extend(notes);
            // The same bins' responses (the paper's response against S/N and size).
            let response = match &fig7 {
                Ok(fig) => plots::save(&fig.responses(), dest, "fig7_response", f),
                Err(ReportError::NothingToPlot { reason, .. }) => Err(ReportError::NothingToPlot {
                    plot: "fig7_response".into(),
                    reason: reason.clone(),
                }),
                Err(e) => Err(ReportError::NothingToPlot {
                    plot: "fig7_response".into(),
                    reason: e.to_string(),
                }),
            };
            let fig7 = fig7.and_then(|fig| plots::save(&fig, dest, "fig7_residuals", f));
            figure(fig7, &mut out, &mut failed)?;
            figure(response, &mut out, &mut failed)?;
            let fig5 = if rows.iter().all(|v| v.n_usable == 0) {
                Err(ReportError::NothingToPlot {
                    plot: "fig5_histograms".into(),
                    reason: "no usable (unflagged) row".into(),
                })
            } else {
                let paper = is_hlis(data).then_some(shearfarm::hlis::population::PAPER);
                if let Some(p) = &paper {
                    let md = sample_markdown(&rows, p);
                    write_file(dest.join("sample.md"), &md, &mut out)?;
                    out.sample = Some(md);
                }
                plots::save(&HistogramFigure { rows, paper }, dest, "fig5_histograms", f)
            };
            figure(fig5, &mut out, &mut failed)?;
        }
    }
    if f.md {
        let md = report_markdown(data, opts, &out);
        write_file(dest.join("report.md"), &md, &mut out)?;
    }
    match failed.into_iter().next() {
        Some(e) => Err(e),
        None => Ok(out),
    }
}

/// Whether the campaign simulates the realistic HLIS (any variant with `[sim.hlis]`).
fn is_hlis(data: &ReportData) -> bool {
    data.variants
        .iter()
        .any(|v| v.spec.as_ref().is_some_and(|s| s.sim.hlis.is_some()))
}

/// The sample of each variant (usable rows) against the paper's numbers (its Sec. 5.1).
fn sample_markdown(
    rows: &[super::bins::VariantRows],
    p: &shearfarm::hlis::population::PaperNumbers,
) -> String {
    use super::bins::HIST_PROPERTIES as H;
    let at = |prop| H.iter().position(|&q| q == prop).expect("listed");
    let (mag, snr, tm, tt, hlr) = (
        at(Property::Magnitude),
        at(Property::Snr),
        at(Property::MeasuredT),
        at(Property::TrueT),
        at(Property::TrueHlr),
    );
    let mut s = String::from(
        "## The sample against the paper's\n\n\
         The usable (unflagged) rows of each variant; magnitudes and sizes are the H158 truth, \
         S/N and measured T the noshear fit of the variant. The paper's S/N is ngmix's on \
         single-band (H158: 39) and multi-band (50) coadds, so it compares with a variant of \
         the same kind. Medians are of a reservoir sample of up to 20,000 rows.\n\n\
         | | paper | ",
    );
    s.push_str(
        &rows
            .iter()
            .map(|v| format!("`{}`", v.name))
            .collect::<Vec<_>>()
            .join(" | "),
    );
    s.push_str(" |\n|---|---|");
    s.push_str(&"---|".repeat(rows.len()));
    s.push('\n');
    let line = |s: &mut String,
                what: &str,
                paper: String,
                f: &dyn Fn(&super::bins::VariantRows) -> f64| {
        s.push_str(&format!("| {what} | {paper} |"));
        for v in rows {
            s.push_str(&format!(" {} |", plots::fmt_sig(f(v))));
        }
        s.push('\n');
    };
    s.push_str("| usable rows | – |");
    for v in rows {
        s.push_str(&format!(" {} |", v.n_usable));
    }
    s.push('\n');
    line(
        &mut s,
        "mean magnitude (H158)",
        format!("{}", p.mean_mag[1]),
        &|v| v.means[mag],
    );
    line(
        &mut s,
        "median half-light radius [arcsec]",
        "–".into(),
        &|v| v.medians[hlr],
    );
    line(
        &mut s,
        "median S/N",
        format!(
            "{} (H158 coadd), {} (multi-band)",
            p.median_snr[1], p.median_snr_multi
        ),
        &|v| v.medians[snr],
    );
    line(
        &mut s,
        "mean true T [arcsec²]",
        format!("{}", p.mean_t),
        &|v| v.means[tt],
    );
    line(&mut s, "mean measured T [arcsec²]", "–".into(), &|v| {
        v.means[tm]
    });
    s.push_str(&format!(
        "\nThe population model's own numbers (all bands, before measurement) are in docs/hlis.md; the paper pre-selects S/N > {}.\n",
        p.snr_min
    ));
    s
}

fn report_markdown(data: &ReportData, opts: &ReportOptions, out: &ReportOutcome) -> String {
    let mut s = format!("# Report: {}\n\n", data.campaign);
    s.push_str(&format!(
        "Source of the variant specifications: {}.\n\n",
        match &data.source {
            CampaignSource::Json(p) => p.display().to_string(),
            CampaignSource::Toml(p) => p.clone(),
            CampaignSource::NamesOnly => "none (names only)".into(),
        }
    ));
    s.push_str(&tables::table3_markdown(data));
    if let Some(t) = tables::table5_markdown(data, opts.sampling_factor) {
        s.push('\n');
        s.push_str(&t);
    }
    if let Some(t) = super::table6::table6_markdown(data, opts.costs.as_ref()) {
        s.push('\n');
        s.push_str(&t);
    }
    if let Some(t) = tables::paired_markdown(data) {
        s.push('\n');
        s.push_str(&t);
    }
    if let Some(t) = &out.sample {
        s.push('\n');
        s.push_str(t);
    }
    s.push_str("\n## Figures\n\n");
    for f in &out.written {
        if f.extension().is_some_and(|e| e == "png")
            && let Some(name) = f.file_name()
        {
            let name = name.to_string_lossy();
            s.push_str(&format!("![{name}]({name})\n\n"));
        }
    }
    if !out.notes.is_empty() {
        s.push_str("## Notes\n\n");
        for n in &out.notes {
            s.push_str(&format!("- {n}\n"));
        }
    }
    s
}

/// A report from an output directory, written into `dest`.
///
/// # Errors
/// See [`write_report`] and [`load::load_dir`].
pub fn report_dir(out_dir: &Path, dest: &Path, opts: &ReportOptions) -> Result<ReportOutcome> {
    let data = load::load_dir(out_dir)?;
    write_report(&data, dest, opts)
}

/// A report from a running coordinator (GetCampaign + GetSummary): tables and the summary
/// figures; the row figures are skipped with a note.
///
/// # Errors
/// Connection or RPC failures, and see [`write_report`].
pub async fn report_addr(
    addr: &str,
    token_file: Option<&Path>,
    dest: &Path,
    opts: &ReportOptions,
) -> anyhow::Result<ReportOutcome> {
    let token = crate::auth::load_token(token_file)?;
    let mut client = crate::client::connect(addr, token.as_deref()).await?;
    let c = client
        .get_campaign(pb::GetCampaignRequest {})
        .await
        .map_err(|s| anyhow::anyhow!("GetCampaign at {addr}: {} ({:?})", s.message(), s.code()))?
        .into_inner();
    let s = client
        .get_summary(pb::GetSummaryRequest {})
        .await
        .map_err(|s| anyhow::anyhow!("GetSummary at {addr}: {} ({:?})", s.message(), s.code()))?
        .into_inner();
    let (record, source) = match load::record_from_toml(&c.campaign_toml) {
        Ok(r) => (
            Some(r),
            CampaignSource::Toml(format!("the campaign file of the coordinator at {addr}")),
        ),
        Err(e) => {
            tracing::warn!(cause = %e, "the coordinator's campaign file does not parse; names only");
            (None, CampaignSource::NamesOnly)
        }
    };
    let shear_of = |name: &str| {
        record
            .as_ref()
            .and_then(|r| r.variants.iter().find(|v| v.name == name))
            .map_or(f64::NAN, |v| v.sim.shear)
    };
    let summary = Summary {
        campaign: c.name.clone(),
        seed: c.campaign_seed,
        bootstrap_replicates: if s.is_final {
            record.as_ref().map_or(0, |r| r.bootstrap_replicates)
        } else {
            0
        },
        bootstrap_seed: record.as_ref().map_or(0, |r| r.bootstrap_seed),
        is_final: s.is_final,
        paired: Vec::new(),
        variants: s
            .variants
            .iter()
            .map(|v| VariantReport::from_pb(v, shear_of(&v.name)))
            .collect(),
    };
    let mut data = ReportData::new(
        summary,
        record,
        source,
        Path::new(&format!("{addr} (GetSummary)")),
    )?;
    if !s.is_final {
        data.notes.push("live summary: the campaign is not finished; errors are the coordinator's cheap live estimate".into());
    }
    Ok(write_report(&data, dest, opts)?)
}

fn print_outcome(o: &ReportOutcome) {
    for n in &o.notes {
        eprintln!("note: {n}");
    }
    for f in &o.written {
        println!("wrote {}", f.display());
    }
}

/// `report`: writes the tables and figures and lists the files.
///
/// # Errors
/// See [`report_dir`], [`report_addr`].
pub async fn report_cmd(a: ReportArgs) -> anyhow::Result<()> {
    let opts = ReportOptions {
        formats: Formats::parse(&a.format)?,
        bins: a.bins.max(1),
        min_per_bin: a.min_per_bin,
        costs: a
            .costs
            .as_deref()
            .map(super::table6::load_costs)
            .transpose()?,
        ..ReportOptions::default()
    };
    let outcome = match (&a.out, &a.addr) {
        (Some(out), _) => {
            let dest = a.dest.clone().unwrap_or_else(|| out.join("report"));
            let data = load::load_dir(out)?;
            match write_report(&data, &dest, &opts) {
                Ok(o) => o,
                Err(e) => {
                    // Show what was written before the failure.
                    anyhow::bail!("{e}\n(other outputs are in {})", dest.display());
                }
            }
        }
        (None, Some(addr)) => {
            let dest = a
                .dest
                .clone()
                .unwrap_or_else(|| PathBuf::from("shearfarm-report"));
            report_addr(addr, a.token_file.as_deref(), &dest, &opts).await?
        }
        (None, None) => anyhow::bail!("give --out DIR or --addr URL"),
    };
    print_outcome(&outcome);
    Ok(())
}

/// `inspect`: redraws one object and prints its measured shapes.
///
/// # Errors
/// See [`inspect_object`].
pub fn inspect_cmd(a: InspectArgs) -> anyhow::Result<()> {
    let (record, _) = load::read_campaign(&a.out)?;
    let record = record.ok_or_else(|| ReportError::Missing {
        path: a.out.join(crate::outputs::CAMPAIGN_JSON),
        what: "the campaign (campaign.json, or campaign.toml) to re-render the object from".into(),
    })?;
    let what = ObjectRef {
        region: a.region,
        object: a.object,
        variant: a.variant.clone(),
        realisation: a.realisation,
    };
    let i = inspect_object(&record, &what, Some(&a.out.join("rows")))?;
    print!("{}", format_inspection(&i));
    let dest = a.dest.clone().unwrap_or_else(|| a.out.join("report"));
    let formats = Formats {
        png: true,
        svg: a.svg,
        ..Formats::default()
    };
    for f in write_inspection(&i, &dest, formats)? {
        println!("wrote {}", f.display());
    }
    Ok(())
}
