//! Noll Zernike polynomials and the Roman Cycle-9 aberration tables.
//!
//! Polynomials: circular (not annular) Noll Zernikes, unit RMS over the unit disk
//! (`∫ Z_j² dA = π`), `Z = √(n+1) R_n^0(ρ)` for m = 0 and `√(2(n+1)) R_n^{|m|}(ρ)·cos(|m|θ)`
//! (even j) or `·sin(|m|θ)` (odd j), θ measured from +u toward +v (GalSim `zernike.py`).
//!
//! Tables: `shared/data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_NN.txt` (GalSim
//! 2.8.5 share/roman, from WebbPSF `wim_zernikes_cycle9.csv`): 5 rows (the SCA centre and four
//! near-corner field points) of row id, local x, y (mm from the SCA centre), FPA x, y (mm) and
//! Z1…Z22 in waves at 1293 nm. Field positions are converted to SCA pixels as GalSim does
//! (`x/0.01 mm`, negated for SCAs with `sca % 3 ≠ 0`, plus 2044), and the coefficients are
//! bilinear in the SCA position between the four corners' bounding rectangle (the centre row is
//! not used). Z1–Z3 (piston, tilts) are zeroed.

use super::{N_PIX, PIXEL_PITCH_MM};
use crate::error::{Error, Result};

/// Highest Noll index used (Z22).
pub const J_MAX: usize = 22;

const TABLES: [&str; 18] = [
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_01.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_02.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_03.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_04.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_05.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_06.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_07.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_08.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_09.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_10.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_11.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_12.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_13.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_14.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_15.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_16.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_17.txt"),
    include_str!("../../data/roman/zernikes/Roman_Cycle-9_WFI_zim_zernikes_082623_18.txt"),
];

/// Noll index j ≥ 1 → (n, m): m > 0 for cos terms (even j), m < 0 for sin terms (odd j).
pub fn noll_nm(j: usize) -> (u32, i32) {
    let mut k = 1usize;
    let mut n = 0u32;
    loop {
        let mut mabs = n % 2;
        while mabs <= n {
            if mabs == 0 {
                if k == j {
                    return (n, 0);
                }
                k += 1;
            } else {
                for jj in [k, k + 1] {
                    if jj == j {
                        let m = mabs as i32;
                        return (n, if jj % 2 == 0 { m } else { -m });
                    }
                }
                k += 2;
            }
            mabs += 2;
        }
        n += 1;
    }
}

/// Radial polynomial coefficients of `R_n^|m|` times the normalisation: `(power, coefficient)`.
fn radial_terms(n: u32, m: u32) -> Vec<(i32, f64)> {
    let fact = |x: u32| (1..=x).map(|v| v as f64).product::<f64>();
    let norm = if m == 0 {
        ((n + 1) as f64).sqrt()
    } else {
        (2.0 * (n + 1) as f64).sqrt()
    };
    (0..=(n - m) / 2)
        .map(|s| {
            let c = fact(n - s) / (fact(s) * fact((n + m) / 2 - s) * fact((n - m) / 2 - s));
            let sign = if s % 2 == 0 { 1.0 } else { -1.0 };
            ((n - 2 * s) as i32, sign * c * norm)
        })
        .collect()
}

/// A precomputed Noll Zernike `Z_j` (unit RMS on the unit disk).
#[derive(Clone, Debug)]
pub struct Zernike {
    m: i32,
    terms: Vec<(i32, f64)>,
}

impl Zernike {
    /// `Z_j` for Noll index `j ≥ 1`.
    pub fn new(j: usize) -> Self {
        let (n, m) = noll_nm(j.max(1));
        Self {
            m,
            terms: radial_terms(n, m.unsigned_abs()),
        }
    }

    /// Value at polar (ρ, θ) (ρ in units of the pupil radius, θ from +u toward +v).
    pub fn eval_polar(&self, rho: f64, theta: f64) -> f64 {
        let r: f64 = self.terms.iter().map(|&(p, c)| c * rho.powi(p)).sum();
        match self.m {
            0 => r,
            m if m > 0 => r * (m as f64 * theta).cos(),
            m => r * ((-m) as f64 * theta).sin(),
        }
    }

    /// Value at Cartesian (u, v) in units of the pupil radius.
    pub fn eval(&self, u: f64, v: f64) -> f64 {
        self.eval_polar(u.hypot(v), v.atan2(u))
    }
}

/// One SCA's aberration table: field points (GalSim pixels) and Z1…Z22 (waves at 1293 nm).
#[derive(Clone, Debug)]
pub struct AberrationTable {
    /// SCA, 1..=18.
    pub sca: u8,
    /// Field-point x, y in SCA pixels (row 0 is the centre).
    pub pos: [[f64; 2]; 5],
    /// Coefficients, index = Noll j (index 0 unused).
    pub coef: [[f64; J_MAX + 1]; 5],
}

impl AberrationTable {
    /// The embedded table of `sca`.
    ///
    /// # Errors
    /// [`Error::Config`] for an SCA outside 1..=18 or a malformed table row.
    pub fn load(sca: u8) -> Result<Self> {
        if !(1..=18).contains(&sca) {
            return Err(Error::Config {
                field: "sim.psf.sca".into(),
                message: format!("SCA must be in 1..=18, got {sca}"),
            });
        }
        let file = format!("Roman_Cycle-9_WFI_zim_zernikes_082623_{sca:02}.txt");
        let text = TABLES[sca as usize - 1];
        let mut pos = [[0.0; 2]; 5];
        let mut coef = [[0.0; J_MAX + 1]; 5];
        let rows: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
        if rows.len() != 5 {
            return Err(Error::InvalidInput(format!(
                "{file}: {} rows, expected 5",
                rows.len()
            )));
        }
        for (r, line) in rows.iter().enumerate() {
            let v: Vec<f64> = line
                .split_whitespace()
                .map(|s| s.parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|e| Error::InvalidInput(format!("{file}: row {}: {e}", r + 1)))?;
            if v.len() != 5 + J_MAX {
                return Err(Error::InvalidInput(format!(
                    "{file}: row {}: {} columns, expected {}",
                    r + 1,
                    v.len(),
                    5 + J_MAX
                )));
            }
            let flip = if !sca.is_multiple_of(3) { -1.0 } else { 1.0 };
            let half = (N_PIX / 2) as f64;
            pos[r] = [
                flip * v[1] / PIXEL_PITCH_MM + half,
                flip * v[2] / PIXEL_PITCH_MM + half,
            ];
            coef[r][1..].copy_from_slice(&v[5..]);
        }
        Ok(Self { sca, pos, coef })
    }

    /// Z4…Z22 at SCA position `(x, y)` (GalSim pixels, centre 2044): bilinear between the four
    /// corner rows over their bounding rectangle (GalSim `_interp_aberrations_bilinear`);
    /// entries 0–3 are zero. Positions outside the rectangle extrapolate linearly.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] when the table's corners are not one in each quadrant around
    /// the centre row.
    pub fn at(&self, x: f64, y: f64) -> Result<[f64; J_MAX + 1]> {
        let c = self.pos[0];
        let mut corner = [usize::MAX; 4]; // ll, ul, lr, ur
        for i in 1..5 {
            let [px, py] = self.pos[i];
            let q = match (px < c[0], py < c[1]) {
                (true, true) => 0,
                (true, false) => 1,
                (false, true) => 2,
                (false, false) => 3,
            };
            corner[q] = i;
        }
        if corner.contains(&usize::MAX) {
            return Err(Error::InvalidInput(format!(
                "SCA {} Zernike table: corners not one per quadrant",
                self.sca
            )));
        }
        let min_x = self.pos.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
        let max_x = self.pos.iter().map(|p| p[0]).fold(-f64::INFINITY, f64::max);
        let min_y = self.pos.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let max_y = self.pos.iter().map(|p| p[1]).fold(-f64::INFINITY, f64::max);
        let xf = (x - min_x) / (max_x - min_x);
        let yf = (y - min_y) / (max_y - min_y);
        let w = [
            (1.0 - xf) * (1.0 - yf),
            (1.0 - xf) * yf,
            xf * (1.0 - yf),
            xf * yf,
        ];
        let mut out = [0.0; J_MAX + 1];
        for (j, o) in out.iter_mut().enumerate().skip(4) {
            *o = (0..4).map(|q| w[q] * self.coef[corner[q]][j]).sum();
        }
        Ok(out)
    }
}
