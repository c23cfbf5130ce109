//! Roman bandpasses from GalSim's effective-area table and the paper's sampling factor.
//!
//! Source: `shared/data/roman/Roman_effarea_20210614.txt` (GalSim 2.8.5 `share/roman`), a
//! `Wave` column in µm on a 5 nm grid from 300 to 2595 nm and one column per band with the
//! effective area in m². The throughput is proportional to it, so everything here is computed
//! from the area directly:
//! * `blue_limit`/`red_limit`: the last leading and first trailing zero (GalSim's
//!   `thin(trim_zeros=True)` keeps one zero at each end);
//! * `effective_wavelength`: `∫λT dλ / ∫T dλ` by the trapezoid rule on the 5 nm grid (GalSim
//!   integrates its thinned table; the two agree to ≤ 0.5 nm);
//! * `half_max_blue`/`half_max_red`: where `T` crosses half its peak (linear between grid
//!   points): the band edges λ_min of the sampling factor.
//!
//! The sampling factor is `Q = λ_min N_f / p` (paper Eq. 1, N_f = 7.8, p = 10 µm). Taking
//! λ_min at the half-maximum blue edge reproduces the paper's J129, H158, F184 values
//! (0.88, 1.08, 1.31) to ±0.005; the zero-trimmed blue limits would give 0.84, 1.02, 1.25.

use super::{FOCAL_RATIO, PIXEL_PITCH_MM};
use crate::render::Band;
use std::sync::OnceLock;

const TABLE: &str = include_str!("../../data/roman/Roman_effarea_20210614.txt");

/// Numbers of one bandpass, all wavelengths in nm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BandInfo {
    /// Band.
    pub band: Band,
    /// Last wavelength of zero area before the band (GalSim `blue_limit`), nm.
    pub blue_limit: f64,
    /// First wavelength of zero area after the band (GalSim `red_limit`), nm.
    pub red_limit: f64,
    /// Blue half-maximum crossing, nm (λ_min of the sampling factor).
    pub half_max_blue: f64,
    /// Red half-maximum crossing, nm.
    pub half_max_red: f64,
    /// Throughput-weighted mean wavelength, nm (the achromatic PSF's wavelength).
    pub effective_wavelength: f64,
    /// Peak effective area, m².
    pub peak_area_m2: f64,
}

fn column(band: Band) -> &'static str {
    match band {
        Band::Y106 => "Y106",
        Band::J129 => "J129",
        Band::H158 => "H158",
        Band::F184 => "F184",
    }
}

/// Parses the table into (wavelength nm, area m²) for one named column.
fn parse(name: &str) -> Result<Vec<(f64, f64)>, String> {
    let mut lines = TABLE.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines
        .next()
        .ok_or("Roman_effarea: empty table")?
        .split_whitespace()
        .collect();
    let col = header
        .iter()
        .position(|h| *h == name)
        .ok_or_else(|| format!("Roman_effarea: no column {name}"))?;
    let mut out = Vec::new();
    for (i, l) in lines.enumerate() {
        let f: Vec<&str> = l.split_whitespace().collect();
        let get = |c: usize| -> Result<f64, String> {
            f.get(c)
                .and_then(|s| s.parse::<f64>().ok())
                .ok_or_else(|| format!("Roman_effarea: row {} column {c}", i + 2))
        };
        out.push((get(0)? * 1000.0, get(col)?));
    }
    Ok(out)
}

fn compute(band: Band) -> BandInfo {
    // The table is compiled in and checked by the tests: a parse failure is a build defect.
    let t = parse(column(band)).expect("embedded Roman_effarea table");
    let first = t.iter().position(|p| p.1 > 0.0).unwrap_or(0);
    let last = t.iter().rposition(|p| p.1 > 0.0).unwrap_or(t.len() - 1);
    let blue_limit = t[first.saturating_sub(1)].0;
    let red_limit = t[(last + 1).min(t.len() - 1)].0;
    let peak = t.iter().map(|p| p.1).fold(0.0, f64::max);
    let half = 0.5 * peak;
    let cross = |a: (f64, f64), b: (f64, f64)| a.0 + (half - a.1) / (b.1 - a.1) * (b.0 - a.0);
    let mut hb = f64::NAN;
    let mut hr = f64::NAN;
    for w in t.windows(2) {
        if hb.is_nan() && w[0].1 < half && w[1].1 >= half {
            hb = cross(w[0], w[1]);
        }
        if w[0].1 >= half && w[1].1 < half {
            hr = cross(w[0], w[1]);
        }
    }
    let (mut num, mut den) = (0.0, 0.0);
    for w in t.windows(2) {
        let h = w[1].0 - w[0].0;
        num += 0.5 * h * (w[0].0 * w[0].1 + w[1].0 * w[1].1);
        den += 0.5 * h * (w[0].1 + w[1].1);
    }
    BandInfo {
        band,
        blue_limit,
        red_limit,
        half_max_blue: hb,
        half_max_red: hr,
        effective_wavelength: num / den,
        peak_area_m2: peak,
    }
}

/// The numbers of `band` (computed once from the embedded table).
pub fn band_info(band: Band) -> BandInfo {
    static CACHE: OnceLock<[BandInfo; 4]> = OnceLock::new();
    let all = CACHE.get_or_init(|| {
        [
            compute(Band::Y106),
            compute(Band::J129),
            compute(Band::H158),
            compute(Band::F184),
        ]
    });
    match band {
        Band::Y106 => all[0],
        Band::J129 => all[1],
        Band::H158 => all[2],
        Band::F184 => all[3],
    }
}

/// Sampling factor `Q = λ_min N_f / p` of `band` (paper Eq. 1; λ_min = the blue half-maximum
/// edge, N_f = 7.8, p = 10 µm). Q = 2 is Nyquist sampling; Roman's bands are all below:
/// ≈ 0.88 (J129), 1.08 (H158), 1.31 (F184).
pub fn sampling_factor(band: Band) -> f64 {
    let lam_mm = band_info(band).half_max_blue * 1e-6;
    lam_mm * FOCAL_RATIO / PIXEL_PITCH_MM
}
