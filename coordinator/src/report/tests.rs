//! Report tests: known-answer binned residuals, table layouts, every figure into a tempdir
//! (PNG decodes, SVG carries the axis labels as text), the error paths, and inspect.

use super::bins::{Binning, Histogram, Property, ResidualAccumulator, true_t};
use super::load::{self, CampaignSource, ReportData};
use super::*;
use crate::outputs::{CampaignRecord, Summary, VariantReport, write_outputs};
use crate::rowfile::RowFileWriter;
use shearfarm::SfRng;
use shearfarm::rng::Purpose;
use shearfarm::row::{MetacalType, ShapeMeasurement, ShapeRow, Truth};
use shearfarm_proto::JobKey;
use std::path::Path;

const STEP: f64 = 0.01;

/// A synthetic row: noshear shape `g`, responses `resp` (so `g[1p] − g[1m] = 2·step·R11`),
/// S/N per metacal type, measured T, true hlr and magnitude.
#[allow(clippy::too_many_arguments)]
fn row(
    realisation: u8,
    object: u32,
    variant: u16,
    g: [f64; 2],
    resp: [f64; 2],
    s2n: [f64; 5],
    t: f64,
    hlr: f64,
    mag: f64,
) -> ShapeRow {
    let mut mcal = [ShapeMeasurement::default(); 5];
    for (k, m) in mcal.iter_mut().enumerate() {
        let (s1, s2) = MetacalType::ALL[k].shear(STEP);
        m.g = [g[0] + s1 * resp[0], g[1] + s2 * resp[1]];
        m.s2n = s2n[k];
        m.t = t;
        m.flux = 1000.0;
    }
    ShapeRow {
        region: 7,
        realisation,
        object,
        variant,
        ring_twin: false,
        stamp: 64,
        mcal,
        truth: Truth {
            mag,
            hlr,
            g: [0.0; 2],
            offset: [0.0; 2],
            flux: 1000.0,
        },
    }
}

#[test]
fn binned_residual_recovers_m_and_c_without_selection() {
    // g_ns = R (1 + m) γ + c in realisation 0 (γ = (g, 0)): Δ1 = m g + c1/R, Δ2 = c2/R.
    let (r0, m, c1, c2, shear) = (0.8, 0.003, 2e-4, -5e-4, 0.02);
    let binning = Binning::from_edges(vec![20.0, 40.0]);
    let mut acc = ResidualAccumulator::new(Property::Snr, binning, shear, STEP, 10);
    for i in 0..300u32 {
        let s2n = 10.0 + (i % 50) as f64; // 10..59: bins (<20), [20,40), [40,∞)
        let g = [r0 * (1.0 + m) * shear + c1, c2];
        acc.add(&row(0, i, 0, g, [r0, r0], [s2n; 5], 0.5, 1.0, 22.0));
    }
    let (bins, skipped) = acc.result(10);
    assert!(skipped.is_empty(), "{skipped:?}");
    assert_eq!(bins.len(), 3);
    assert_eq!(bins.iter().map(|b| b.n).sum::<u64>(), 300);
    for b in &bins {
        assert!((b.delta[0] - (m * shear + c1 / r0)).abs() < 1e-12, "{b:?}");
        assert!((b.delta[1] - c2 / r0).abs() < 1e-12, "{b:?}");
        assert!((b.response[0] - r0).abs() < 1e-12);
        // Noise-free rows: every jackknife replicate is the same, error 0.
        assert!(b.err[0].abs() < 1e-12 && b.err[1].abs() < 1e-12);
    }
    assert!(
        (bins[0].x - 14.5).abs() < 1e-9,
        "mean S/N of 10..19: {}",
        bins[0].x
    );
}

/// The response figure's bins: each bin's R11, R22 is the mean response of its rows (known
/// per S/N here, 0.5 below S/N 20 and 0.8 above with a spread), and its jackknife error is the
/// error of that mean: within 30 %, 3× the 50-group jackknife's own scatter of 1/√98 (seeds
/// 5–11 gave ratios 0.77–1.18).
#[test]
fn binned_response_follows_snr_with_its_jackknife_error() {
    let binning = Binning::from_edges(vec![20.0]);
    let mut acc = ResidualAccumulator::new(Property::Snr, binning, 0.02, STEP, 50);
    let mut rng = SfRng::from_seed(5);
    let mut hi = Vec::new();
    for i in 0..2000u32 {
        let s2n = 10.0 + (i % 20) as f64; // 10..29: bins (<20) and [20, ∞)
        let r = if s2n < 20.0 {
            [0.5, 0.5]
        } else {
            let r = [0.8 + 0.1 * rng.normal(), 0.8 + 0.1 * rng.normal()];
            hi.push(r[0]);
            r
        };
        acc.add(&row(0, i, 0, [0.0, 0.0], r, [s2n; 5], 0.5, 1.0, 22.0));
    }
    let (bins, _) = acc.result(10);
    assert_eq!(bins.len(), 2);
    assert!((bins[0].response[0] - 0.5).abs() < 1e-12 && (bins[0].response[1] - 0.5).abs() < 1e-12);
    assert!(bins[0].response_err[0].abs() < 1e-12, "{:?}", bins[0]);
    let n = hi.len() as f64;
    let mean = hi.iter().sum::<f64>() / n;
    let sd = (hi.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    assert!(
        (bins[1].response[0] - mean).abs() < 1e-12,
        "{:?} vs {mean}",
        bins[1]
    );
    for e in bins[1].response_err {
        let ratio = e / (sd / n.sqrt());
        assert!((0.7..1.3).contains(&ratio), "jackknife/expected = {ratio}");
    }
}

#[test]
fn binned_residual_includes_the_selection_response() {
    // One bin [10, 20). Half the rows have g1 = +a + c, half −a + c; all have S/N 15 on the
    // noshear, 1m, 2p, 2m images; the +a rows also on 1p, the −a rows have S/N 25 on 1p (out
    // of the bin). Then ⟨g1⟩_{S(1p)} = a + c, ⟨g1⟩_{S(1m)} = c: R_S,11 = a / (2 step), and
    // Δ1 = c / (R0 + a/(2 step)). γ = 0 (realisation 2 has no shear on component 1).
    let (a, c, r0) = (0.004, 1e-3, 0.5);
    let binning = Binning::from_edges(vec![10.0, 20.0]);
    let mut acc = ResidualAccumulator::new(Property::Snr, binning.clone(), 0.0, STEP, 4);
    let mut truth_acc =
        ResidualAccumulator::new(Property::TrueT, Binning::from_edges(vec![]), 0.0, STEP, 4);
    for i in 0..200u32 {
        let plus = i % 2 == 0;
        let g1 = if plus { a + c } else { -a + c };
        let s1p = if plus { 15.0 } else { 25.0 };
        let r = row(
            2,
            i,
            0,
            [g1, 0.0],
            [r0, r0],
            [15.0, s1p, 15.0, 15.0, 15.0],
            0.5,
            1.0,
            22.0,
        );
        acc.add(&r);
        truth_acc.add(&r);
    }
    let (bins, _) = acc.result(10);
    let b = bins.iter().find(|b| b.n == 200).expect("the [10,20) bin");
    let expect = c / (r0 + a / (2.0 * STEP));
    assert!(
        (b.delta[0] - expect).abs() < 1e-12,
        "{} vs {expect}",
        b.delta[0]
    );
    assert!((b.response[0] - (r0 + a / (2.0 * STEP))).abs() < 1e-12);
    assert!((b.response[1] - r0).abs() < 1e-12);
    // A true property selects the same rows on every image: no selection response.
    let (tb, _) = truth_acc.result(10);
    assert_eq!(tb.len(), 1);
    assert!((tb[0].delta[0] - c / r0).abs() < 1e-12);
    assert!((tb[0].x - true_t(1.0)).abs() < 1e-12);
}

#[test]
fn jackknife_error_matches_the_analytic_error_of_the_mean() {
    // g1 = R γ + e, e ~ N(0, σ), R exact: Δ1 = mean(e)/R with error σ/(R √n). The jackknife
    // over K = 40 groups estimates it with a relative scatter ≈ √(2/(K−1)) ≈ 0.23; seeded, so
    // the tolerance 0.4 (1.7 of that scatter) is met deterministically.
    let (r0, sigma, n) = (0.7, 0.25, 4000u32);
    let mut acc =
        ResidualAccumulator::new(Property::Snr, Binning::from_edges(vec![]), 0.02, STEP, 40);
    let mut rng = SfRng::for_key(11, Purpose::Other, &[1]);
    let mut sum = 0.0;
    for i in 0..n {
        let e = sigma * rng.normal();
        sum += e;
        acc.add(&row(
            0,
            i,
            0,
            [r0 * 0.02 + e, e],
            [r0, r0],
            [30.0; 5],
            0.5,
            1.0,
            22.0,
        ));
    }
    let (bins, _) = acc.result(10);
    let b = bins[0];
    assert!((b.delta[0] - sum / n as f64 / r0).abs() < 1e-12);
    let analytic = sigma / (r0 * (n as f64).sqrt());
    let ratio = b.err[0] / analytic;
    assert!((ratio - 1.0).abs() < 0.4, "jackknife / analytic = {ratio}");
}

#[test]
fn bins_skip_sparse_bins_and_quantile_edges_split_evenly() {
    let s: Vec<f64> = (1..=100).map(f64::from).collect();
    let b = Binning::quantiles(&s, 4);
    assert_eq!(b.n_bins(), 4);
    let mut counts = [0; 4];
    for x in &s {
        counts[b.index(*x).unwrap()] += 1;
    }
    assert_eq!(counts, [25, 25, 25, 25]);
    assert_eq!(Binning::quantiles(&[3.0; 50], 6).n_bins(), 1);
    assert_eq!(b.index(f64::NAN), None);
    // Only 5 rows in the last bin: skipped with a message naming it.
    let mut acc = ResidualAccumulator::new(
        Property::Snr,
        Binning::from_edges(vec![50.0]),
        0.02,
        STEP,
        4,
    );
    for i in 0..105u32 {
        let s2n = if i < 100 { 20.0 } else { 80.0 };
        acc.add(&row(
            0,
            i,
            0,
            [0.016, 0.0],
            [0.8, 0.8],
            [s2n; 5],
            0.5,
            1.0,
            22.0,
        ));
    }
    let (bins, skipped) = acc.result(20);
    assert_eq!(bins.len(), 1);
    assert_eq!(skipped.len(), 1);
    assert!(
        skipped[0].contains("bin 2 of S/N (5 rows < 20)"),
        "{skipped:?}"
    );
    let mut h = Histogram::new(0.0, 10.0, 5);
    for x in [0.0, 1.9, 2.0, 9.99, 10.0, -1.0, f64::NAN] {
        h.add(x);
    }
    assert_eq!(h.counts, vec![2, 1, 0, 0, 1]);
    assert_eq!(h.outside, 2);
}

// ---------------------------------------------------------------- tables

fn report_line(name: &str, shear: f64, m1: f64, c2: f64, has: bool) -> VariantReport {
    VariantReport {
        name: name.into(),
        shear,
        n_objects: if has { 1000 } else { 0 },
        r11: 0.8,
        r22: 0.8,
        m1,
        m1_err: 1e-3,
        m2: -2e-4,
        m2_err: 1e-3,
        c1: -2e-6,
        c1_err: 1.4e-5,
        c2,
        c2_err: 1.4e-5,
        jobs_total: 8,
        jobs_done: 8,
        jobs_failed: 0,
        has_estimate: has,
    }
}

fn record(
    variants: &[(&str, &str)],
    regions: u32,
    objects: u32,
) -> (CampaignRecord, crate::ResolvedCampaign) {
    let mut t =
        format!("name = \"t\"\nobjects_per_region = {objects}\n[regions]\ncount = {regions}\n");
    for (n, p) in variants {
        t.push_str(&format!("[[variants]]\nname = \"{n}\"\npreset = \"{p}\"\n"));
    }
    let rc = crate::Campaign::from_toml(&t).unwrap().resolve().unwrap();
    (CampaignRecord::from_resolved(&rc), rc)
}

fn data_with(rec: &CampaignRecord, lines: Vec<VariantReport>) -> ReportData {
    let s = Summary {
        campaign: "t".into(),
        seed: 1,
        bootstrap_replicates: 200,
        bootstrap_seed: 1,
        is_final: true,
        paired: Vec::new(),
        variants: lines,
    };
    ReportData::new(
        s,
        Some(rec.clone()),
        CampaignSource::NamesOnly,
        Path::new("x"),
    )
    .unwrap()
}

#[test]
fn table3_has_the_paper_layout_in_three_formats() {
    let (rec, _) = record(
        &[
            ("basic-0.02", "basic-0.02"),
            ("doublesky-0.02", "doublesky-0.02"),
        ],
        2,
        10,
    );
    let d = data_with(
        &rec,
        vec![
            report_line("basic-0.02", 0.02, 1e-4, 1.06e-4, true),
            report_line("doublesky-0.02", 0.02, f64::NAN, f64::NAN, false),
        ],
    );
    let md = tables::table3_markdown(&d);
    assert!(md.contains("| basic-0.02 | Gaussian | Gaussian | 0.02 | 5714.36 e⁻/arcsec² | 1000 | 0.01 ± 0.10 | -0.02 ± 0.10 | -0.02 ± 0.14 | 1.06 ± 0.14 |"), "{md}");
    assert!(md.contains("| doublesky-0.02 | Gaussian | Gaussian | 0.02 | 11428.72 e⁻/arcsec² | 0 | – | – | – | – |"), "{md}");
    let tex = tables::table3_latex(&d);
    assert!(tex.contains("basic-0.02 & Gaussian & Gaussian & 0.02 & 5714.36 e-/arcsec$^2$ & $0.01\\pm0.10$ & $-0.02\\pm0.10$ & $-0.02\\pm0.14$ & $1.06\\pm0.14$\\\\"), "{tex}");
    assert!(tex.contains("$m_{1}\\times10^{2}$"));
    let csv = tables::table3_csv(&d);
    let lines: Vec<&str> = csv.lines().collect();
    let ncol = lines[0].split(',').count();
    assert_eq!(ncol, 14);
    assert!(lines.iter().all(|l| l.split(',').count() == ncol), "{csv}");
    assert!(
        lines[1].starts_with("basic-0.02,Gaussian,Gaussian,0.02,5714.36,1000,0.0100,0.1000,"),
        "{csv}"
    );
    // No Roman or non-H158 variant: no Table 5.
    assert!(!tables::has_table5(&d));
    assert!(tables::table5_markdown(&d, None).is_none());
}

fn test_q(b: shearfarm::sim::Band) -> f64 {
    // TEST DOUBLE, not the sampling factor: a distinct number per band so the column can be
    // traced. The real values come from shearfarm::roman::sampling_factor (lead wires it).
    match b {
        shearfarm::sim::Band::J129 => 1.25,
        _ => 9.0,
    }
}

#[test]
fn table5_appears_for_roman_and_other_bands_and_q_comes_from_the_hook() {
    let (mut rec, _) = record(
        &[
            ("basic-0.02", "basic-0.02"),
            ("j-band", "basic-0.02"),
            ("roman", "basic-0.02"),
        ],
        1,
        4,
    );
    rec.variants[1].sim.band = shearfarm::sim::Band::J129;
    rec.variants[2].sim.psf = shearfarm::sim::PsfModel::Roman {
        band: None,
        sca: 1,
        sca_pos: None,
        rotation_deg: 0.0,
    };
    let d = data_with(
        &rec,
        vec![
            report_line("basic-0.02", 0.02, 1e-4, 1e-4, true),
            report_line("j-band", 0.02, 2e-4, 1e-4, true),
            report_line("roman", 0.02, 3e-4, 5.3e-4, true),
        ],
    );
    let t3 = tables::table3_markdown(&d);
    assert!(
        t3.contains("| roman | Gaussian | Roman H158 | 0.02 |"),
        "{t3}"
    );
    assert!(tables::has_table5(&d));
    let unwired = tables::table5_markdown(&d, None).unwrap();
    assert!(
        unwired.contains("| j-band (J129) | n/a | 1000 | 0.02 ± 0.10 |"),
        "{unwired}"
    );
    assert!(unwired.contains("| roman (H158) | n/a |"), "{unwired}");
    assert!(!unwired.contains("basic-0.02"), "{unwired}");
    assert!(unwired.contains("not wired"));
    let wired = tables::table5_markdown(&d, Some(test_q)).unwrap();
    assert!(wired.contains("| j-band (J129) | 1.25 |"), "{wired}");
    assert!(wired.contains("| roman (H158) | 9.00 |"), "{wired}");
    assert!(!wired.contains("not wired"));
    let tex = tables::table5_latex(&d, Some(test_q)).unwrap();
    assert!(
        tex.contains("j-band (J129) & 1.25 & $0.02\\pm0.10$"),
        "{tex}"
    );
    let csv = tables::table5_csv(&d, None).unwrap();
    assert!(csv.contains("\nroman,H158,,1000,"), "{csv}");
    // Wired: the paper's Q for J129 (0.88) and H158 (1.08) in the default options' table.
    let q = SAMPLING_FACTOR.expect("wired");
    let real = tables::table5_markdown(&d, Some(q)).unwrap();
    assert!(real.contains("| j-band (J129) | 0.88 |"), "{real}");
    assert!(real.contains("| roman (H158) | 1.08 |"), "{real}");
}

// ---------------------------------------------------------------- figures and errors

/// A synthetic output directory: campaign.json + summary.json of two variants, and row files
/// of `objects` objects per region in 4 realisations with noisy shapes.
fn synthetic_out(dir: &Path, objects: u32) -> CampaignRecord {
    synthetic_out_of(
        dir,
        objects,
        &[
            ("basic-0.02", 0.02, 1e-4, 1.06e-4),
            ("basic-0.05", 0.05, 2.3e-3, 1.08e-4),
        ],
    )
}

/// An output directory of 2 regions with synthetic rows of the given variants (name = preset,
/// shear, m1, c2 of the summary line).
fn synthetic_out_of(
    dir: &Path,
    objects: u32,
    variants: &[(&str, f64, f64, f64)],
) -> CampaignRecord {
    let names: Vec<(&str, &str)> = variants.iter().map(|v| (v.0, v.0)).collect();
    let (rec, rc) = record(&names, 2, objects);
    let s = Summary {
        campaign: "t".into(),
        seed: 1,
        bootstrap_replicates: 200,
        bootstrap_seed: 1,
        is_final: true,
        paired: Vec::new(),
        variants: variants
            .iter()
            .map(|&(n, g, m1, c2)| report_line(n, g, m1, c2, true))
            .collect(),
    };
    write_outputs(dir, &s, &rc).unwrap();
    let mut rng = SfRng::for_key(5, Purpose::Other, &[]);
    for &region in &rec.regions {
        for k in 0..4u8 {
            let mut w = RowFileWriter::create(
                &dir.join("rows"),
                JobKey {
                    region,
                    realisation: k,
                },
                1,
                1,
                1,
            )
            .unwrap();
            for (v, spec) in rec.variants.iter().enumerate() {
                let gamma = shearfarm::job::realisation_shear(k, spec.sim.shear);
                for i in 0..objects {
                    let s2n = 10.0 + 90.0 * rng.uniform();
                    let e = [0.2 * rng.normal(), 0.2 * rng.normal()];
                    let mut r = row(
                        k,
                        i,
                        v as u16,
                        [0.8 * gamma.0 + e[0], 0.8 * gamma.1 + e[1]],
                        [0.8, 0.8],
                        [s2n; 5],
                        0.3 + rng.uniform(),
                        0.2 + 0.4 * rng.uniform(),
                        20.0 + 3.5 * rng.uniform(),
                    );
                    r.region = region;
                    w.push(&r).unwrap();
                }
            }
            w.finish().unwrap();
        }
    }
    rec
}

fn decode_png(p: &Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn every_figure_and_table_is_written_and_readable() {
    let d = tempfile::tempdir().unwrap();
    synthetic_out(d.path(), 150);
    let dest = d.path().join("report");
    let out = report_dir(d.path(), &dest, &ReportOptions::default()).unwrap();
    for stem in [
        "fig1_m_vs_shear",
        "fig6_bias_per_variant",
        "fig7_residuals",
        "fig7_response",
        "fig5_histograms",
    ] {
        let png = dest.join(format!("{stem}.png"));
        let (w, h, px) = decode_png(&png);
        assert!(w > 0 && h > 0, "{stem}");
        // Not blank: a good share of the pixels is not white.
        let dark = px.chunks(3).filter(|c| c.iter().any(|&v| v < 200)).count();
        assert!(dark > 1000, "{stem}: only {dark} non-white pixels");
        assert!(out.written.contains(&png));
    }
    let svg = |stem: &str| std::fs::read_to_string(dest.join(format!("{stem}.svg"))).unwrap();
    for (stem, labels) in [
        (
            "fig1_m_vs_shear",
            &[
                "applied shear g",
                "m × 10²",
                "requirement |m| &lt; 10⁻³",
                "basic-0.05",
            ][..],
        ),
        (
            "fig6_bias_per_variant",
            &["m × 10²", "c × 10⁴", "basic-0.02", "basic-0.05"][..],
        ),
        (
            "fig7_residuals",
            &[
                "S/N (noshear) (log scale)",
                "⟨Δe1⟩",
                "⟨Δe2⟩",
                "measured T_gal [arcsec²]",
            ][..],
        ),
        (
            "fig7_response",
            &[
                "S/N (noshear) (log scale)",
                "R11",
                "R22",
                "shear response per bin",
            ][..],
        ),
        (
            "fig5_histograms",
            &["true magnitude (AB)", "objects per bin", "S/N (noshear)"][..],
        ),
    ] {
        let text = svg(stem);
        for l in labels {
            assert!(
                text.contains(&format!(">{l}<")) || text.contains(l),
                "{stem}.svg lacks {l:?}"
            );
        }
        assert!(text.contains("<text"), "{stem}");
    }
    for t in ["table3.md", "table3.tex", "table3.csv", "report.md"] {
        assert!(dest.join(t).exists(), "{t}");
    }
    assert!(!dest.join("table5.md").exists());
    let md = std::fs::read_to_string(dest.join("report.md")).unwrap();
    assert!(
        md.contains("![fig7_residuals.png](fig7_residuals.png)"),
        "{md}"
    );
}

#[test]
fn tick_labels_and_power_scales() {
    use super::plots::{fmt_sig, power_scale, superscript};
    assert_eq!(fmt_sig(0.0), "0");
    assert_eq!(fmt_sig(117.41), "117");
    assert_eq!(fmt_sig(0.0123456), "0.0123");
    assert_eq!(fmt_sig(-2.5), "-2.5");
    assert_eq!(fmt_sig(1.5e-5), "1.5e-5");
    assert_eq!(fmt_sig(-1.4e-17), "0");
    assert_eq!(superscript(-4), "⁻⁴");
    assert_eq!(superscript(12), "¹²");
    let (k, s) = power_scale(3.2e-4);
    assert_eq!((k, s.as_str()), (1e4, " × 10⁴"));
    assert_eq!(power_scale(5.0), (1.0, String::new()));
}

/// A realistic-HLIS campaign's report sets its sample beside the paper's numbers: the size
/// panel and the paper's reference lines in fig5, and sample.md (also in report.md) with each
/// variant's mean magnitude, median S/N and mean true T computed from the rows.
#[test]
fn an_hlis_report_sets_the_sample_beside_the_papers_numbers() {
    let d = tempfile::tempdir().unwrap();
    synthetic_out_of(d.path(), 120, &[("roman-hlis", 0.02, 1e-3, 1e-4)]);
    let dest = d.path().join("report");
    let out = report_dir(d.path(), &dest, &ReportOptions::default()).unwrap();
    let svg = std::fs::read_to_string(dest.join("fig5_histograms.svg")).unwrap();
    for l in [
        "true half-light radius [arcsec]",
        "paper: mean H158 23.1",
        "paper: median H158 coadd 39",
        "paper: median multi-band 50",
        "paper: mean input T 0.15",
    ] {
        assert!(svg.contains(l), "fig5 lacks {l:?}");
    }
    let md = std::fs::read_to_string(dest.join("sample.md")).unwrap();
    assert_eq!(out.sample.as_deref(), Some(md.as_str()));
    // The rows: 2 regions x 4 realisations x 120 objects, magnitudes uniform in [20, 23.5],
    // true hlr uniform in [0.2, 0.6]: the table's numbers are those of these rows.
    assert!(md.contains("| usable rows | – | 960 |"), "{md}");
    let value = |what: &str| -> f64 {
        let line = md
            .lines()
            .find(|l| l.starts_with(&format!("| {what} |")))
            .unwrap();
        line.rsplit('|').nth(1).unwrap().trim().parse().unwrap()
    };
    let mean_mag = value("mean magnitude (H158)");
    assert!((mean_mag - 21.75).abs() < 0.15, "{mean_mag}");
    let hlr = value("median half-light radius [arcsec]");
    assert!((hlr - 0.4).abs() < 0.03, "{hlr}");
    let t = value("mean true T [arcsec²]");
    // <hlr²>/ln 2 for hlr uniform in [0.2, 0.6]: (0.6³ - 0.2³) / (3 · 0.4) / ln 2 = 0.250.
    assert!((t - 0.250).abs() < 0.01, "{t}");
    let report = std::fs::read_to_string(dest.join("report.md")).unwrap();
    assert!(
        report.contains("## The sample against the paper's"),
        "{report}"
    );
    // A simple-sim campaign has neither.
    let d2 = tempfile::tempdir().unwrap();
    synthetic_out(d2.path(), 60);
    let out2 = report_dir(
        d2.path(),
        &d2.path().join("report"),
        &ReportOptions::default(),
    )
    .unwrap();
    assert!(out2.sample.is_none() && !d2.path().join("report/sample.md").exists());
    let svg2 = std::fs::read_to_string(d2.path().join("report/fig5_histograms.svg")).unwrap();
    assert!(!svg2.contains("paper:"));
}

#[test]
fn every_character_the_figures_draw_has_a_glyph() {
    let mut strings: Vec<String> = vec![
        "multiplicative bias against applied shear".into(),
        "m × 10²  (mean of m1, m2)".into(),
        "requirement |m| < 10⁻³".into(),
        "m = g² (second-order metacal bias)".into(),
        "c × 10⁴".into(),
        "⟨Δe1⟩ ⟨Δe2⟩ 1.0e-3 −".into(),
        "T [arcsec²]: measured (solid), true (dashed)".into(),
        "image (electrons) PSF noshear g=(+0.0123, -0.0456) \"² 17×17 e⁻ σ".into(),
        "⁰¹²³⁴⁵⁶⁷⁸⁹⁻".into(),
    ];
    strings.extend(
        super::bins::RESIDUAL_PROPERTIES
            .iter()
            .map(|p| p.label().to_string()),
    );
    strings.push(Property::Magnitude.label().into());
    strings.push(Property::TrueHlr.label().into());
    strings.push(
        "paper: median H158 coadd 39; here median 41.2 (grey: the paper's sample, Sec. 5.1)".into(),
    );
    for s in &strings {
        for c in s.chars().filter(|c| !c.is_whitespace()) {
            assert_ne!(
                font::glyph_index(font::DEJAVU_SANS, c),
                Some(0),
                "{c:?} in {s:?}"
            );
        }
    }
}

#[test]
fn error_paths_name_the_file_and_the_reason() {
    let d = tempfile::tempdir().unwrap();
    let dest = d.path().join("report");
    // No summary.json.
    let e = report_dir(d.path(), &dest, &ReportOptions::default()).unwrap_err();
    assert!(
        matches!(&e, ReportError::Missing { path, .. } if path.ends_with("summary.json")),
        "{e}"
    );
    assert!(e.to_string().contains("summary.json"));
    // No finished variant.
    let (rec, rc) = record(&[("basic-0.02", "basic-0.02")], 1, 4);
    let mut s = Summary {
        campaign: "t".into(),
        seed: 1,
        bootstrap_replicates: 200,
        bootstrap_seed: 1,
        is_final: true,
        paired: Vec::new(),
        variants: vec![report_line("basic-0.02", 0.02, f64::NAN, f64::NAN, false)],
    };
    write_outputs(d.path(), &s, &rc).unwrap();
    let e = report_dir(d.path(), &dest, &ReportOptions::default()).unwrap_err();
    assert!(matches!(e, ReportError::NoFinishedVariants { .. }), "{e}");
    assert!(
        e.to_string().contains("`basic-0.02`: 0 objects kept"),
        "{e}"
    );
    // Finished, but no row files: tables and summary figures are fine, rows are named missing.
    s.variants[0] = report_line("basic-0.02", 0.02, 1e-4, 1e-4, true);
    write_outputs(d.path(), &s, &rc).unwrap();
    let e = report_dir(d.path(), &dest, &ReportOptions::default()).unwrap_err();
    assert!(
        matches!(&e, ReportError::Missing { path, .. } if path.to_string_lossy().contains("job-*.rows")),
        "{e}"
    );
    let tables_only = ReportOptions {
        formats: Formats::parse("md,csv").unwrap(),
        ..ReportOptions::default()
    };
    report_dir(d.path(), &dest, &tables_only).unwrap();
    // A corrupt campaign.json is named.
    std::fs::write(d.path().join("campaign.json"), "{").unwrap();
    let e = load::load_dir(d.path()).unwrap_err();
    assert!(e.to_string().contains("campaign.json"), "{e}");
    std::fs::remove_file(d.path().join("campaign.json")).unwrap();
    // Names only: still a table, with `?` columns.
    let data = load::load_dir(d.path()).unwrap();
    assert_eq!(data.source, CampaignSource::NamesOnly);
    assert!(tables::table3_markdown(&data).contains("| basic-0.02 | ? | ? | 0.02 | ? |"));
    drop(rec);
    assert!(
        Formats::parse("png,gif")
            .unwrap_err()
            .to_string()
            .contains("gif")
    );
}

#[test]
fn too_few_objects_per_bin_fails_that_figure_clearly_and_keeps_the_rest() {
    let d = tempfile::tempdir().unwrap();
    synthetic_out(d.path(), 3); // 2 regions × 4 realisations × 3 = 24 rows per variant
    let dest = d.path().join("report");
    let e = report_dir(d.path(), &dest, &ReportOptions::default()).unwrap_err();
    assert!(
        matches!(&e, ReportError::NothingToPlot { plot, .. } if plot == "fig7_residuals"),
        "{e}"
    );
    assert!(e.to_string().contains("at least 50 usable rows"), "{e}");
    // The other outputs were written.
    for f in [
        "table3.md",
        "fig1_m_vs_shear.png",
        "fig6_bias_per_variant.svg",
        "fig5_histograms.png",
        "report.md",
    ] {
        assert!(dest.join(f).exists(), "{f}");
    }
    let md = std::fs::read_to_string(dest.join("report.md")).unwrap();
    assert!(md.contains("skipped bin"), "{md}");
}

#[test]
fn campaign_toml_fallback_and_lenient_expansion() {
    let d = tempfile::tempdir().unwrap();
    let (_, rc) = record(&[("basic-0.1", "basic-0.1")], 1, 4);
    let s = Summary {
        campaign: "t".into(),
        variants: vec![report_line("basic-0.1", 0.1, 1e-2, 1e-4, true)],
        ..Default::default()
    };
    crate::outputs::write_summary(d.path(), &s).unwrap();
    std::fs::write(d.path().join("campaign.toml"), "name = \"t\"\n[regions]\ncount = 1\n[[variants]]\nname = \"basic-0.1\"\npreset = \"basic-0.1\"\n").unwrap();
    let data = load::load_dir(d.path()).unwrap();
    assert!(matches!(data.source, CampaignSource::Toml(_)));
    assert_eq!(
        data.variants[0].spec.as_ref().unwrap().sim,
        rc.variants[0].sim
    );
    // A spec the build cannot validate (the Roman PSF until it is merged) is still described.
    let t = "name = \"r\"\n[regions]\ncount = 1\n[[variants]]\nname = \"roman\"\n[variants.sim]\nshear = 0.02\n[variants.sim.psf]\nkind = \"roman\"\nsca = 3\nband = \"J129\"\n";
    let r = load::record_from_toml(t).unwrap();
    assert_eq!(tables::psf_label(&r.variants[0].sim), "Roman J129");
}

#[test]
fn inspect_rerenders_the_stored_row_and_draws_seven_panels() {
    let d = tempfile::tempdir().unwrap();
    let (rec, rc) = record(&[("basic-0.02", "basic-0.02")], 1, 2);
    let s = Summary {
        campaign: "t".into(),
        variants: vec![report_line("basic-0.02", 0.02, 1e-4, 1e-4, true)],
        ..Default::default()
    };
    write_outputs(d.path(), &s, &rc).unwrap();
    let region = rec.regions[0];
    let spec = rc.job_spec(JobKey {
        region,
        realisation: 1,
    });
    let mut w = RowFileWriter::create(
        &d.path().join("rows"),
        JobKey {
            region,
            realisation: 1,
        },
        1,
        1,
        1,
    )
    .unwrap();
    for i in 0..2 {
        w.push(&shearfarm::job::measure_object(&spec, 0, i))
            .unwrap();
    }
    w.finish().unwrap();
    let what = inspect::ObjectRef {
        region,
        object: 1,
        variant: None,
        realisation: 1,
    };
    let i = inspect::inspect_object(&rec, &what, Some(&d.path().join("rows"))).unwrap();
    assert_eq!(i.stored, Some(i.row), "recomputed row equals the worker's");
    assert_eq!(i.mcal[0].shape(), i.stamp.shape());
    assert_eq!(i.row.stamp as usize, i.stamp.nrow());
    let text = inspect::format_inspection(&i);
    assert!(text.contains("matches the stored row"), "{text}");
    assert!(text.contains("noshear") && text.contains("2m"));
    let files = inspect::write_inspection(
        &i,
        &d.path().join("report"),
        Formats {
            png: true,
            svg: true,
            ..Default::default()
        },
    )
    .unwrap();
    let (w, h, _) = decode_png(&files[0]);
    assert_eq!((w, h), (1760, 795));
    let svg = std::fs::read_to_string(&files[1]).unwrap();
    for t in ["image (electrons)", "PSF", "noshear", "1p", "2m"] {
        assert!(svg.contains(t), "{t}");
    }
    // Errors name the argument.
    let bad = inspect::ObjectRef {
        region: region + 1,
        ..what.clone()
    };
    let e = inspect::inspect_object(&rec, &bad, None).unwrap_err();
    assert!(e.to_string().contains("--region"), "{e}");
    let bad = inspect::ObjectRef {
        object: 2,
        ..what.clone()
    };
    assert!(
        inspect::inspect_object(&rec, &bad, None)
            .unwrap_err()
            .to_string()
            .contains("--object 2")
    );
    let bad = inspect::ObjectRef {
        variant: Some("nope".into()),
        ..what
    };
    assert!(
        inspect::inspect_object(&rec, &bad, None)
            .unwrap_err()
            .to_string()
            .contains("basic-0.02")
    );
}

/// A noiseless variant's sky column says so (its sky level only sets the weight).
#[test]
fn noiseless_variant_has_no_background_level() {
    let (mut rec, _) = record(&[("quiet", "basic-0.02"), ("noisy", "basic-0.02")], 1, 4);
    rec.variants[0].sim.noise = false;
    let d = data_with(
        &rec,
        vec![
            report_line("quiet", 0.02, 1e-4, 1e-4, true),
            report_line("noisy", 0.02, 1e-4, 1e-4, true),
        ],
    );
    let t3 = tables::table3_markdown(&d);
    assert!(
        t3.contains("| quiet | Gaussian | Gaussian | 0.02 | none (noiseless) |"),
        "{t3}"
    );
    assert!(
        t3.contains("| noisy | Gaussian | Gaussian | 0.02 | 5714.36 e⁻/arcsec² |"),
        "{t3}"
    );
}

/// Fig. 1's y range holds every error bar with a margin above the band the legend takes at the
/// bottom (issue 20: bars looked clipped at the axis, their lower half under the legend), for
/// bars much larger than the points' spread and for a non-finite error.
#[test]
fn fig1_y_range_holds_every_error_bar() {
    use super::plots::{MShearFigure, MShearPoint};
    let p = |shear: f64, m: f64, err: f64| MShearPoint {
        name: format!("v{shear}"),
        shear,
        m,
        err,
    };
    let fig = MShearFigure {
        points: vec![
            p(0.02, -9.4e-2, 1.7e-1),
            p(0.05, -1.1e-3, 9.8e-3),
            p(0.1, 1.2e-2, f64::NAN),
        ],
    };
    let (lo, hi) = fig.y_range();
    let legend_top = lo + fig.legend_fraction() * (hi - lo);
    for q in &fig.points {
        let e = if q.err.is_finite() { q.err } else { 0.0 };
        let (a, b) = (1e2 * (q.m - e), 1e2 * (q.m + e));
        let margin = 0.03 * (hi - lo);
        assert!(
            a - margin > legend_top && b + margin < hi,
            "bar {a}..{b} not inside {legend_top}..{hi}"
        );
    }
    assert!(
        hi >= 1e2 * 0.1 * 0.1,
        "the m = g² curve at the largest shear"
    );
}

/// The paper's eight measurements of a roman-hlis campaign: Table 5 gives each its band's Q
/// (over 0.8 for a coadd, N/A for multi-band) without repeating the band, and Table 6 the CPU
/// hours from a costs file and the catalog sizes.
#[test]
fn hlis_variants_get_table5_q_and_a_table6() {
    use shearfarm::sim::Band;
    let (mut rec, _) = record(
        &[
            ("single-band coadd (H158)", "roman-hlis"),
            ("multi-band multi-epoch", "roman-hlis"),
            ("j only", "roman-hlis"),
        ],
        2,
        16,
    );
    rec.variants[0].measure.input.bands = vec![Band::H158];
    rec.variants[0].measure.input.coadd = Some(shearfarm::coadd::CoaddSpec::default());
    rec.variants[2].measure.input.bands = vec![Band::J129];
    let d = data_with(
        &rec,
        vec![
            report_line("single-band coadd (H158)", 0.02, 1e-4, 1e-4, true),
            report_line("multi-band multi-epoch", 0.02, 2e-4, 1e-4, true),
            report_line("j only", 0.02, 3e-4, 1e-4, true),
        ],
    );
    let t5 = tables::table5_markdown(&d, crate::report::SAMPLING_FACTOR).unwrap();
    let q_h = shearfarm::roman::sampling_factor(Band::H158) / 0.8;
    assert!(
        t5.contains(&format!("| single-band coadd (H158) | {q_h:.2} | 1000 |")),
        "{t5}"
    );
    assert!(
        (q_h - 1.35).abs() < 0.006,
        "the paper's coadd Q of H158: {q_h}"
    );
    assert!(
        t5.contains("| multi-band multi-epoch | N/A | 1000 |"),
        "{t5}"
    );
    let q_j = shearfarm::roman::sampling_factor(Band::J129);
    assert!(
        t5.contains(&format!("| j only (J129) | {q_j:.2} |")),
        "{t5}"
    );
    let csv = tables::table5_csv(&d, crate::report::SAMPLING_FACTOR).unwrap();
    assert!(
        csv.contains("multi-band multi-epoch,J129+H158+F184,,1000"),
        "{csv}"
    );

    let costs: crate::report::table6::Costs = serde_json::from_str(
        r#"{"source": "test double", "objects": 3, "variants": [
            {"variant": "multi-band multi-epoch", "cpu_s_per_object": 3.6}]}"#,
    )
    .unwrap();
    let t6 = crate::report::table6::table6_markdown(&d, Some(&costs)).unwrap();
    // 3.6 s × 1900 objects = 1.90 CPU h; the paper's 4.8 is 2.5 × that.
    assert!(
        t6.contains("| multi-band multi-epoch | multi-band multi-epoch | 1.90 | 4.8 | 2.5 |"),
        "{t6}"
    );
    assert!(
        t6.contains("| single-band coadd (H158) | single-band coadd | – | 2.9 | – |"),
        "{t6}"
    );
    assert!(t6.contains("| j only | single-band multi-epoch |"), "{t6}");
    // 2 regions × 16 objects × 4 realisations rows of the FITS row width.
    let bytes = 128.0 * shearfarm::catalog::row_bytes() as f64;
    assert!(t6.contains(&format!("{:.0} kB", bytes / 1e3)), "{t6}");
    let bare = crate::report::table6::table6_markdown(&d, None).unwrap();
    assert!(bare.contains("--costs"), "{bare}");
    assert!(crate::report::table6::table6_csv(&d, Some(&costs)).is_some());
}

#[test]
fn long_variant_names_wrap_under_their_category() {
    use crate::report::plots::wrap_label;
    assert_eq!(
        wrap_label("single-band multi-epoch (J129)", 16, 3),
        ["single-band", "multi-epoch", "(J129)"]
    );
    assert_eq!(wrap_label("basic-0.02", 16, 3), ["basic-0.02"]);
    assert_eq!(wrap_label("a b c d e f", 1, 3), ["a", "b", "c d e f"]);
}

#[test]
fn table3_names_a_size_distribution_in_the_galaxy_column() {
    let basic = shearfarm::sim::preset("basic-0.02").unwrap();
    let real = shearfarm::sim::preset("realsize-0.02").unwrap();
    assert_eq!(super::tables::galaxy_label(&basic), "Gaussian");
    assert_eq!(super::tables::psf_label(&basic), "Gaussian");
    assert_eq!(
        super::tables::psf_label(&real),
        "Gaussian, image 3× oversampled"
    );
    assert_eq!(
        super::tables::galaxy_label(&real),
        "Gaussian, hlr ~ lognormal(0.28″, 0.35)"
    );
}
