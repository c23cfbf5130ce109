//! The report's figures as PNG and SVG (plotters; text through the bundled font).
//!
//! * Fig. 1 layout: m = (m1 + m2)/2 against the applied shear with the requirement band
//!   |m| < 10⁻³ and the second-order metacal curve m = g².
//! * Fig. 6 layout: m1, m2 (× 10²) and c1, c2 (× 10⁴) per variant with bootstrap error bars.
//! * Fig. 7 layout: ⟨Δe1⟩, ⟨Δe2⟩ against S/N, true size and measured T ([`super::bins`]).
//! * Fig. 5 layout: histograms of the true magnitude, S/N and T (measured and true).

use super::bins::{BinResidual, Property, RESIDUAL_PROPERTIES, VariantRows};
use super::font::{FAMILY, ensure};
use super::load::ReportData;
use super::{Formats, ReportError, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// Roman's requirement on |m| (the grey band of Figs. 1 and 6).
pub const M_REQUIREMENT: f64 = 1e-3;

/// Result of a drawing call on backend `DB`.
pub type DrawResult<DB> =
    std::result::Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    /// Size in pixels (PNG) or user units (SVG).
    fn size(&self) -> (u32, u32);
    /// Draws the figure.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// Series colours (colour-blind friendly: Okabe–Ito without its pale yellow, then a mid grey,
/// so that the eight HLIS variants get eight colours).
pub const COLOURS: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
    RGBColor(128, 128, 128),
];

/// The colour of series `i`.
pub fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

/// The text style of size `px`.
pub fn text(px: u32) -> TextStyle<'static> {
    (FAMILY, px).into_font().color(&BLACK)
}

const REQ_GREY: RGBColor = RGBColor(215, 215, 215);

/// The two components of per-category values with errors (`vals[i][k] = (value, error)`, k = 0
/// left and 1 right of category i) as error bars and filled circles, one legend entry per
/// component, the legend, and the category names under the axis at `ylo`.
pub(super) fn draw_category_pairs<'a, DB: DrawingBackend + 'a>(
    root: &DrawingArea<DB, Shift>,
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    vals: &[[(f64, f64); 2]],
    labels: [&str; 2],
    names: &[String],
    ylo: f64,
) -> DrawResult<DB> {
    for (k, label) in labels.iter().enumerate() {
        let c = colour(k);
        let dx = if k == 0 { -0.1 } else { 0.1 };
        let pts: Vec<(f64, f64, f64)> = vals
            .iter()
            .enumerate()
            .filter(|(_, v)| v[k].0.is_finite())
            .map(|(i, v)| (i as f64 + dx, v[k].0, v[k].1))
            .collect();
        chart.draw_series(pts.iter().map(|&(x, y, e)| {
            let e = if e.is_finite() { e } else { 0.0 };
            ErrorBar::new_vertical(x, y - e, y, y + e, c.stroke_width(2), 10)
        }))?;
        chart
            .draw_series(
                pts.iter()
                    .map(|&(x, y, _)| Circle::new((x, y), 5, c.filled())),
            )?
            .label(label.to_string())
            .legend(move |(x, y)| Circle::new((x + 9, y), 5, c.filled()));
    }
    draw_legend(chart, SeriesLabelPosition::UpperRight, 15)?;
    // Category names under the axis (category ticks), wrapped at spaces to the slot's width
    // (about 8 px per character at size 15), at most three lines.
    let (_, ybot) = chart.backend_coord(&(0.0, ylo));
    let slot = if names.len() > 1 {
        let (a, _) = chart.backend_coord(&(0.0, ylo));
        let (b, _) = chart.backend_coord(&(1.0, ylo));
        (b - a).unsigned_abs() as usize
    } else {
        usize::MAX / 16
    };
    for (i, name) in names.iter().enumerate() {
        let (px, _) = chart.backend_coord(&(i as f64, ylo));
        for (k, line) in wrap_label(name, (slot / 8).max(6), 3)
            .into_iter()
            .enumerate()
        {
            root.draw(&Text::new(
                line,
                (px, ybot + 10 + 17 * k as i32),
                text(15).pos(Pos::new(HPos::Center, VPos::Top)),
            ))?;
        }
    }
    Ok(())
}

/// `name` split at spaces into lines of at most `width` characters (a longer word stays whole),
/// at most `max_lines` lines (the last one takes the rest).
pub fn wrap_label(name: &str, width: usize, max_lines: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for word in name.split(' ') {
        let full = lines.len() == max_lines;
        match lines.last_mut() {
            Some(l) if full || l.chars().count() + 1 + word.chars().count() <= width => {
                l.push(' ');
                l.push_str(word);
            }
            _ => lines.push(word.to_string()),
        }
    }
    lines
}

/// The series legend in the figures' style (translucent white box, black border) at `pos`,
/// with `px`-pixel labels.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
    px: u32,
) -> DrawResult<DB> {
    chart
        .configure_series_labels()
        .position(pos)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(text(px))
        .draw()
}

/// A tick label with about three significant figures (`0.0123`, `117`, `1.2e-5`; below 1e-9
/// in magnitude it is `0`).
pub fn fmt_sig(x: f64) -> String {
    // Ticks at zero come out as ±1e-17 of floating-point noise.
    let x = if x.abs() < 1e-9 { 0.0 } else { x };
    if x == 0.0 || !x.is_finite() {
        return if x == 0.0 { "0".into() } else { format!("{x}") };
    }
    let a = x.abs();
    if (1e-3..1e5).contains(&a) {
        let dec = (2 - a.log10().floor() as i32).max(0) as usize;
        let t = format!("{x:.dec$}");
        if t.contains('.') {
            t.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            t
        }
    } else {
        format!("{x:.1e}")
    }
}

/// Superscript digits and minus sign for an exponent (`−4` → `⁻⁴`).
pub fn superscript(k: i32) -> String {
    const D: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut o = String::new();
    if k < 0 {
        o.push('⁻');
    }
    for c in k.unsigned_abs().to_string().chars() {
        o.push(D[c.to_digit(10).unwrap_or(0) as usize]);
    }
    o
}

/// A power-of-ten scale for values up to `max_abs`: (multiplier, axis-label suffix), e.g.
/// values ~3e-4 are drawn × 10⁴ and labelled "× 10⁴". No scale (1, "") for 0.1..1000.
pub fn power_scale(max_abs: f64) -> (f64, String) {
    if !(max_abs.is_finite() && max_abs > 0.0) || (0.1..1000.0).contains(&max_abs) {
        return (1.0, String::new());
    }
    let k = -(max_abs.log10().floor() as i32);
    (10f64.powi(k), format!(" × 10{}", superscript(k)))
}

/// Offset of series `slot` of `n` along x, as a fraction `frac` of the axis width `w`, so
/// that points at the same x do not hide each other.
fn jitter(slot: usize, n: usize, w: f64, frac: f64) -> f64 {
    (slot as f64 - (n as f64 - 1.0) / 2.0) * frac * w
}

/// Writes `fig` as `<dest>/<stem>.png` and/or `.svg`; returns the files written.
///
/// # Errors
/// [`ReportError::Draw`] naming the file.
pub fn save(fig: &impl Figure, dest: &Path, stem: &str, formats: Formats) -> Result<Vec<PathBuf>> {
    ensure();
    let mut out = Vec::new();
    let err = |p: &Path, e: String| ReportError::Draw {
        path: p.to_owned(),
        message: e,
    };
    if formats.png {
        let p = dest.join(format!("{stem}.png"));
        {
            let root = BitMapBackend::new(&p, fig.size()).into_drawing_area();
            root.fill(&WHITE).map_err(|e| err(&p, e.to_string()))?;
            fig.draw(&root).map_err(|e| err(&p, e.to_string()))?;
            root.present().map_err(|e| err(&p, e.to_string()))?;
        }
        out.push(p);
    }
    if formats.svg {
        let p = dest.join(format!("{stem}.svg"));
        {
            let root = SVGBackend::new(&p, fig.size()).into_drawing_area();
            root.fill(&WHITE).map_err(|e| err(&p, e.to_string()))?;
            fig.draw(&root).map_err(|e| err(&p, e.to_string()))?;
            root.present().map_err(|e| err(&p, e.to_string()))?;
        }
        out.push(p);
    }
    Ok(out)
}

/// A (value, error) pair's range, padded, always containing `must`.
fn padded_range(vals: impl Iterator<Item = (f64, f64)>, must: &[f64]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (v, e) in vals {
        let e = if e.is_finite() { e } else { 0.0 };
        if v.is_finite() {
            lo = lo.min(v - e);
            hi = hi.max(v + e);
        }
    }
    for &m in must {
        lo = lo.min(m);
        hi = hi.max(m);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        (lo, hi) = (-1.0, 1.0);
    } else if hi <= lo {
        lo -= 1.0;
        hi += 1.0;
    }
    let pad = 0.08 * (hi - lo);
    (lo - pad, hi + pad)
}

/// One point of Fig. 1: variant, applied shear, m = (m1+m2)/2 and its error
/// `sqrt(σ1² + σ2²)/2` (m1 and m2 treated as independent).
#[derive(Clone, Debug, PartialEq)]
pub struct MShearPoint {
    /// Variant.
    pub name: String,
    /// Applied shear magnitude.
    pub shear: f64,
    /// Mean of m1 and m2.
    pub m: f64,
    /// Its error.
    pub err: f64,
}

/// Fig. 1 layout.
#[derive(Clone, Debug)]
pub struct MShearFigure {
    /// The points.
    pub points: Vec<MShearPoint>,
}

impl MShearFigure {
    /// The finished variants of a report.
    ///
    /// # Errors
    /// [`ReportError::NothingToPlot`] when no variant has finite m1 and m2.
    pub fn from_data(data: &ReportData) -> Result<MShearFigure> {
        let points: Vec<MShearPoint> = data
            .finished()
            .filter(|v| v.summary.m1.is_finite() && v.summary.m2.is_finite())
            .map(|v| {
                let s = &v.summary;
                MShearPoint {
                    name: v.name().to_string(),
                    shear: v.spec.as_ref().map_or(s.shear, |sp| sp.sim.shear),
                    m: 0.5 * (s.m1 + s.m2),
                    err: 0.5 * (s.m1_err.powi(2) + s.m2_err.powi(2)).sqrt(),
                }
            })
            .collect();
        if points.is_empty() {
            return Err(ReportError::NothingToPlot {
                plot: "fig1_m_vs_shear".into(),
                reason: "no variant has finite m1 and m2".into(),
            });
        }
        Ok(MShearFigure { points })
    }
}

impl MShearFigure {
    /// The y range (m × 10²) of the figure: every error bar's ends (not only the points), the
    /// requirement band's neighbourhood and the m = g² curve at the largest shear, padded, plus
    /// an empty band at the bottom of [`MShearFigure::legend_fraction`] of the axis for the
    /// legend (drawn lower right), so that no bar runs under it (issue 20: the legend box hid
    /// the lower half of the bars, which read as bars clipped at the axis).
    pub fn y_range(&self) -> (f64, f64) {
        let gmax = self.points.iter().map(|p| p.shear).fold(0.0, f64::max);
        let (lo, hi) = padded_range(
            self.points.iter().map(|p| (1e2 * p.m, 1e2 * p.err)),
            &[-0.15, 0.15, 1e2 * gmax * gmax],
        );
        let f = self.legend_fraction();
        (lo - f / (1.0 - f) * (hi - lo), hi)
    }

    /// Fraction of the plot's height the legend takes (two rows for the band and the curve,
    /// one per variant; about 22 px per row and 24 px of frame out of a 520 px plot area).
    pub fn legend_fraction(&self) -> f64 {
        ((22.0 * (self.points.len() + 2) as f64 + 24.0) / 520.0).min(0.6)
    }
}

impl Figure for MShearFigure {
    fn size(&self) -> (u32, u32) {
        (900, 650)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let gmax = self.points.iter().map(|p| p.shear).fold(0.0, f64::max);
        let xmax = if gmax > 0.0 { gmax * 1.15 } else { 0.1 };
        let curve: Vec<(f64, f64)> = (0..=100)
            .map(|i| {
                let g = xmax * i as f64 / 100.0;
                (g, 1e2 * g * g)
            })
            .collect();
        let (ylo, yhi) = self.y_range();
        let mut chart = ChartBuilder::on(root)
            .caption("multiplicative bias against applied shear", text(24))
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..xmax, ylo..yhi)?;
        chart
            .configure_mesh()
            .x_desc("applied shear g")
            .y_desc("m × 10²  (mean of m1, m2)")
            .x_label_formatter(&|x| fmt_sig(*x))
            .y_label_formatter(&|y| fmt_sig(*y))
            .label_style(text(15))
            .axis_desc_style(text(18))
            .draw()?;
        let req = 1e2 * M_REQUIREMENT;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, -req), (xmax, req)],
                REQ_GREY.filled(),
            )))?
            .label("requirement |m| < 10⁻³")
            .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], REQ_GREY.filled()));
        chart
            .draw_series(LineSeries::new(curve, BLACK.stroke_width(2)))?
            .label("m = g² (second-order metacal bias)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(2)));
        let n = self.points.len();
        for (i, p) in self.points.iter().enumerate() {
            let c = colour(i);
            let (y, e) = (1e2 * p.m, 1e2 * p.err);
            // Variants at the same shear are spread a little along x.
            let same = self.points.iter().filter(|q| q.shear == p.shear).count();
            let x = p.shear
                + if same > 1 {
                    jitter(i, n, xmax, 0.006)
                } else {
                    0.0
                };
            chart.draw_series(std::iter::once(ErrorBar::new_vertical(
                x,
                y - e,
                y,
                y + e,
                c.stroke_width(2),
                10,
            )))?;
            chart
                .draw_series(std::iter::once(Circle::new((x, y), 5, c.filled())))?
                .label(p.name.clone())
                .legend(move |(x, y)| Circle::new((x + 9, y), 5, c.filled()));
        }
        draw_legend(&mut chart, SeriesLabelPosition::LowerRight, 15)?;
        Ok(())
    }
}

/// Fig. 6 layout: m and c per variant.
#[derive(Clone, Debug)]
pub struct BiasFigure {
    /// Variant names.
    pub names: Vec<String>,
    /// Per variant: [m1, m2] × 10² and errors.
    pub m: Vec<[(f64, f64); 2]>,
    /// Per variant: [c1, c2] × 10⁴ and errors.
    pub c: Vec<[(f64, f64); 2]>,
}

impl BiasFigure {
    /// The finished variants of a report.
    ///
    /// # Errors
    /// [`ReportError::NothingToPlot`] when no variant has an estimate.
    pub fn from_data(data: &ReportData) -> Result<BiasFigure> {
        let vs: Vec<_> = data.finished().collect();
        if vs.is_empty() {
            return Err(ReportError::NothingToPlot {
                plot: "fig6_bias_per_variant".into(),
                reason: "no variant has an estimate".into(),
            });
        }
        Ok(BiasFigure {
            names: vs.iter().map(|v| v.name().to_string()).collect(),
            m: vs
                .iter()
                .map(|v| {
                    let s = &v.summary;
                    [(1e2 * s.m1, 1e2 * s.m1_err), (1e2 * s.m2, 1e2 * s.m2_err)]
                })
                .collect(),
            c: vs
                .iter()
                .map(|v| {
                    let s = &v.summary;
                    [(1e4 * s.c1, 1e4 * s.c1_err), (1e4 * s.c2, 1e4 * s.c2_err)]
                })
                .collect(),
        })
    }

    fn panel<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        area: &DrawingArea<DB, Shift>,
        vals: &[[(f64, f64); 2]],
        what: [&str; 2],
        ylabel: &str,
        band: Option<f64>,
    ) -> DrawResult<DB> {
        let n = self.names.len();
        let must = match band {
            Some(b) => vec![-b * 1.5, b * 1.5],
            None => vec![0.0],
        };
        let (ylo, yhi) = padded_range(vals.iter().flat_map(|v| v.iter().copied()), &must);
        let mut chart = ChartBuilder::on(area)
            .margin(14)
            .margin_bottom(70)
            .x_label_area_size(10)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), ylo..yhi)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc(ylabel)
            .y_label_formatter(&|y| fmt_sig(*y))
            .label_style(text(15))
            .axis_desc_style(text(18))
            .draw()?;
        if let Some(b) = band {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(-0.5, -b), (n as f64 - 0.5, b)],
                    REQ_GREY.filled(),
                )))?
                .label("requirement |m| < 10⁻³")
                .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], REQ_GREY.filled()));
        }
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(-0.5, 0.0), (n as f64 - 0.5, 0.0)],
            BLACK.mix(0.6),
        )))?;
        draw_category_pairs(root, &mut chart, vals, what, &self.names, ylo)
    }
}

impl Figure for BiasFigure {
    fn size(&self) -> (u32, u32) {
        ((500 + 110 * self.names.len() as u32).min(1800) * 2, 620)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let titled = root.titled("shear bias per variant", text(24))?;
        let (l, r) = titled.split_horizontally(titled.dim_in_pixel().0 / 2);
        self.panel(
            root,
            &l,
            &self.m,
            ["m1", "m2"],
            "m × 10²",
            Some(1e2 * M_REQUIREMENT),
        )?;
        self.panel(root, &r, &self.c, ["c1", "c2"], "c × 10⁴", None)?;
        Ok(())
    }
}

/// One panel series of Fig. 7: a variant's bins against one property.
#[derive(Clone, Debug)]
pub struct ResidualSeries {
    /// Variant.
    pub name: String,
    /// Series index (colour).
    pub slot: usize,
    /// The bins kept.
    pub bins: Vec<BinResidual>,
}

/// Fig. 7 layout: 2 rows (Δe1, Δe2, or R11, R22 with [`ResidualFigure::response`]) × 3
/// properties.
#[derive(Clone, Debug)]
pub struct ResidualFigure {
    /// Per property (in [`RESIDUAL_PROPERTIES`] order): the series with at least one bin.
    pub panels: Vec<(Property, Vec<ResidualSeries>)>,
    /// Draw each bin's response R11, R22 (shear + selection) instead of the residual
    /// (`fig7_response`: where metacal's response falls with S/N and size).
    pub response: bool,
}

impl ResidualFigure {
    /// The same bins drawn as their responses (`fig7_response`).
    pub fn responses(&self) -> ResidualFigure {
        ResidualFigure {
            panels: self.panels.clone(),
            response: true,
        }
    }
}

impl ResidualFigure {
    /// From the scanned rows; bins with fewer than `min_per_bin` rows are skipped (each skip is
    /// returned as a message).
    ///
    /// The figure is [`ReportError::NothingToPlot`] when no bin of any variant survives (the
    /// messages are returned either way).
    pub fn from_rows(
        rows: &[VariantRows],
        min_per_bin: u64,
    ) -> (Result<ResidualFigure>, Vec<String>) {
        let mut notes = Vec::new();
        let mut panels = Vec::new();
        let mut any = false;
        for (k, &p) in RESIDUAL_PROPERTIES.iter().enumerate() {
            let mut series = Vec::new();
            for (slot, v) in rows.iter().enumerate() {
                let (bins, skipped) = v.residuals[k].result(min_per_bin);
                for s in skipped {
                    notes.push(format!("fig7, variant `{}`: skipped {s}", v.name));
                }
                if bins.is_empty() {
                    notes.push(format!(
                        "fig7, variant `{}`: no bin of {} has {} rows ({} usable rows in all); panel left without it",
                        v.name,
                        p.name(),
                        min_per_bin,
                        v.n_usable
                    ));
                } else {
                    any = true;
                    series.push(ResidualSeries {
                        name: v.name.clone(),
                        slot,
                        bins,
                    });
                }
            }
            panels.push((p, series));
        }
        if !any {
            let e = ReportError::NothingToPlot {
                plot: "fig7_residuals".into(),
                reason: format!(
                    "no bin of any variant has at least {min_per_bin} usable rows (lower --min-per-bin or run more objects)"
                ),
            };
            return (Err(e), notes);
        }
        (
            Ok(ResidualFigure {
                panels,
                response: false,
            }),
            notes,
        )
    }
}

impl Figure for ResidualFigure {
    fn size(&self) -> (u32, u32) {
        (1500, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let title = if self.response {
            "shear response per bin: R11, R22 (shear + selection response; jackknife errors)"
        } else {
            "mean shear residual per bin (shear and selection response in each bin)"
        };
        let titled = root.titled(title, text(24))?;
        let response = self.response;
        let cells = titled.split_evenly((2, 3));
        for (k, (prop, series)) in self.panels.iter().enumerate() {
            for comp in 0..2 {
                let area = &cells[comp * 3 + k];
                // S/N spans decades: a log axis when every bin centre is positive.
                let log_x = *prop == Property::Snr
                    && series.iter().all(|s| s.bins.iter().all(|b| b.x > 0.0));
                let pts = series.iter().flat_map(|s| {
                    s.bins
                        .iter()
                        .map(move |b| (if log_x { b.x.log10() } else { b.x }, 0.0))
                });
                let (xlo, xhi) = padded_range(pts, &[]);
                let (xlo, xhi) = if log_x {
                    (10f64.powf(xlo), 10f64.powf(xhi))
                } else {
                    (xlo, xhi)
                };
                // Range from the points and their errors, an error counted at most 3× the
                // median error of the panel (one unstable bin does not flatten the rest; its
                // bar is clipped).
                let mut errs: Vec<f64> = series
                    .iter()
                    .flat_map(|s| s.bins.iter().map(move |b| bin_value(b, comp, response).1))
                    .filter(|e| e.is_finite())
                    .collect();
                errs.sort_by(f64::total_cmp);
                let cap = 3.0 * super::bins::quantile_sorted(&errs, 0.5);
                let cap = if cap.is_finite() && cap > 0.0 {
                    cap
                } else {
                    f64::INFINITY
                };
                let vals: Vec<(f64, f64)> = series
                    .iter()
                    .flat_map(|s| {
                        s.bins.iter().map(move |b| {
                            let (v, e) = bin_value(b, comp, response);
                            (v, e.min(cap))
                        })
                    })
                    .collect();
                let max_abs = vals
                    .iter()
                    .map(|(v, e)| v.abs() + if e.is_finite() { *e } else { 0.0 })
                    .fold(0.0, f64::max);
                // A response is of order 1 and needs no zero in its range.
                let (scale, suffix) = if response {
                    (1.0, String::new())
                } else {
                    power_scale(max_abs)
                };
                let anchor: &[f64] = if response { &[] } else { &[0.0] };
                let (ylo, yhi) =
                    padded_range(vals.iter().map(|(v, e)| (v * scale, e * scale)), anchor);
                let ydesc = if response {
                    format!("R{0}{0}", comp + 1)
                } else {
                    format!("⟨Δe{}⟩{suffix}", comp + 1)
                };
                let p = ResidualPanel {
                    x: (xlo, xhi),
                    log_x,
                    y: (ylo, yhi),
                    label: prop.label(),
                    ydesc,
                    comp,
                    legend: k == 0 && comp == 0,
                    scale,
                    response,
                };
                if log_x {
                    p.draw(area, (xlo..xhi).log_scale(), series)?;
                } else {
                    p.draw(area, xlo..xhi, series)?;
                }
            }
        }
        Ok(())
    }
}

/// One Fig. 7 panel's geometry and labels (drawn on a linear or a log x axis).
struct ResidualPanel {
    x: (f64, f64),
    log_x: bool,
    y: (f64, f64),
    label: &'static str,
    ydesc: String,
    comp: usize,
    legend: bool,
    scale: f64,
    /// Draw the bins' responses (no zero line).
    response: bool,
}

/// A bin's (value, error) of component `comp`: the residual Δe, or the response R.
fn bin_value(b: &BinResidual, comp: usize, response: bool) -> (f64, f64) {
    if response {
        (b.response[comp], b.response_err[comp])
    } else {
        (b.delta[comp], b.err[comp])
    }
}

impl ResidualPanel {
    /// `x` at fraction `t` of the axis (in log units on a log axis).
    fn at(&self, t: f64) -> f64 {
        let (lo, hi) = self.x;
        if self.log_x {
            lo * (hi / lo).powf(t)
        } else {
            lo + t * (hi - lo)
        }
    }

    /// `x` moved by the slot's jitter (multiplicative on a log axis).
    fn jittered(&self, x: f64, j: usize, n: usize) -> f64 {
        let (lo, hi) = self.x;
        if self.log_x {
            x * 10f64.powf(jitter(j, n, (hi / lo).log10(), 0.008))
        } else {
            x + jitter(j, n, hi - lo, 0.008)
        }
    }

    fn draw<DB: DrawingBackend, XR>(
        &self,
        area: &DrawingArea<DB, Shift>,
        xr: XR,
        series: &[ResidualSeries],
    ) -> DrawResult<DB>
    where
        XR: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
        XR::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
    {
        let ((xlo, xhi), (ylo, yhi), comp, scale) = (self.x, self.y, self.comp, self.scale);
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(xr, ylo..yhi)?;
        let xdesc = if self.log_x {
            format!("{} (log scale)", self.label)
        } else {
            self.label.to_string()
        };
        chart
            .configure_mesh()
            .x_desc(xdesc)
            .y_desc(self.ydesc.as_str())
            .label_style(text(13))
            .axis_desc_style(text(16))
            .y_label_formatter(&|y| fmt_sig(*y))
            .x_label_formatter(&|x| fmt_sig(*x))
            .x_labels(6)
            .draw()?;
        if !self.response {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(xlo, 0.0), (xhi, 0.0)],
                BLACK.mix(0.6),
            )))?;
        }
        if series.is_empty() {
            chart.draw_series(std::iter::once(Text::new(
                "no bin with enough rows",
                (self.at(0.05), 0.5 * (ylo + yhi)),
                text(15),
            )))?;
        }
        let ns = series.len();
        for (j, s) in series.iter().enumerate() {
            let c = colour(s.slot);
            let value = |b: &BinResidual| bin_value(b, comp, self.response);
            chart.draw_series(s.bins.iter().filter(|b| value(b).1.is_finite()).map(|b| {
                let (v, e) = value(b);
                let (y, e) = (scale * v, scale * e);
                let x = self.jittered(b.x, j, ns);
                ErrorBar::new_vertical(x, y - e, y, y + e, c.stroke_width(2), 8)
            }))?;
            let ann = chart.draw_series(s.bins.iter().map(|b| {
                Circle::new(
                    (self.jittered(b.x, j, ns), scale * value(b).0),
                    4,
                    c.filled(),
                )
            }))?;
            if self.legend {
                ann.label(s.name.clone())
                    .legend(move |(x, y)| Circle::new((x + 9, y), 5, c.filled()));
            }
        }
        if self.legend && !series.is_empty() {
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight, 13)?;
        }
        Ok(())
    }
}

/// Fig. 5 layout: histograms of magnitude, S/N and T per variant.
#[derive(Clone, Debug)]
pub struct HistogramFigure {
    /// The scanned rows.
    pub rows: Vec<VariantRows>,
    /// The paper's sample numbers, drawn as reference lines (realistic HLIS campaigns).
    pub paper: Option<shearfarm::hlis::population::PaperNumbers>,
}

impl HistogramFigure {
    /// The reference lines of a panel (by its first histogram index): (x, label).
    fn references(&self, idx: usize) -> Vec<(f64, String)> {
        let Some(p) = self.paper else {
            return Vec::new();
        };
        // This sample's value (first variant) beside the paper's.
        let first = self.rows.first();
        let here = |what: &str, x: Option<f64>| {
            x.map(|x| format!("; here {what} {}", fmt_sig(x)))
                .unwrap_or_default()
        };
        match idx {
            0 => vec![(
                p.mean_mag[1],
                format!(
                    "paper: mean H158 {}{}",
                    fmt_sig(p.mean_mag[1]),
                    here("mean", first.map(|v| v.means[0]))
                ),
            )],
            1 => vec![
                (
                    p.median_snr[1],
                    format!(
                        "paper: median H158 coadd {}{}",
                        fmt_sig(p.median_snr[1]),
                        here("median", first.map(|v| v.medians[1]))
                    ),
                ),
                (
                    p.median_snr_multi,
                    format!("paper: median multi-band {}", fmt_sig(p.median_snr_multi)),
                ),
            ],
            2 => vec![(
                p.mean_t,
                format!(
                    "paper: mean input T {}{}",
                    fmt_sig(p.mean_t),
                    here("mean true", first.map(|v| v.means[3]))
                ),
            )],
            _ => Vec::new(),
        }
    }
}

fn steps(h: &super::bins::Histogram) -> Vec<(f64, f64)> {
    let w = h.width();
    let mut pts = vec![(h.lo, 0.0)];
    for (i, &c) in h.counts.iter().enumerate() {
        let x0 = h.lo + w * i as f64;
        pts.push((x0, c as f64));
        pts.push((x0 + w, c as f64));
    }
    pts.push((h.hi, 0.0));
    pts
}

/// The panel of the histogram figure that carries the legend (the one without reference lines).
const LEGEND_PANEL: &str = "true half-light radius";

impl Figure for HistogramFigure {
    fn size(&self) -> (u32, u32) {
        (1900, 560)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let title = if self.paper.is_some() {
            "input and measured galaxy properties (grey: the paper's sample, Sec. 5.1)"
        } else {
            "input and measured galaxy properties"
        };
        let titled = root.titled(title, text(24))?;
        let cells = titled.split_evenly((1, 4));
        // (histogram indices, x label): magnitude; size; S/N; T (measured solid, true dashed).
        let panels: [(&[usize], &str); 4] = [
            (&[0], "true magnitude (AB)"),
            (&[4], "true half-light radius [arcsec]"),
            (&[1], "S/N (noshear)"),
            (&[2, 3], "T [arcsec²]: measured (solid), true (dashed)"),
        ];
        for (cell, (idx, xlabel)) in cells.iter().zip(panels) {
            let Some(first) = self.rows.first() else {
                return Ok(());
            };
            let h0 = &first.hists[idx[0]];
            let ymax = self
                .rows
                .iter()
                .flat_map(|v| {
                    idx.iter()
                        .flat_map(move |&i| v.hists[i].counts.iter().copied())
                })
                .max()
                .unwrap_or(1)
                .max(1) as f64
                * if self.paper.is_some() { 1.35 } else { 1.1 };
            let mut chart = ChartBuilder::on(cell)
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(h0.lo..h0.hi, 0.0..ymax)?;
            chart
                .configure_mesh()
                .x_desc(xlabel)
                .y_desc("objects per bin")
                .y_label_formatter(&|y| format!("{y:.0}"))
                .x_label_formatter(&|x| fmt_sig(*x))
                .label_style(text(13))
                .axis_desc_style(text(16))
                .x_labels(6)
                .draw()?;
            for (slot, v) in self.rows.iter().enumerate() {
                let c = colour(slot);
                for (j, &i) in idx.iter().enumerate() {
                    let pts = steps(&v.hists[i]);
                    if j == 0 {
                        let a = chart.draw_series(LineSeries::new(pts, c.stroke_width(2)))?;
                        if xlabel.starts_with(LEGEND_PANEL) {
                            a.label(format!("{} ({} rows)", v.name, v.n_usable)).legend(
                                move |(x, y)| {
                                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                                },
                            );
                        }
                    } else {
                        chart.draw_series(DashedLineSeries::new(pts, 6, 4, c.stroke_width(2)))?;
                    }
                }
            }
            let grey = RGBColor(110, 110, 110);
            for (k, (x, label)) in self.references(idx[0]).into_iter().enumerate() {
                if !(h0.lo..h0.hi).contains(&x) {
                    continue;
                }
                chart.draw_series(DashedLineSeries::new(
                    vec![(x, 0.0), (x, ymax * 0.86)],
                    5,
                    4,
                    grey.stroke_width(2),
                ))?;
                chart.draw_series(std::iter::once(Text::new(
                    label,
                    (
                        h0.hi - (h0.hi - h0.lo) * 0.02,
                        ymax * (0.985 - 0.05 * k as f64),
                    ),
                    text(12).color(&grey).pos(Pos::new(HPos::Right, VPos::Top)),
                )))?;
            }
            if xlabel.starts_with(LEGEND_PANEL) {
                draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, 13)?;
            }
        }
        Ok(())
    }
}
