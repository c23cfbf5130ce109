//! Summary statistics of a population and the paper's numbers beside them.

use super::{GalaxyTruth, HLIS_BANDS};
use serde::{Deserialize, Serialize};

/// The paper's sample numbers (Sec. 5.1 and its Fig. 6 caption; counts from Sec. 5.1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperNumbers {
    /// Mean input magnitude J129, H158, F184.
    pub mean_mag: [f64; 3],
    /// Median single-band coadd S/N J129, H158, F184 (measured by ngmix).
    pub median_snr: [f64; 3],
    /// Median multi-band coadd S/N.
    pub median_snr_multi: f64,
    /// Mean input T (arcsec²): the Gaussian with the H158 catalog half-light radius.
    pub mean_t: f64,
    /// Galaxies per region: 907,170 in the photometry catalog over 480 regions.
    pub per_region: f64,
    /// The pre-selection threshold.
    pub snr_min: f64,
}

/// The paper's numbers.
pub const PAPER: PaperNumbers = PaperNumbers {
    mean_mag: [23.3, 23.1, 23.0],
    median_snr: [29.0, 39.0, 27.0],
    median_snr_multi: 50.0,
    mean_t: 0.15,
    per_region: 907_170.0 / 480.0,
    snr_min: 18.0,
};

/// A histogram with equal bins on `[lo, hi)`; values outside are counted in `below`/`above`,
/// NaN values are not counted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Histogram {
    /// Lower edge.
    pub lo: f64,
    /// Upper edge.
    pub hi: f64,
    /// Counts per bin.
    pub counts: Vec<u64>,
    /// Values below `lo`.
    pub below: u64,
    /// Values at or above `hi`.
    pub above: u64,
}

impl Histogram {
    /// Histogram of `values` in `nbins` bins on `[lo, hi)`.
    pub fn new(values: impl IntoIterator<Item = f64>, lo: f64, hi: f64, nbins: usize) -> Self {
        let nbins = nbins.max(1);
        let mut h = Self {
            lo,
            hi,
            counts: vec![0; nbins],
            below: 0,
            above: 0,
        };
        let w = (hi - lo) / nbins as f64;
        for v in values {
            if v.is_nan() {
                continue;
            }
            if v < lo {
                h.below += 1;
            } else if v >= hi {
                h.above += 1;
            } else {
                let i = (((v - lo) / w) as usize).min(nbins - 1);
                h.counts[i] += 1;
            }
        }
        h
    }

    /// Lower edge of bin `i`.
    pub fn edge(&self, i: usize) -> f64 {
        self.lo + (self.hi - self.lo) * i as f64 / self.counts.len() as f64
    }
}

/// Summary statistics of a population (NaN when empty).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PopulationStats {
    /// Number of galaxies.
    pub n: usize,
    /// Mean AB magnitude per band ([`HLIS_BANDS`] order).
    pub mean_mag: [f64; 3],
    /// Median S/N estimate per band.
    pub median_snr: [f64; 3],
    /// Median multi-band S/N estimate.
    pub median_snr_multi: f64,
    /// Smallest multi-band S/N estimate.
    pub min_snr_multi: f64,
    /// Mean of the paper's input T ([`GalaxyTruth::t_hlr`]), arcsec².
    pub mean_t_hlr: f64,
    /// Mean composite `<x²+y²>` ([`GalaxyTruth::t_input`]), arcsec².
    pub mean_t_input: f64,
    /// Median catalog half-light radius, arcsec.
    pub median_hlr: f64,
    /// Mean bulge fraction.
    pub mean_bulge_frac: f64,
    /// Mean knot fraction.
    pub mean_knot_frac: f64,
    /// RMS of one component of the intrinsic g.
    pub g_rms: f64,
    /// H158 magnitudes, 16–27 in 0.5 mag bins.
    pub hist_mag_h158: Histogram,
    /// Multi-band S/N estimate, 0–200 in bins of 10.
    pub hist_snr_multi: Histogram,
    /// H158 S/N estimate, 0–200 in bins of 10.
    pub hist_snr_h158: Histogram,
    /// Catalog hlr, 0–1.5″ in bins of 0.05″.
    pub hist_hlr: Histogram,
    /// The paper's input T, 0–1 arcsec² in bins of 0.05.
    pub hist_t_hlr: Histogram,
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| !x.is_nan());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Summary statistics for the report and tests: means, medians, histograms.
pub fn population_stats(gals: &[GalaxyTruth]) -> PopulationStats {
    let col = |f: &dyn Fn(&GalaxyTruth) -> f64| gals.iter().map(f).collect::<Vec<f64>>();
    let mut mean_mag = [f64::NAN; 3];
    let mut median_snr = [f64::NAN; 3];
    for i in 0..3 {
        mean_mag[i] = mean(gals.iter().map(|g| g.mag[i]));
        median_snr[i] = median(col(&|g| g.snr[i]));
    }
    let g_rms = mean(
        gals.iter()
            .map(|g| 0.5 * (g.g[0] * g.g[0] + g.g[1] * g.g[1])),
    )
    .sqrt();
    PopulationStats {
        n: gals.len(),
        mean_mag,
        median_snr,
        median_snr_multi: median(col(&|g| g.snr_multi)),
        min_snr_multi: gals.iter().map(|g| g.snr_multi).fold(f64::NAN, f64::min),
        mean_t_hlr: mean(gals.iter().map(GalaxyTruth::t_hlr)),
        mean_t_input: mean(gals.iter().map(|g| g.t_input)),
        median_hlr: median(col(&GalaxyTruth::size_hlr)),
        mean_bulge_frac: mean(gals.iter().map(|g| g.bulge_frac)),
        mean_knot_frac: mean(gals.iter().map(|g| g.knot_frac)),
        g_rms,
        hist_mag_h158: Histogram::new(gals.iter().map(|g| g.mag[1]), 16.0, 27.0, 22),
        hist_snr_multi: Histogram::new(gals.iter().map(|g| g.snr_multi), 0.0, 200.0, 20),
        hist_snr_h158: Histogram::new(gals.iter().map(|g| g.snr[1]), 0.0, 200.0, 20),
        hist_hlr: Histogram::new(gals.iter().map(GalaxyTruth::size_hlr), 0.0, 1.5, 30),
        hist_t_hlr: Histogram::new(gals.iter().map(GalaxyTruth::t_hlr), 0.0, 1.0, 20),
    }
}

impl PopulationStats {
    /// A Markdown table of these statistics beside [`PAPER`]; `regions` is the number of
    /// regions the statistics cover (for the per-region count).
    pub fn comparison_table(&self, regions: usize) -> String {
        let mut s = String::from("| quantity | model | paper |\n|---|---|---|\n");
        let per = self.n as f64 / regions.max(1) as f64;
        s.push_str(&format!(
            "| galaxies per region | {per:.0} | {:.0} |\n",
            PAPER.per_region
        ));
        for (i, b) in HLIS_BANDS.iter().enumerate() {
            s.push_str(&format!(
                "| mean mag {b:?} | {:.2} | {:.1} |\n",
                self.mean_mag[i], PAPER.mean_mag[i]
            ));
        }
        for (i, b) in HLIS_BANDS.iter().enumerate() {
            s.push_str(&format!(
                "| median S/N {b:?} | {:.1} | {:.0} |\n",
                self.median_snr[i], PAPER.median_snr[i]
            ));
        }
        s.push_str(&format!(
            "| median S/N multi-band | {:.1} | {:.0} |\n",
            self.median_snr_multi, PAPER.median_snr_multi
        ));
        s.push_str(&format!(
            "| min S/N multi-band | {:.1} | > {:.0} (pre-selection) |\n",
            self.min_snr_multi, PAPER.snr_min
        ));
        s.push_str(&format!(
            "| mean input T (Gaussian of the hlr), arcsec² | {:.3} | {:.2} |\n",
            self.mean_t_hlr, PAPER.mean_t
        ));
        s.push_str(&format!(
            "| mean composite <x²+y²>, arcsec² | {:.3} | — |\n",
            self.mean_t_input
        ));
        s.push_str(&format!(
            "| median hlr, arcsec | {:.3} | — |\n",
            self.median_hlr
        ));
        s
    }

    /// Text histograms (bin lower edge, count) of the H158 magnitude, multi-band S/N, hlr and
    /// input T, for the report.
    pub fn histogram_text(&self) -> String {
        let mut s = String::new();
        for (name, h) in [
            ("H158 mag", &self.hist_mag_h158),
            ("S/N multi", &self.hist_snr_multi),
            ("S/N H158", &self.hist_snr_h158),
            ("hlr arcsec", &self.hist_hlr),
            ("T arcsec^2", &self.hist_t_hlr),
        ] {
            s.push_str(&format!("{name}: below {} above {}\n", h.below, h.above));
            let peak = h.counts.iter().copied().max().unwrap_or(0).max(1);
            for (i, c) in h.counts.iter().enumerate() {
                let bar = "#".repeat((40 * c / peak) as usize);
                s.push_str(&format!("  {:>7.3} {:>6} {bar}\n", h.edge(i), c));
            }
        }
        s
    }
}
