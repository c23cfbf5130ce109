//! The Roman WFI world coordinate system of one SCA in one visit, as `galsim.roman.getWCS`
//! builds it (GalSim 2.8.5 `roman_wcs.py`, roman-galsim.md §6), in plain f64 trigonometry.
//!
//! * SCA table `sca_positions_20210204.txt`: the SCA centres `(crval_u, crval_v)` in degrees in
//!   the focal-plane frame, relative to the focal-plane-array (FPA) centre;
//! * SIP table `sip_20210204.txt`: per SCA the linear terms (deg per pixel) and the order 2–4
//!   polynomial terms `A_ij`, `B_ij`.
//!
//! For a visit pointing the FPA centre at `P` with FPA position angle `pa` (east of north, the
//! `PA_is_FPA=True` convention of roman_imsim):
//! 1. `(u, v) = R(pa)·(crval_u, crval_v)` and CRVAL = the gnomonic deprojection of `(u, v)` about
//!    `P` (GalSim's tangent plane: +u West, +v North);
//! 2. `pa_sca = pa − ∠(P + (u, v + 1°), CRVAL, North pole)`;
//! 3. `CD = [[cos p, sin p], [−sin p, cos p]]·[[A10, A01], [B10, B01]]` with `p = pa_sca`;
//! 4. a pixel `(x, y)` (GalSim, 1-based; CRPIX = 2044) maps to `dx = x − 2044`,
//!    `dx' = dx + Σ_{2≤i+j≤4} A_ij dx^i dy^j` (same for y with B), `(ξ, η) = CD·(dx', dy')`
//!    degrees (FITS: ξ East), then `(u, v) = (−ξ, η)` deprojected about CRVAL (TAN-SIP).
//!
//! GalSim applies the SIP polynomial terms in pixels (standard SIP), and with the 20210204
//! coefficients they move a corner pixel by < 1e-3 pixel: the field distortion of this model lives
//! in the per-SCA linear terms (pixel area 0.01114–0.01186 arcsec² against the nominal
//! 0.0121, anisotropy up to 2 %, measured in `tests.rs`), while the local Jacobian varies by only
//! ~1e-5 relative across one SCA.

use crate::error::{Error, Result};
use crate::jacobian::Jacobian;
use crate::roman::{N_PIX, N_SCA, SCA_CENTER};
use std::sync::OnceLock;

/// Order of the SIP polynomials (+1): coefficient arrays are `N_SIP × N_SIP`.
const N_SIP: usize = 5;
/// Arcsec per radian.
const ARCSEC: f64 = 180.0 * 3600.0 / std::f64::consts::PI;

const SCA_FILE: &str = include_str!("../../../data/roman/wcs/sca_positions_20210204.txt");
const SIP_FILE: &str = include_str!("../../../data/roman/wcs/sip_20210204.txt");

/// The per-SCA tables, index = SCA number (entry 0 unused).
#[derive(Debug)]
pub struct ScaTables {
    /// SCA centre u in the FPA frame, degrees (GalSim `sca_crval_u_deg`).
    pub crval_u_deg: [f64; 19],
    /// SCA centre v in the FPA frame, degrees.
    pub crval_v_deg: [f64; 19],
    /// SIP `A[i][j]` (coefficient of dx^i dy^j; `A[1][0]`, `A[0][1]` are the linear terms in
    /// deg per pixel).
    pub a: [[[f64; N_SIP]; N_SIP]; 19],
    /// SIP `B[i][j]`.
    pub b: [[[f64; N_SIP]; N_SIP]; 19],
}

fn table_error(file: &str, line: usize, what: &str) -> Error {
    Error::File {
        path: format!("shared/data/roman/wcs/{file}").into(),
        hdu: None,
        row: Some(line as u64),
        message: what.to_string(),
    }
}

fn parse_tables() -> Result<ScaTables> {
    let mut t = ScaTables {
        crval_u_deg: [0.0; 19],
        crval_v_deg: [0.0; 19],
        a: [[[0.0; N_SIP]; N_SIP]; 19],
        b: [[[0.0; N_SIP]; N_SIP]; 19],
    };
    let mut seen = [false; 19];
    let sca_file = "sca_positions_20210204.txt";
    for (i, line) in SCA_FILE.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        let nums: Vec<f64> = f
            .iter()
            .map(|s| s.parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| table_error(sca_file, i, "a field is not a number"))?;
        if nums.len() != 7 {
            return Err(table_error(sca_file, i, "expected 7 columns"));
        }
        let s = nums[0] as usize;
        if !(1..=18).contains(&s) || nums[0].fract() != 0.0 {
            return Err(table_error(sca_file, i, "SCA number outside 1..=18"));
        }
        t.crval_u_deg[s] = nums[5];
        t.crval_v_deg[s] = nums[6];
        seen[s] = true;
    }
    if seen[1..].iter().any(|s| !s) {
        return Err(table_error(sca_file, 0, "an SCA is missing"));
    }
    let sip_file = "sip_20210204.txt";
    let mut rows = 0;
    for (i, line) in SIP_FILE.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() != 3 + N_SIP {
            return Err(table_error(sip_file, i, "expected 8 columns"));
        }
        let s: usize = f[0]
            .parse::<usize>()
            .map_err(|_| table_error(sip_file, i, "bad SCA index"))?
            + 1;
        let r: usize = f[2]
            .parse()
            .map_err(|_| table_error(sip_file, i, "bad row index"))?;
        if !(1..=18).contains(&s) || r >= N_SIP {
            return Err(table_error(sip_file, i, "SCA or row index out of range"));
        }
        let target = match f[1] {
            "a" => &mut t.a[s][r],
            "b" => &mut t.b[s][r],
            _ => return Err(table_error(sip_file, i, "second column must be a or b")),
        };
        for (j, v) in f[3..].iter().enumerate() {
            target[j] = v
                .parse()
                .map_err(|_| table_error(sip_file, i, "a coefficient is not a number"))?;
        }
        rows += 1;
    }
    if rows != 18 * 2 * N_SIP {
        return Err(table_error(sip_file, 0, "expected 180 coefficient rows"));
    }
    Ok(t)
}

/// The embedded SCA and SIP tables (parsed once).
///
/// # Errors
/// [`Error::File`] if an embedded table is malformed (a build problem, not user input).
pub fn tables() -> Result<&'static ScaTables> {
    static T: OnceLock<Result<ScaTables>> = OnceLock::new();
    T.get_or_init(parse_tables).as_ref().map_err(Clone::clone)
}

/// The active area of the focal plane, deg²: Σ over SCAs of the linear-term pixel area times
/// 4087² (pixel centres 1..=4088, GalSim's `findSCA` bounds).
///
/// # Errors
/// As [`tables`].
pub fn active_area_deg2() -> Result<f64> {
    let t = tables()?;
    let span = (N_PIX - 1) as f64;
    Ok((1..=N_SCA as usize)
        .map(|s| (t.a[s][1][0] * t.b[s][0][1] - t.a[s][0][1] * t.b[s][1][0]).abs() * span * span)
        .sum())
}

/// Unit vector of (ra, dec) radians.
#[inline]
fn xyz(ra: f64, dec: f64) -> [f64; 3] {
    let (sd, cd) = dec.sin_cos();
    let (sr, cr) = ra.sin_cos();
    [cd * cr, cd * sr, sd]
}

/// Gnomonic deprojection of tangent-plane `(u, v)` radians (+u West, +v North) about
/// `(ra0, dec0)` radians (GalSim `CelestialCoord.deproject`).
pub fn deproject(center: (f64, f64), u: f64, v: f64) -> (f64, f64) {
    let (sd0, cd0) = center.1.sin_cos();
    let rsq = u * u + v * v;
    let cosc = 1.0 / (1.0 + rsq).sqrt();
    let sinc_r = cosc;
    let sindec = cosc * sd0 + v * sinc_r * cd0;
    let num = -u * sinc_r;
    let den = cosc * cd0 - v * sinc_r * sd0;
    (center.0 + num.atan2(den), sindec.clamp(-1.0, 1.0).asin())
}

/// Gnomonic projection of `(ra, dec)` about `center` (radians) to tangent-plane `(u, v)` radians
/// (+u West, +v North); `None` when the point is 90° or more from the centre.
pub fn project(center: (f64, f64), ra: f64, dec: f64) -> Option<(f64, f64)> {
    let (sd0, cd0) = center.1.sin_cos();
    let (sd, cd) = dec.sin_cos();
    let (sdr, cdr) = (ra - center.0).sin_cos();
    let cosc = sd0 * sd + cd0 * cd * cdr;
    if cosc <= 1e-12 {
        return None;
    }
    let u = -cd * sdr / cosc;
    let v = (cd0 * sd - sd0 * cd * cdr) / cosc;
    Some((u, v))
}

/// Signed angle at `c` from `a` to `b` (counter-clockwise as seen from Earth positive), as
/// `coord.CelestialCoord.angleBetween`.
fn angle_between(c: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    // det [[a], [c], [b]]
    let sin_c = a[0] * (c[1] * b[2] - c[2] * b[1]) - a[1] * (c[0] * b[2] - c[2] * b[0])
        + a[2] * (c[0] * b[1] - c[1] * b[0]);
    let d2 = |p: [f64; 3], q: [f64; 3]| {
        (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
    };
    let (ac, bc, ab) = (d2(c, a), d2(c, b), d2(b, a));
    let cos_c = 0.5 * (ac + bc - ab - 0.5 * ac * bc);
    sin_c.atan2(cos_c)
}

/// The TAN-SIP WCS of one SCA in one visit (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct ScaWcs {
    /// SCA number, 1..=18.
    pub sca: u8,
    /// Reference sky position (ra, dec) radians of pixel (2044, 2044).
    pub crval: (f64, f64),
    /// Position angle of the SCA's +y axis east of north, radians (`ORIENTAT`).
    pub pa_sca: f64,
    /// CD matrix, degrees per pixel: `[[CD1_1, CD1_2], [CD2_1, CD2_2]]` (ξ East, η North).
    pub cd: [[f64; 2]; 2],
    a: [[f64; N_SIP]; N_SIP],
    b: [[f64; N_SIP]; N_SIP],
}

/// The position `(u, v)` of SCA `sca`'s centre in the sky tangent plane of the pointing, degrees,
/// for FPA position angle `pa` (radians).
pub fn sca_offset_deg(t: &ScaTables, sca: usize, pa: f64) -> (f64, f64) {
    let (s, c) = pa.sin_cos();
    let (cu, cv) = (t.crval_u_deg[sca], t.crval_v_deg[sca]);
    (cu * c - cv * s, cu * s + cv * c)
}

impl ScaWcs {
    /// The WCS of `sca` for a visit pointing the FPA centre at `pointing` (ra, dec radians) with
    /// FPA position angle `pa` (radians east of north).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] for an SCA outside 1..=18; as [`tables`].
    pub fn new(sca: u8, pointing: (f64, f64), pa: f64) -> Result<Self> {
        if !(1..=N_SCA).contains(&sca) {
            return Err(Error::InvalidInput(format!(
                "Roman WCS: SCA {sca} is outside 1..=18"
            )));
        }
        let t = tables()?;
        let s = sca as usize;
        let (u, v) = sca_offset_deg(t, s, pa);
        let crval = deproject(pointing, u.to_radians(), v.to_radians());
        let plus_y = deproject(pointing, u.to_radians(), (v + 1.0).to_radians());
        let north = [0.0, 0.0, 1.0];
        let pa_sca = pa - angle_between(xyz(crval.0, crval.1), xyz(plus_y.0, plus_y.1), north);
        let (sp, cp) = pa_sca.sin_cos();
        let (a10, a01, b10, b01) = (t.a[s][1][0], t.a[s][0][1], t.b[s][1][0], t.b[s][0][1]);
        let cd = [
            [cp * a10 + sp * b10, cp * a01 + sp * b01],
            [-sp * a10 + cp * b10, -sp * a01 + cp * b01],
        ];
        Ok(Self {
            sca,
            crval,
            pa_sca,
            cd,
            a: t.a[s],
            b: t.b[s],
        })
    }

    /// Distorted pixel offsets `(dx', dy')` of pixel offsets `(dx, dy)` from CRPIX.
    #[inline]
    fn sip(&self, dx: f64, dy: f64) -> (f64, f64) {
        let (mut fa, mut fb) = (0.0, 0.0);
        let mut xi = 1.0;
        for i in 0..N_SIP {
            let mut yj = 1.0;
            for j in 0..N_SIP - i {
                if i + j >= 2 {
                    fa += self.a[i][j] * xi * yj;
                    fb += self.b[i][j] * xi * yj;
                }
                yj *= dy;
            }
            xi *= dx;
        }
        (dx + fa, dy + fb)
    }

    /// Sky position (ra, dec) radians of GalSim pixel `(x, y)` (1-based, x = column).
    pub fn to_world(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = self.sip(x - SCA_CENTER, y - SCA_CENTER);
        let xi = self.cd[0][0] * dx + self.cd[0][1] * dy;
        let eta = self.cd[1][0] * dx + self.cd[1][1] * dy;
        deproject(self.crval, -xi.to_radians(), eta.to_radians())
    }

    /// GalSim pixel `(x, y)` of sky position (ra, dec) radians; `None` when it is 90° or more
    /// from the SCA centre. The SIP inverse is a fixed-point iteration (the polynomial terms are
    /// < 1e-3 pixel, so it converges to rounding in a few steps).
    pub fn to_image(&self, ra: f64, dec: f64) -> Option<(f64, f64)> {
        let (u, v) = project(self.crval, ra, dec)?;
        let (xi, eta) = ((-u).to_degrees(), v.to_degrees());
        let det = self.cd[0][0] * self.cd[1][1] - self.cd[0][1] * self.cd[1][0];
        let tx = (self.cd[1][1] * xi - self.cd[0][1] * eta) / det;
        let ty = (-self.cd[1][0] * xi + self.cd[0][0] * eta) / det;
        let (mut dx, mut dy) = (tx, ty);
        for _ in 0..6 {
            let (fx, fy) = self.sip(dx, dy);
            dx -= fx - tx;
            dy -= fy - ty;
        }
        Some((dx + SCA_CENTER, dy + SCA_CENTER))
    }

    /// The local WCS Jacobian at GalSim pixel `(x, y)`: pixel (row, col) → sky (v, u) arcsec
    /// in the tangent plane at that pixel's sky position (+u West, +v North, GalSim's
    /// `wcs.local(image_pos)`), by central differences over ±1 pixel as GalSim does, reference
    /// pixel (0, 0). `|det|` is the local pixel area including the distortion.
    pub fn local(&self, x: f64, y: f64) -> Jacobian {
        let c = self.to_world(x, y);
        let uv = |px: f64, py: f64| {
            let (ra, dec) = self.to_world(px, py);
            project(c, ra, dec).unwrap_or((f64::NAN, f64::NAN))
        };
        let (xp, xm) = (uv(x + 1.0, y), uv(x - 1.0, y));
        let (yp, ym) = (uv(x, y + 1.0), uv(x, y - 1.0));
        let dudx = 0.5 * (xp.0 - xm.0) * ARCSEC;
        let dvdx = 0.5 * (xp.1 - xm.1) * ARCSEC;
        let dudy = 0.5 * (yp.0 - ym.0) * ARCSEC;
        let dvdy = 0.5 * (yp.1 - ym.1) * ARCSEC;
        Jacobian::new(0.0, 0.0, dvdy, dvdx, dudy, dudx)
    }
}

/// `scale` times the orthogonal matrix nearest to `jac`'s linear part (its polar factor: a
/// rotation, or a rotation times a reflection when `det < 0`), reference pixel (0, 0): the
/// local WCS without distortion, with the same orientation and parity.
pub fn nominal(jac: &Jacobian, scale: f64) -> Jacobian {
    // rows (u, v), columns (x = col, y = row)
    let [[a, b], [c, d]] = jac.uv_matrix();
    let q = if a * d - b * c >= 0.0 {
        let th = (c - b).atan2(a + d);
        let (s, co) = th.sin_cos();
        [[co, -s], [s, co]]
    } else {
        // M·diag(1, −1) is a proper map; its rotation times diag(1, −1)
        let th = (c + b).atan2(a - d);
        let (s, co) = th.sin_cos();
        [[co, s], [s, -co]]
    };
    Jacobian::new(
        0.0,
        0.0,
        scale * q[1][1],
        scale * q[1][0],
        scale * q[0][1],
        scale * q[0][0],
    )
}

/// Whether GalSim pixel `(x, y)` is on the active area (GalSim `findSCA` bounds: pixel
/// centres 1..=4088).
#[inline]
pub fn on_active_area(x: f64, y: f64) -> bool {
    let hi = N_PIX as f64;
    (1.0..=hi).contains(&x) && (1.0..=hi).contains(&y)
}
