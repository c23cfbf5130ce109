//! Binned statistics of the rows: the mean shear residual per bin of a galaxy property (paper
//! Fig. 7) and the histograms (Fig. 5).
//!
//! # The binned residual
//! For the rows in a bin of property `x` (S/N, true size, measured T), component i:
//!
//! * shear response `R_ii = Σ (g_i[ip] − g_i[im]) / (2·step·n)` over the bin's rows;
//! * selection response (measured properties only; the paper's Fig. 7 uses both):
//!   `R_S,ii = (⟨g_i[noshear]⟩_{S(ip)} − ⟨g_i[noshear]⟩_{S(im)}) / (2·step)`, where `S(ip)` are
//!   the rows whose `x` measured on the `ip` image falls in the bin. For a true property the
//!   three selections are the same rows and `R_S` is exactly 0;
//! * residual `⟨Δe_i⟩ = ⟨g_i[noshear]⟩ / (R_ii + R_S,ii) − ⟨γ_i⟩`, with `γ` the applied shear of
//!   each row's realisation.
//!
//! A row counts when it is unflagged (`ShapeRow::flags() == 0`) with finite shapes. Errors:
//! delete-a-group jackknife over `K` groups of objects (an object, its ring twin and its four
//! realisations stay in one group), `σ² = (K'−1)/K' Σ_k (θ_k − θ̄)²` over the `K'` non-empty
//! groups. Everything is kept as sums per (bin, group), so memory does not grow with the rows.
//! Bins are equal-count bins of the variant's noshear values (quantiles of a seeded reservoir
//! sample of up to [`RESERVOIR`] values); the first and last bins are open.

use super::{ReportError, Result};
use shearfarm::SfRng;
use shearfarm::rng::Purpose;
use shearfarm::row::{MetacalType, ShapeRow};
use std::path::PathBuf;

/// Values kept per (variant, property) to place bin edges and histogram ranges.
pub const RESERVOIR: usize = 20_000;

/// A galaxy property a row is binned or histogrammed by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Property {
    /// ngmix's S/N of the measurement.
    Snr,
    /// True size: T = hlr² / ln 2 of a Gaussian with the true half-light radius, arcsec².
    TrueT,
    /// Measured pre-PSF size T (Gaussian fit), arcsec².
    MeasuredT,
    /// True AB magnitude.
    Magnitude,
    /// True half-light radius, arcsec.
    TrueHlr,
}

/// The properties of the residual figure, in panel order.
pub const RESIDUAL_PROPERTIES: [Property; 3] =
    [Property::Snr, Property::TrueT, Property::MeasuredT];

impl Property {
    /// Axis label.
    pub fn label(self) -> &'static str {
        match self {
            Property::Snr => "S/N (noshear)",
            Property::TrueT => "true size T_gal,input [arcsec²]",
            Property::MeasuredT => "measured T_gal [arcsec²]",
            Property::Magnitude => "true magnitude (AB)",
            Property::TrueHlr => "true half-light radius [arcsec]",
        }
    }

    /// Short name used in messages.
    pub fn name(self) -> &'static str {
        match self {
            Property::Snr => "S/N",
            Property::TrueT => "true T",
            Property::MeasuredT => "measured T",
            Property::Magnitude => "magnitude",
            Property::TrueHlr => "half-light radius",
        }
    }

    /// Whether the value is measured (differs between metacal types).
    pub fn is_measured(self) -> bool {
        matches!(self, Property::Snr | Property::MeasuredT)
    }

    /// The value of a row as measured on metacal type `t` (truth values ignore `t`).
    pub fn value(self, row: &ShapeRow, t: MetacalType) -> f64 {
        match self {
            Property::Snr => row.get(t).s2n,
            Property::MeasuredT => row.get(t).t,
            Property::TrueT => true_t(row.truth.hlr),
            Property::Magnitude => row.truth.mag,
            Property::TrueHlr => row.truth.hlr,
        }
    }
}

/// T = 2σ² (arcsec²) of a Gaussian of half-light radius `hlr` (arcsec): `hlr² / ln 2`.
pub fn true_t(hlr: f64) -> f64 {
    hlr * hlr / std::f64::consts::LN_2
}

/// Whether a row enters the binned statistics: unflagged, with finite shapes in all five types.
pub fn usable(row: &ShapeRow) -> bool {
    row.flags() == 0
        && row
            .mcal
            .iter()
            .all(|m| m.g[0].is_finite() && m.g[1].is_finite())
}

/// Bins given by their interior edges: bin 0 is `(−∞, e₀)`, bin k is `[e_{k−1}, e_k)`, the last
/// is `[e_last, ∞)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Binning {
    interior: Vec<f64>,
}

impl Binning {
    /// From increasing interior edges (duplicates removed).
    pub fn from_edges(mut interior: Vec<f64>) -> Binning {
        interior.retain(|x| x.is_finite());
        interior.sort_by(f64::total_cmp);
        interior.dedup();
        Binning { interior }
    }

    /// Equal-count bins from a sample: the `k/n` quantiles as edges (fewer bins when values
    /// repeat; one bin when they are all equal).
    pub fn quantiles(sample: &[f64], n: usize) -> Binning {
        let mut s: Vec<f64> = sample.iter().copied().filter(|x| x.is_finite()).collect();
        s.sort_by(f64::total_cmp);
        let mut edges = Vec::new();
        if !s.is_empty() {
            for k in 1..n.max(1) {
                let e = quantile_sorted(&s, k as f64 / n as f64);
                // An edge equal to the minimum would leave the first bin empty.
                if e > s[0] {
                    edges.push(e);
                }
            }
        }
        Binning::from_edges(edges)
    }

    /// Number of bins.
    pub fn n_bins(&self) -> usize {
        self.interior.len() + 1
    }

    /// The bin of `x` (None when not finite).
    pub fn index(&self, x: f64) -> Option<usize> {
        x.is_finite()
            .then(|| self.interior.partition_point(|&e| e <= x))
    }
}

/// The `q`-quantile (0..=1) of sorted values, linear interpolation.
pub fn quantile_sorted(s: &[f64], q: f64) -> f64 {
    if s.is_empty() {
        return f64::NAN;
    }
    let p = q.clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let i = p.floor() as usize;
    let j = (i + 1).min(s.len() - 1);
    s[i] + (s[j] - s[i]) * (p - i as f64)
}

/// Sums of one (bin, group) cell.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Sums {
    n: f64,
    x: f64,
    g: [f64; 2],
    d: [f64; 2],
    gamma: [f64; 2],
    /// Rows selected by the 1p, 1m, 2p, 2m value of the property.
    sel_n: [f64; 4],
    /// Σ g_i[noshear] over those rows (i = 1 for 1p/1m, 2 for 2p/2m).
    sel_g: [f64; 4],
}

impl Sums {
    fn add(&mut self, o: &Sums) {
        self.n += o.n;
        self.x += o.x;
        for i in 0..2 {
            self.g[i] += o.g[i];
            self.d[i] += o.d[i];
            self.gamma[i] += o.gamma[i];
        }
        for k in 0..4 {
            self.sel_n[k] += o.sel_n[k];
            self.sel_g[k] += o.sel_g[k];
        }
    }

    fn minus(&self, o: &Sums) -> Sums {
        let mut r = *self;
        r.n -= o.n;
        r.x -= o.x;
        for i in 0..2 {
            r.g[i] -= o.g[i];
            r.d[i] -= o.d[i];
            r.gamma[i] -= o.gamma[i];
        }
        for k in 0..4 {
            r.sel_n[k] -= o.sel_n[k];
            r.sel_g[k] -= o.sel_g[k];
        }
        r
    }

    /// (Δ1, Δ2, R11, R22) of these sums (R including the selection response).
    fn estimate(&self, step: f64, selection: bool) -> Option<[f64; 4]> {
        if self.n < 1.0 {
            return None;
        }
        let mut out = [0.0; 4];
        for i in 0..2 {
            let mut r = self.d[i] / (2.0 * step * self.n);
            if selection {
                let (np, nm) = (self.sel_n[2 * i], self.sel_n[2 * i + 1]);
                if np >= 1.0 && nm >= 1.0 {
                    r += (self.sel_g[2 * i] / np - self.sel_g[2 * i + 1] / nm) / (2.0 * step);
                }
            }
            out[i] = self.g[i] / self.n / r - self.gamma[i] / self.n;
            out[2 + i] = r;
        }
        out.iter().all(|v| v.is_finite()).then_some(out)
    }
}

/// The group of an object for the jackknife (ring twins 2k, 2k+1 together; the same in every
/// realisation).
fn group_of(region: u64, object: u32, groups: usize) -> usize {
    let mut z = region
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((object / 2) as u64);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z % groups.max(1) as u64) as usize
}

/// One bin of the residual of a variant against a property.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BinResidual {
    /// Mean property value of the bin's rows.
    pub x: f64,
    /// Rows in the bin.
    pub n: u64,
    /// ⟨Δe1⟩, ⟨Δe2⟩.
    pub delta: [f64; 2],
    /// Jackknife errors of Δ.
    pub err: [f64; 2],
    /// R11, R22 of the bin (shear + selection response).
    pub response: [f64; 2],
    /// Jackknife errors of R11, R22.
    pub response_err: [f64; 2],
}

/// Streaming accumulator of the binned residual of one variant against one property.
#[derive(Clone, Debug)]
pub struct ResidualAccumulator {
    property: Property,
    binning: Binning,
    shear: f64,
    step: f64,
    groups: usize,
    /// `[bin * groups + group]`.
    cells: Vec<Sums>,
}

impl ResidualAccumulator {
    /// An empty accumulator: bins, the variant's applied shear magnitude and metacal step,
    /// jackknife groups.
    pub fn new(
        property: Property,
        binning: Binning,
        shear: f64,
        step: f64,
        groups: usize,
    ) -> ResidualAccumulator {
        let groups = groups.max(2);
        ResidualAccumulator {
            property,
            cells: vec![Sums::default(); binning.n_bins() * groups],
            binning,
            shear,
            step,
            groups,
        }
    }

    /// The property.
    pub fn property(&self) -> Property {
        self.property
    }

    /// Adds a row (ignored unless [`usable`] and of a realisation 0..4).
    pub fn add(&mut self, row: &ShapeRow) {
        if !usable(row) || row.realisation >= shearfarm::job::N_REALISATIONS {
            return;
        }
        let gamma = shearfarm::job::realisation_shear(row.realisation, self.shear);
        let g0 = group_of(row.region, row.object, self.groups);
        let ns = row.get(MetacalType::NoShear);
        let x = self.property.value(row, MetacalType::NoShear);
        if let Some(b) = self.binning.index(x) {
            let c = &mut self.cells[b * self.groups + g0];
            c.n += 1.0;
            c.x += x;
            c.g[0] += ns.g[0];
            c.g[1] += ns.g[1];
            c.d[0] += row.get(MetacalType::P1).g[0] - row.get(MetacalType::M1).g[0];
            c.d[1] += row.get(MetacalType::P2).g[1] - row.get(MetacalType::M2).g[1];
            c.gamma[0] += gamma.0;
            c.gamma[1] += gamma.1;
        }
        if self.property.is_measured() {
            let types = [
                MetacalType::P1,
                MetacalType::M1,
                MetacalType::P2,
                MetacalType::M2,
            ];
            for (k, t) in types.into_iter().enumerate() {
                if let Some(b) = self.binning.index(self.property.value(row, t)) {
                    let c = &mut self.cells[b * self.groups + g0];
                    c.sel_n[k] += 1.0;
                    c.sel_g[k] += ns.g[k / 2];
                }
            }
        }
    }

    /// The bins with at least `min_per_bin` rows, and a message for each bin skipped.
    pub fn result(&self, min_per_bin: u64) -> (Vec<BinResidual>, Vec<String>) {
        let mut out = Vec::new();
        let mut skipped = Vec::new();
        let sel = self.property.is_measured();
        for b in 0..self.binning.n_bins() {
            let cells = &self.cells[b * self.groups..(b + 1) * self.groups];
            let mut tot = Sums::default();
            cells.iter().for_each(|c| tot.add(c));
            let n = tot.n as u64;
            if n < min_per_bin.max(2) {
                skipped.push(format!(
                    "bin {} of {} ({} rows < {})",
                    b + 1,
                    self.property.name(),
                    n,
                    min_per_bin.max(2)
                ));
                continue;
            }
            let Some(est) = tot.estimate(self.step, sel) else {
                skipped.push(format!(
                    "bin {} of {}: no finite response",
                    b + 1,
                    self.property.name()
                ));
                continue;
            };
            // Delete-a-group jackknife.
            let reps: Vec<[f64; 4]> = cells
                .iter()
                .filter(|c| c.n > 0.0)
                .filter_map(|c| tot.minus(c).estimate(self.step, sel))
                .collect();
            let k = reps.len() as f64;
            // Δ1, Δ2, R11, R22
            let mut err = [f64::NAN; 4];
            if reps.len() >= 2 {
                for (i, e) in err.iter_mut().enumerate() {
                    let mean = reps.iter().map(|r| r[i]).sum::<f64>() / k;
                    let ss: f64 = reps.iter().map(|r| (r[i] - mean).powi(2)).sum();
                    *e = ((k - 1.0) / k * ss).sqrt();
                }
            }
            out.push(BinResidual {
                x: tot.x / tot.n,
                n,
                delta: [est[0], est[1]],
                err: [err[0], err[1]],
                response: [est[2], est[3]],
                response_err: [err[2], err[3]],
            });
        }
        (out, skipped)
    }
}

/// A histogram with fixed bins on `[lo, hi)`; values outside are counted apart.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    /// Lower edge.
    pub lo: f64,
    /// Upper edge.
    pub hi: f64,
    /// Counts per bin.
    pub counts: Vec<u64>,
    /// Values below `lo` or at/above `hi` (finite).
    pub outside: u64,
}

impl Histogram {
    /// `n` equal bins on `[lo, hi)` (a degenerate range is widened by ±0.5 or ±5 %).
    pub fn new(lo: f64, hi: f64, n: usize) -> Histogram {
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            let w = (lo.abs() * 0.05).max(0.5);
            (lo - w, lo + w)
        };
        Histogram {
            lo,
            hi,
            counts: vec![0; n.max(1)],
            outside: 0,
        }
    }

    /// Counts a value (non-finite values are ignored).
    pub fn add(&mut self, x: f64) {
        if !x.is_finite() {
            return;
        }
        if x < self.lo || x >= self.hi {
            self.outside += 1;
            return;
        }
        let n = self.counts.len();
        let k = (((x - self.lo) / (self.hi - self.lo)) * n as f64) as usize;
        self.counts[k.min(n - 1)] += 1;
    }

    /// Width of one bin.
    pub fn width(&self) -> f64 {
        (self.hi - self.lo) / self.counts.len() as f64
    }

    /// Total counted inside the range.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
}

/// A seeded reservoir sample (Vitter's algorithm R) of a stream of values.
#[derive(Clone, Debug)]
pub struct Reservoir {
    cap: usize,
    seen: u64,
    /// The kept values.
    pub values: Vec<f64>,
    rng: SfRng,
}

impl Reservoir {
    /// A reservoir of `cap` values keyed by `key`.
    pub fn new(cap: usize, key: &[u64]) -> Reservoir {
        Reservoir {
            cap,
            seen: 0,
            values: Vec::new(),
            rng: SfRng::for_key(0x5245_504f_5254, Purpose::Other, key),
        }
    }

    /// Offers a value (non-finite ignored).
    pub fn push(&mut self, x: f64) {
        if !x.is_finite() {
            return;
        }
        self.seen += 1;
        if self.values.len() < self.cap {
            self.values.push(x);
        } else {
            let j = self.rng.below(self.seen) as usize;
            if j < self.cap {
                self.values[j] = x;
            }
        }
    }
}

/// What the report needs from the rows, per variant.
#[derive(Clone, Debug)]
pub struct VariantRows {
    /// Variant index (the rows' `variant` column).
    pub index: usize,
    /// Variant name.
    pub name: String,
    /// Usable rows seen.
    pub n_usable: u64,
    /// Rows seen.
    pub n_rows: u64,
    /// Residual accumulators, one per [`RESIDUAL_PROPERTIES`].
    pub residuals: Vec<ResidualAccumulator>,
    /// Histograms: magnitude, S/N, measured T, true T, true half-light radius (noshear values
    /// of usable rows), in [`HIST_PROPERTIES`] order.
    pub hists: [Histogram; 5],
    /// Means of the same properties over the usable rows (exact).
    pub means: [f64; 5],
    /// Medians of the same properties (of a uniform reservoir sample of up to 20,000 values).
    pub medians: [f64; 5],
}

/// The properties of [`VariantRows::hists`], `means` and `medians`, in order.
pub const HIST_PROPERTIES: [Property; 5] = [
    Property::Magnitude,
    Property::Snr,
    Property::MeasuredT,
    Property::TrueT,
    Property::TrueHlr,
];

/// The variants to scan: (index, name, applied shear, metacal step).
pub type ScanVariant = (usize, String, f64, f64);

/// Reads every row file twice (edges, then sums) and returns the binned statistics per
/// variant. Rows of variants not listed are ignored.
///
/// # Errors
/// The first unreadable or corrupt row file (named).
pub fn scan(
    files: &[PathBuf],
    variants: &[ScanVariant],
    bins: usize,
    hist_bins: usize,
    groups: usize,
) -> Result<Vec<VariantRows>> {
    let slot = |v: u16| variants.iter().position(|s| s.0 == v as usize);
    let props = HIST_PROPERTIES;
    // Pass 1: reservoirs per (variant, property).
    let mut res: Vec<Vec<Reservoir>> = variants
        .iter()
        .map(|v| {
            props
                .iter()
                .enumerate()
                .map(|(p, _)| Reservoir::new(RESERVOIR, &[v.0 as u64, p as u64]))
                .collect()
        })
        .collect();
    for f in files {
        crate::rowfile::for_each_row(f, |row| {
            if let Some(s) = slot(row.variant)
                && usable(&row)
            {
                for (p, prop) in props.iter().enumerate() {
                    res[s][p].push(prop.value(&row, MetacalType::NoShear));
                }
            }
        })?;
    }
    // Histogram ranges pooled over variants (T: true and measured on one axis).
    let range = |ps: &[usize]| -> (f64, f64) {
        let mut all: Vec<f64> = res
            .iter()
            .flat_map(|r| ps.iter().flat_map(move |&p| r[p].values.iter().copied()))
            .collect();
        all.sort_by(f64::total_cmp);
        let lo = quantile_sorted(&all, 0.005);
        let hi = quantile_sorted(&all, 0.995);
        if hi <= lo {
            // One value (e.g. every galaxy of one size): a range around it.
            let d = lo.abs().max(1.0) * 0.05;
            return (lo - d, hi + d);
        }
        let pad = (hi - lo) * 0.02;
        (lo - pad, hi + pad)
    };
    let r_mag = range(&[0]);
    let r_snr = range(&[1]);
    let r_t = range(&[2, 3]);
    let r_hlr = range(&[4]);
    let mut out: Vec<VariantRows> = variants
        .iter()
        .enumerate()
        .map(|(s, (index, name, shear, step))| {
            let residuals = RESIDUAL_PROPERTIES
                .iter()
                .map(|&p| {
                    let k = props.iter().position(|&q| q == p).expect("listed");
                    ResidualAccumulator::new(
                        p,
                        Binning::quantiles(&res[s][k].values, bins),
                        *shear,
                        *step,
                        groups,
                    )
                })
                .collect();
            VariantRows {
                index: *index,
                name: name.clone(),
                n_usable: 0,
                n_rows: 0,
                residuals,
                hists: [
                    Histogram::new(r_mag.0, r_mag.1, hist_bins),
                    Histogram::new(r_snr.0, r_snr.1, hist_bins),
                    Histogram::new(r_t.0, r_t.1, hist_bins),
                    Histogram::new(r_t.0, r_t.1, hist_bins),
                    Histogram::new(r_hlr.0, r_hlr.1, hist_bins),
                ],
                means: [0.0; 5],
                medians: std::array::from_fn(|p| {
                    let mut v = res[s][p].values.clone();
                    v.sort_by(f64::total_cmp);
                    quantile_sorted(&v, 0.5)
                }),
            }
        })
        .collect();
    // Pass 2: sums.
    for f in files {
        crate::rowfile::for_each_row(f, |row| {
            let Some(s) = slot(row.variant) else { return };
            let v = &mut out[s];
            v.n_rows += 1;
            for r in &mut v.residuals {
                r.add(&row);
            }
            if usable(&row) {
                v.n_usable += 1;
                for ((h, m), prop) in v.hists.iter_mut().zip(&mut v.means).zip(props) {
                    let x = prop.value(&row, MetacalType::NoShear);
                    h.add(x);
                    *m += x;
                }
            }
        })?;
    }
    for v in &mut out {
        let n = v.n_usable as f64;
        v.means = v.means.map(|m| if n > 0.0 { m / n } else { f64::NAN });
    }
    if out.iter().all(|v| v.n_rows == 0) {
        return Err(ReportError::NothingToPlot {
            plot: "the row statistics".into(),
            reason: format!(
                "none of the {} row files holds a row of the finished variants",
                files.len()
            ),
        });
    }
    Ok(out)
}
