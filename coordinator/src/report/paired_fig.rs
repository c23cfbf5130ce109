//! The paired-differences figure: Δm1 and Δm2 (× 10⁴) of every variant against the
//! reference, with joint-bootstrap error bars and the ±10⁻⁴ band a setting's effect must stay
//! within to be negligible for Roman.

use super::load::ReportData;
use super::plots::{DrawResult, Figure, draw_category_pairs, fmt_sig, text};
use super::{ReportError, Result};
use plotters::coord::Shift;
use plotters::prelude::*;

/// |Δm| below which a setting's effect is negligible (the grey band), 10⁻⁴.
pub const DM_TARGET: f64 = 1e-4;

const BAND_GREY: RGBColor = RGBColor(215, 215, 215);

/// Paired figure: one column per paired variant.
#[derive(Clone, Debug)]
pub struct PairedFigure {
    /// Reference variant (the title says it).
    pub reference: String,
    /// Variant names.
    pub names: Vec<String>,
    /// Per variant: [Δm1, Δm2] × 10⁴ and errors.
    pub dm: Vec<[(f64, f64); 2]>,
}

impl PairedFigure {
    /// The paired entries of a report that have an estimate.
    ///
    /// # Errors
    /// [`ReportError::NothingToPlot`] when none has.
    pub fn from_data(data: &ReportData) -> Result<PairedFigure> {
        let ps: Vec<_> = data.paired.iter().filter(|p| p.has_estimate).collect();
        if ps.is_empty() {
            return Err(ReportError::NothingToPlot {
                plot: "fig_paired_dm".into(),
                reason: "no paired difference has an estimate".into(),
            });
        }
        Ok(PairedFigure {
            reference: ps[0].reference.clone(),
            names: ps.iter().map(|p| p.variant.clone()).collect(),
            dm: ps
                .iter()
                .map(|p| {
                    [
                        (1e4 * p.dm1, 1e4 * p.dm1_err),
                        (1e4 * p.dm2, 1e4 * p.dm2_err),
                    ]
                })
                .collect(),
        })
    }

    /// The y range: every point with its error bar and the band, padded.
    fn y_range(&self) -> (f64, f64) {
        let b = 1e4 * DM_TARGET * 1.5;
        let (mut lo, mut hi) = (-b, b);
        for (v, e) in self.dm.iter().flatten() {
            let e = if e.is_finite() { *e } else { 0.0 };
            if v.is_finite() {
                lo = lo.min(v - e);
                hi = hi.max(v + e);
            }
        }
        let pad = 0.08 * (hi - lo);
        (lo - pad, hi + pad)
    }
}

impl Figure for PairedFigure {
    fn size(&self) -> (u32, u32) {
        ((420 + 120 * self.names.len() as u32).min(1800), 620)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let n = self.names.len();
        let (ylo, yhi) = self.y_range();
        let mut chart = ChartBuilder::on(root)
            .caption(format!("paired Δm against `{}`", self.reference), text(24))
            .margin(14)
            .margin_bottom(70)
            .x_label_area_size(10)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), ylo..yhi)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("Δm × 10⁴ (variant − reference)")
            .y_label_formatter(&|y| fmt_sig(*y))
            .label_style(text(15))
            .axis_desc_style(text(18))
            .draw()?;
        let b = 1e4 * DM_TARGET;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(-0.5, -b), (n as f64 - 0.5, b)],
                BAND_GREY.filled(),
            )))?
            .label("|Δm| < 10⁻⁴")
            .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 18, y + 6)], BAND_GREY.filled()));
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(-0.5, 0.0), (n as f64 - 0.5, 0.0)],
            BLACK.mix(0.6),
        )))?;
        draw_category_pairs(root, &mut chart, &self.dm, ["Δm1", "Δm2"], &self.names, ylo)
    }
}

#[cfg(test)]
mod tests {
    use crate::outputs::{PairedReport, Summary, VariantReport};
    use crate::report::load::{CampaignSource, ReportData};
    use crate::report::{ReportOptions, write_report};
    use shearfarm::stats::BiasSummary;
    use std::path::Path;

    fn data(paired: Vec<PairedReport>) -> ReportData {
        let b = BiasSummary {
            n_objects: 100,
            m1_err: 1e-2,
            m2_err: 1e-2,
            ..Default::default()
        };
        let s = Summary {
            campaign: "exp".into(),
            variants: vec![
                VariantReport::new("cold", 0.02, Some(&b), (4, 4, 0)),
                VariantReport::new("warm", 0.02, Some(&b), (4, 4, 0)),
            ],
            paired,
            ..Default::default()
        };
        ReportData::new(
            s,
            None,
            CampaignSource::NamesOnly,
            Path::new("summary.json"),
        )
        .unwrap()
    }

    fn pair() -> PairedReport {
        PairedReport {
            variant: "warm".into(),
            reference: "cold".into(),
            n_objects: 100,
            dm1: 3.9e-2,
            dm1_err: 2e-3,
            dm2: 1e-4,
            dm2_err: 2e-3,
            dc1: 1e-5,
            dc1_err: 1e-6,
            dc2: 0.0,
            dc2_err: 1e-6,
            ref_m1_err: 1e-2,
            ref_m2_err: 1e-2,
            has_estimate: true,
            estimator: "exact".into(),
            ..Default::default()
        }
    }

    /// With pairs the report writes paired.{md,tex,csv} and the Δm figure; without, neither.
    #[test]
    fn report_writes_the_paired_table_and_figure() {
        let d = tempfile::tempdir().unwrap();
        let out = write_report(&data(vec![pair()]), d.path(), &ReportOptions::default()).unwrap();
        let md = std::fs::read_to_string(d.path().join("paired.md")).unwrap();
        assert!(md.contains("| warm | cold | 100 | 390.00 ± 20.00 | 1.00 ± 20.00 | 1.00 ± 0.10 | 0.00 ± 0.10 | 100.00 |"), "{md}");
        let tex = std::fs::read_to_string(d.path().join("paired.tex")).unwrap();
        assert!(
            tex.contains("warm & cold & 100 & $390.00\\pm20.00$"),
            "{tex}"
        );
        let csv = std::fs::read_to_string(d.path().join("paired.csv")).unwrap();
        assert!(
            csv.lines()
                .nth(1)
                .unwrap()
                .starts_with("warm,cold,100,390.0000,20.0000,"),
            "{csv}"
        );
        assert!(csv.trim_end().ends_with(",exact"), "{csv}");
        assert!(d.path().join("fig_paired_dm.png").exists());
        assert!(d.path().join("fig_paired_dm.svg").exists());
        let report = std::fs::read_to_string(d.path().join("report.md")).unwrap();
        assert!(report.contains("## Paired differences") && report.contains("fig_paired_dm.png"));
        assert!(out.written.iter().any(|p| p.ends_with("paired.csv")));

        // A pair without an estimate: the tables say so, the figure is skipped with a note.
        let mut none = pair();
        none.has_estimate = false;
        none.note = Some("not paired with `cold`: applied shear 0.05 differs".into());
        let d2 = tempfile::tempdir().unwrap();
        let out = write_report(&data(vec![none]), d2.path(), &ReportOptions::default()).unwrap();
        let md = std::fs::read_to_string(d2.path().join("paired.md")).unwrap();
        assert!(
            md.contains("| warm | cold | 100 | – | – | – | – |") && md.contains("0.05 differs"),
            "{md}"
        );
        assert!(!d2.path().join("fig_paired_dm.png").exists());
        assert!(
            out.notes
                .iter()
                .any(|n| n.contains("fig_paired_dm skipped"))
        );

        let d3 = tempfile::tempdir().unwrap();
        write_report(&data(Vec::new()), d3.path(), &ReportOptions::default()).unwrap();
        assert!(!d3.path().join("paired.md").exists());
    }
}
