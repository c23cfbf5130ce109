//! The paper's table layouts as Markdown, LaTeX and CSV.
//!
//! * Table 3 (simple simulations): variant, galaxy profile, PSF profile, shear, sky level,
//!   m1 × 10², m2 × 10², c1 × 10⁴, c2 × 10⁴ with ± bootstrap errors.
//! * Table 5 (realistic simulations): variant, sampling factor Q, m1 × 10², m2 × 10²,
//!   c1 × 10⁴, c2 × 10⁴, for the variants with the Roman PSF or a band other than H158.

use super::SamplingFactor;
use super::load::{ReportData, ReportVariant};
use shearfarm::sim::{Band, GalaxyModel, PsfModel, SimSpec};
use std::fmt::Write as _;

/// The band a variant is observed in (the Roman PSF's own band when it names one).
pub fn variant_band(sim: &SimSpec) -> Band {
    match &sim.psf {
        PsfModel::Roman { band, .. } => band.unwrap_or(sim.band),
        _ => sim.band,
    }
}

/// Band name as the paper writes it (`H158`).
pub fn band_name(b: Band) -> String {
    format!("{b:?}")
}

/// The galaxy-profile column: `Gaussian`, `Exponential`, `de Vaucouleurs`,
/// `bulge+disk+knots`, followed by `, hlr ~ lognormal(0.28″, 0.35)` when the variant draws a
/// size per object.
pub fn galaxy_label(sim: &SimSpec) -> String {
    let kind = match &sim.galaxy {
        GalaxyModel::Gaussian { .. } => "Gaussian",
        GalaxyModel::Exponential { .. } => "Exponential",
        GalaxyModel::DeVaucouleurs { .. } => "de Vaucouleurs",
        GalaxyModel::BulgeDiskKnots { .. } => "bulge+disk+knots",
    };
    match &sim.size {
        None => kind.into(),
        Some(d) => format!("{kind}, hlr ~ lognormal({}″, {})", d.median_hlr, d.sigma_ln),
    }
}

/// The PSF-profile column: `Gaussian`, `Moffat β=…`, `Roman H158`, followed by
/// `, image 3× oversampled` when metacal gets an oversampled PSF image.
pub fn psf_label(sim: &SimSpec) -> String {
    let kind = match &sim.psf {
        PsfModel::Gaussian { .. } => "Gaussian".into(),
        PsfModel::Moffat { beta, .. } => format!("Moffat β={beta}"),
        PsfModel::Roman { .. } => format!("Roman {}", band_name(variant_band(sim))),
    };
    match sim.psf_oversample {
        0 | 1 => kind,
        k => format!("{kind}, image {k}× oversampled"),
    }
}

/// Whether a variant belongs in the Table 5 layout: the Roman PSF, or a band other than the
/// default (H158).
pub fn is_realistic(sim: &SimSpec) -> bool {
    sim.hlis.is_some()
        || matches!(sim.psf, PsfModel::Roman { .. })
        || variant_band(sim) != SimSpec::default().band
}

/// Whether the report has a Table 5 (some variant [`is_realistic`]).
pub fn has_table5(data: &ReportData) -> bool {
    data.variants
        .iter()
        .any(|v| v.spec.as_ref().is_some_and(|s| is_realistic(&s.sim)))
}

/// One value with its error, scaled, as the paper prints it (`0.01 ± 0.10`); None without an
/// estimate.
fn scaled(x: f64, e: f64, k: f64) -> Option<(f64, f64)> {
    (x.is_finite() && e.is_finite()).then_some((x * k, e * k))
}

/// The four bias columns of a variant (m × 10², c × 10⁴), None where there is no estimate.
fn bias_cols(v: &ReportVariant) -> [Option<(f64, f64)>; 4] {
    let s = &v.summary;
    if !s.has_estimate {
        return [None; 4];
    }
    [
        scaled(s.m1, s.m1_err, 1e2),
        scaled(s.m2, s.m2_err, 1e2),
        scaled(s.c1, s.c1_err, 1e4),
        scaled(s.c2, s.c2_err, 1e4),
    ]
}

/// The descriptive columns of Table 3 for a variant: galaxy, PSF, shear, sky level (`?` when
/// the campaign is unknown; 0 for a noiseless simulation, whose sky level sets only the weight).
fn describe(v: &ReportVariant) -> (String, String, f64, Option<f64>) {
    match &v.spec {
        Some(s) => (
            galaxy_label(&s.sim),
            psf_label(&s.sim),
            s.sim.shear,
            Some(if s.sim.noise { s.sim.sky_level } else { 0.0 }),
        ),
        None => ("?".into(), "?".into(), v.summary.shear, None),
    }
}

/// The bands a variant measures: its `measure.input.bands`, else its simulation's (the HLIS
/// simulation's bands, or the simple sims' one band).
pub(super) fn measured_bands(s: &shearfarm::job::VariantSpec) -> Vec<Band> {
    if !s.measure.input.bands.is_empty() {
        return s.measure.input.bands.clone();
    }
    match &s.sim.hlis {
        Some(h) => h.bands.clone(),
        None => vec![variant_band(&s.sim)],
    }
}

/// The Q column: the band's sampling factor from the hook, over the coadd's pixel factor for
/// a coadd; `None` for a multi-band variant (the paper's N/A), for an unknown campaign, or
/// without the hook.
fn q_of(v: &ReportVariant, q: Option<SamplingFactor>) -> Option<f64> {
    let s = v.spec.as_ref()?;
    let f = q?;
    match measured_bands(s)[..] {
        [b] => Some(
            f(b) / s
                .measure
                .input
                .coadd
                .as_ref()
                .map_or(1.0, |c| c.pixel_factor),
        ),
        _ => None,
    }
}

/// The Q cell: the value, `N/A` for a multi-band variant (as the paper prints it), `n/a`
/// when the report has no sampling-factor hook.
fn q_cell(v: &ReportVariant, q: Option<SamplingFactor>, digits: usize) -> String {
    match (q, q_of(v, q)) {
        (None, _) => "n/a".into(),
        (Some(_), Some(x)) => format!("{x:.digits$}"),
        (Some(_), None) => "N/A".into(),
    }
}

/// The variant cell of Table 5: the name with its bands (`name (H158)`), or the name alone
/// when it already says them (`single-band coadd (H158)`) or the variant is multi-band.
fn table5_label(v: &ReportVariant) -> String {
    let s = v.spec.as_ref().expect("table-5 variants have a spec");
    match measured_bands(s)[..] {
        [b] if !v.name().contains(&band_name(b)) => format!("{} ({})", v.name(), band_name(b)),
        _ => v.name().to_string(),
    }
}

fn md_pm(c: Option<(f64, f64)>) -> String {
    c.map_or("–".into(), |(x, e)| format!("{x:.2} ± {e:.2}"))
}

fn tex_pm(c: Option<(f64, f64)>) -> String {
    c.map_or("--".into(), |(x, e)| format!("${x:.2}\\pm{e:.2}$"))
}

/// LaTeX-escapes text for a table cell.
pub fn tex_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' | '%' | '$' | '#' | '_' | '{' | '}' => {
                o.push('\\');
                o.push(ch);
            }
            '~' => o.push_str("\\textasciitilde{}"),
            '^' => o.push_str("\\textasciicircum{}"),
            '\\' => o.push_str("\\textbackslash{}"),
            'β' => o.push_str("$\\beta$"),
            _ => o.push(ch),
        }
    }
    o
}

/// CSV-quotes a field when needed.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn csv_pm(c: Option<(f64, f64)>) -> String {
    c.map_or(",".into(), |(x, e)| format!("{x:.4},{e:.4}"))
}

fn footer(data: &ReportData) -> String {
    let mut s = String::new();
    if data.bootstrap_replicates > 0 {
        let _ = write!(
            s,
            "Errors: {}-replicate paired bootstrap.",
            data.bootstrap_replicates
        );
    }
    if !data.is_final {
        s.push_str(" Not final: the campaign is incomplete.");
    }
    s.trim().to_string()
}

/// Table 3 in Markdown.
pub fn table3_markdown(data: &ReportData) -> String {
    let mut o = format!("## Table 3 layout: {}\n\n", data.campaign);
    o.push_str("| simulation variant | galaxy profile | PSF profile | shear | background noise level | objects | m1 × 10² | m2 × 10² | c1 × 10⁴ | c2 × 10⁴ |\n");
    o.push_str("|---|---|---|---|---|---|---|---|---|---|\n");
    for v in &data.variants {
        let (g, p, shear, sky) = describe(v);
        let [m1, m2, c1, c2] = bias_cols(v);
        let _ = writeln!(
            o,
            "| {} | {g} | {p} | {shear} | {} | {} | {} | {} | {} | {} |",
            v.name(),
            sky.map_or("?".into(), |s| if s == 0.0 {
                "none (noiseless)".into()
            } else {
                format!("{s} e⁻/arcsec²")
            }),
            v.summary.n_objects,
            md_pm(m1),
            md_pm(m2),
            md_pm(c1),
            md_pm(c2)
        );
    }
    let f = footer(data);
    if !f.is_empty() {
        let _ = write!(o, "\n{f}\n");
    }
    o
}

/// Table 3 in LaTeX (a `table*` with the paper's column heads).
pub fn table3_latex(data: &ReportData) -> String {
    let mut o = String::from(
        "\\begin{table*}\n\t\\centering\n\t\\begin{tabular}{c|c|c|c|c|c|c|c|c}\n\t\t\\hline\n",
    );
    o.push_str("\t\tsimulation variants & galaxy profile & PSF profile & shear & background noise level & $m_{1}\\times10^{2}$ & $m_{2}\\times10^{2}$ & $c_{1}\\times10^{4}$ & $c_{2}\\times10^{4}$\\\\\n\t\t\\hline\n");
    for v in &data.variants {
        let (g, p, shear, sky) = describe(v);
        let [m1, m2, c1, c2] = bias_cols(v);
        let _ = writeln!(
            o,
            "\t\t{} & {} & {} & {shear} & {} & {} & {} & {} & {}\\\\",
            tex_escape(v.name()),
            tex_escape(&g),
            tex_escape(&p),
            sky.map_or("?".into(), |s| if s == 0.0 {
                "none".into()
            } else {
                format!("{s} e-/arcsec$^2$")
            }),
            tex_pm(m1),
            tex_pm(m2),
            tex_pm(c1),
            tex_pm(c2)
        );
    }
    let _ = write!(
        o,
        "\t\t\\hline\n\t\\end{{tabular}}\n\t\\caption{{Shear calibration bias of the campaign {}. {}}}\n\\end{{table*}}\n",
        tex_escape(&data.campaign),
        tex_escape(&footer(data))
    );
    o
}

/// Table 3 as CSV (values scaled as in the table: m × 10², c × 10⁴; sky level in
/// e⁻/arcsec²; empty fields where unknown).
pub fn table3_csv(data: &ReportData) -> String {
    let mut o = String::from(
        "variant,galaxy_profile,psf_profile,shear,sky_level_e_per_arcsec2,n_objects,m1_x1e2,m1_err_x1e2,m2_x1e2,m2_err_x1e2,c1_x1e4,c1_err_x1e4,c2_x1e4,c2_err_x1e4\n",
    );
    for v in &data.variants {
        let (g, p, shear, sky) = describe(v);
        let [m1, m2, c1, c2] = bias_cols(v);
        let _ = writeln!(
            o,
            "{},{},{},{shear},{},{},{},{},{},{}",
            csv_field(v.name()),
            csv_field(&g),
            csv_field(&p),
            sky.map_or(String::new(), |s| s.to_string()),
            v.summary.n_objects,
            csv_pm(m1),
            csv_pm(m2),
            csv_pm(c1),
            csv_pm(c2)
        );
    }
    o
}

/// The variants of Table 5 (those that [`is_realistic`]).
fn table5_variants(data: &ReportData) -> Vec<&ReportVariant> {
    data.variants
        .iter()
        .filter(|v| v.spec.as_ref().is_some_and(|s| is_realistic(&s.sim)))
        .collect()
}

const Q_NOTE: &str = "Q (sampling factor λ_min N_f / p) is not available in this build: the Roman sampling factor is not wired into the report yet.";

/// Table 5 in Markdown (None without realistic variants). `q`: see [`super::SAMPLING_FACTOR`].
pub fn table5_markdown(data: &ReportData, q: Option<SamplingFactor>) -> Option<String> {
    let vs = table5_variants(data);
    if vs.is_empty() {
        return None;
    }
    let mut o = format!("## Table 5 layout: {}\n\n", data.campaign);
    o.push_str("| simulation variant | sampling factor (Q) | objects | m1 × 10² | m2 × 10² | c1 × 10⁴ | c2 × 10⁴ |\n|---|---|---|---|---|---|---|\n");
    for v in vs {
        let [m1, m2, c1, c2] = bias_cols(v);
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} | {} |",
            table5_label(v),
            q_cell(v, q, 2),
            v.summary.n_objects,
            md_pm(m1),
            md_pm(m2),
            md_pm(c1),
            md_pm(c2)
        );
    }
    if q.is_none() {
        let _ = write!(o, "\n{Q_NOTE}\n");
    }
    Some(o)
}

/// Table 5 in LaTeX (None without realistic variants).
pub fn table5_latex(data: &ReportData, q: Option<SamplingFactor>) -> Option<String> {
    let vs = table5_variants(data);
    if vs.is_empty() {
        return None;
    }
    let mut o = String::from(
        "\\begin{table*}\n\t\\centering\n\t\\begin{tabular}{c|c|c|c|c|c}\n\t\t\\hline\n\t\tsimulation variants & sampling factor ($Q$) & $m_{1}\\times10^{2}$ & $m_{2}\\times10^{2}$ & $c_{1}\\times10^{4}$ & $c_{2}\\times10^{4}$\\\\\n\t\t\\hline\n",
    );
    for v in vs {
        let [m1, m2, c1, c2] = bias_cols(v);
        let _ = writeln!(
            o,
            "\t\t{} & {} & {} & {} & {} & {}\\\\",
            tex_escape(&table5_label(v)),
            q_cell(v, q, 2).replace("n/a", "N/A"),
            tex_pm(m1),
            tex_pm(m2),
            tex_pm(c1),
            tex_pm(c2)
        );
    }
    let note = if q.is_none() {
        tex_escape(Q_NOTE).replace("λ", "$\\lambda$")
    } else {
        String::new()
    };
    let _ = write!(
        o,
        "\t\t\\hline\n\t\\end{{tabular}}\n\t\\caption{{Shear calibration bias of the Roman-PSF and single-band variants of {}. {}}}\n\\end{{table*}}\n",
        tex_escape(&data.campaign),
        note
    );
    Some(o)
}

/// Table 5 as CSV (None without realistic variants; Q empty when not available).
pub fn table5_csv(data: &ReportData, q: Option<SamplingFactor>) -> Option<String> {
    let vs = table5_variants(data);
    if vs.is_empty() {
        return None;
    }
    let mut o = String::from(
        "variant,band,sampling_factor_q,n_objects,m1_x1e2,m1_err_x1e2,m2_x1e2,m2_err_x1e2,c1_x1e4,c1_err_x1e4,c2_x1e4,c2_err_x1e4\n",
    );
    for v in vs {
        let [m1, m2, c1, c2] = bias_cols(v);
        let _ = writeln!(
            o,
            "{},{},{},{},{},{},{},{}",
            csv_field(v.name()),
            measured_bands(v.spec.as_ref().expect("filtered"))
                .iter()
                .map(|b| band_name(*b))
                .collect::<Vec<_>>()
                .join("+"),
            q_of(v, q).map_or(String::new(), |x| format!("{x:.4}")),
            v.summary.n_objects,
            csv_pm(m1),
            csv_pm(m2),
            csv_pm(c1),
            csv_pm(c2)
        );
    }
    Some(o)
}

/// Δ columns of a paired entry: Δm1, Δm2 (× 10⁴), Δc1, Δc2 (× 10⁵); None without an estimate.
fn paired_cols(p: &crate::outputs::PairedReport) -> [Option<(f64, f64)>; 4] {
    if !p.has_estimate {
        return [None; 4];
    }
    [
        scaled(p.dm1, p.dm1_err, 1e4),
        scaled(p.dm2, p.dm2_err, 1e4),
        scaled(p.dc1, p.dc1_err, 1e5),
        scaled(p.dc2, p.dc2_err, 1e5),
    ]
}

const PAIRED_NOTE: &str = "Δ = variant − reference on the objects both measured without flags in all four realisations; errors from one joint bootstrap (the same resampled objects for both variants).";

/// The paired-differences table in Markdown (None without pairs): variant, reference,
/// objects, Δm1, Δm2 × 10⁴, Δc1, Δc2 × 10⁵, and the reference's own σ(m1) × 10⁴ on the same
/// objects for comparison.
pub fn paired_markdown(data: &ReportData) -> Option<String> {
    if data.paired.is_empty() {
        return None;
    }
    let mut o = format!("## Paired differences: {}\n\n", data.campaign);
    o.push_str("| variant | reference | objects | Δm1 × 10⁴ | Δm2 × 10⁴ | Δc1 × 10⁵ | Δc2 × 10⁵ | σ(m1) × 10⁴ of the reference alone |\n|---|---|---|---|---|---|---|---|\n");
    for p in &data.paired {
        let [m1, m2, c1, c2] = paired_cols(p);
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            p.variant,
            p.reference,
            p.n_objects,
            md_pm(m1),
            md_pm(m2),
            md_pm(c1),
            md_pm(c2),
            if p.ref_m1_err.is_finite() {
                format!("{:.2}", p.ref_m1_err * 1e4)
            } else {
                "–".into()
            }
        );
    }
    let _ = writeln!(o, "\n{PAIRED_NOTE}");
    for p in data.paired.iter().filter(|p| p.note.is_some()) {
        let _ = writeln!(o, "- `{}`: {}", p.variant, p.note.as_deref().unwrap_or(""));
    }
    Some(o)
}

/// The paired-differences table in LaTeX (None without pairs).
pub fn paired_latex(data: &ReportData) -> Option<String> {
    if data.paired.is_empty() {
        return None;
    }
    let mut o = String::from(
        "\\begin{table*}\n\t\\centering\n\t\\begin{tabular}{c|c|c|c|c|c|c}\n\t\t\\hline\n\t\tvariant & reference & objects & $\\Delta m_{1}\\times10^{4}$ & $\\Delta m_{2}\\times10^{4}$ & $\\Delta c_{1}\\times10^{5}$ & $\\Delta c_{2}\\times10^{5}$\\\\\n\t\t\\hline\n",
    );
    for p in &data.paired {
        let [m1, m2, c1, c2] = paired_cols(p);
        let _ = writeln!(
            o,
            "\t\t{} & {} & {} & {} & {} & {} & {}\\\\",
            tex_escape(&p.variant),
            tex_escape(&p.reference),
            p.n_objects,
            tex_pm(m1),
            tex_pm(m2),
            tex_pm(c1),
            tex_pm(c2)
        );
    }
    let note = PAIRED_NOTE.replace('Δ', "$\\Delta$").replace('−', "$-$");
    let _ = write!(
        o,
        "\t\t\\hline\n\t\\end{{tabular}}\n\t\\caption{{Paired differences of the campaign {}. {}}}\n\\end{{table*}}\n",
        tex_escape(&data.campaign),
        note
    );
    Some(o)
}

/// The paired-differences table as CSV (None without pairs; values scaled as in the table,
/// empty fields without an estimate).
pub fn paired_csv(data: &ReportData) -> Option<String> {
    if data.paired.is_empty() {
        return None;
    }
    let mut o = String::from(
        "variant,reference,n_objects,dm1_x1e4,dm1_err_x1e4,dm2_x1e4,dm2_err_x1e4,dc1_x1e5,dc1_err_x1e5,dc2_x1e5,dc2_err_x1e5,ref_m1_err_x1e4,ref_m2_err_x1e4,estimator\n",
    );
    for p in &data.paired {
        let [m1, m2, c1, c2] = paired_cols(p);
        let e = |x: f64| {
            if x.is_finite() {
                format!("{:.4}", x * 1e4)
            } else {
                String::new()
            }
        };
        let _ = writeln!(
            o,
            "{},{},{},{},{},{},{},{},{},{}",
            csv_field(&p.variant),
            csv_field(&p.reference),
            p.n_objects,
            csv_pm(m1),
            csv_pm(m2),
            csv_pm(c1),
            csv_pm(c2),
            e(p.ref_m1_err),
            e(p.ref_m2_err),
            csv_field(&p.estimator)
        );
    }
    Some(o)
}
