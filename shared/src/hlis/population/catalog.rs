//! HLIS truth catalogs as FITS binary tables.
//!
//! # Layout
//! HDU 0 is an empty primary array; HDU 1 is a binary table with `EXTNAME = 'HLIS_TRUTH'`
//! ([`TRUTH_EXTNAME`]; a reader falls back to the first extension when no HDU has that name),
//! one row per galaxy, keywords `CREATOR` (`shearfarm <version>`) and `TRUTHVER` (`1`), units in
//! `TUNITn`. Column names are matched case-insensitively. Types: K = int64, D = float64.
//!
//! | column | type | unit | required | meaning |
//! |---|---|---|---|---|
//! | `id` | K | | yes | unique galaxy id within the catalog |
//! | `ra`, `dec` | D | deg | yes | position |
//! | `mag_J129`, `mag_H158`, `mag_F184` | D | mag | yes | AB magnitudes |
//! | `disk_hlr`, `bulge_hlr` | D | arcsec | yes | half-light radii (the knots use `disk_hlr`) |
//! | `bulge_frac`, `knot_frac` | D | | yes | flux fractions (disk = 1 − bulge − knots) |
//! | `n_knots` | K | | yes | number of knots |
//! | `knot_seed` | K | | yes | knot seed: the u64 stored as its int64 bit pattern (numpy: `.view('u8')`) |
//! | `g1`, `g2` | D | | yes | intrinsic reduced-shear ellipticity |
//! | `t_input` | D | arcsec² | no | composite `<x²+y²>`; computed from the profile when absent |
//! | `snr_J129`, `snr_H158`, `snr_F184`, `snr_multi` | D | | no | S/N estimates; NaN when absent |
//!
//! Reading validates every row ([`GalaxyTruth::validate`]) and the uniqueness of `id`; the
//! first problem is an [`Error::File`] naming the file, the HDU, the row and the column.
//! Writing goes to a temporary file in the destination directory that is closed, fsynced and
//! renamed into place.

use super::GalaxyTruth;
use crate::error::{Error, Result};
use crate::meds::fits::{Column, Fits};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// Extension name of the truth table.
pub const TRUTH_EXTNAME: &str = "HLIS_TRUTH";
/// Layout version (`TRUTHVER`).
const TRUTH_VERSION: &str = "1";

/// Float columns in table order after `id` (`n_knots` and `knot_seed` are integer columns
/// written between `knot_frac` and `g1`).
const F_BEFORE: [(&str, &str); 9] = [
    ("ra", "deg"),
    ("dec", "deg"),
    ("mag_J129", "mag"),
    ("mag_H158", "mag"),
    ("mag_F184", "mag"),
    ("disk_hlr", "arcsec"),
    ("bulge_hlr", "arcsec"),
    ("bulge_frac", ""),
    ("knot_frac", ""),
];
const F_AFTER: [(&str, &str); 7] = [
    ("g1", ""),
    ("g2", ""),
    ("t_input", "arcsec**2"),
    ("snr_J129", ""),
    ("snr_H158", ""),
    ("snr_F184", ""),
    ("snr_multi", ""),
];

fn file_err(path: &Path, row: Option<u64>, message: impl Into<String>) -> Error {
    Error::File {
        path: path.to_path_buf(),
        hdu: Some(TRUTH_EXTNAME.to_string()),
        row,
        message: message.into(),
    }
}

fn float_values(g: &GalaxyTruth) -> [f64; 16] {
    [
        g.ra,
        g.dec,
        g.mag[0],
        g.mag[1],
        g.mag[2],
        g.disk_hlr,
        g.bulge_hlr,
        g.bulge_frac,
        g.knot_frac,
        g.g[0],
        g.g[1],
        g.t_input,
        g.snr[0],
        g.snr[1],
        g.snr[2],
        g.snr_multi,
    ]
}

/// Writes `gals` as a truth catalog (layout in the module docs), replacing `path`.
///
/// # Errors
/// [`Error::File`] naming the file (and the row of an invalid galaxy).
pub fn write_truth_catalog(path: &Path, gals: &[GalaxyTruth]) -> Result<()> {
    for (i, g) in gals.iter().enumerate() {
        g.validate()
            .map_err(|e| file_err(path, Some(i as u64), e.to_string()))?;
    }
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| file_err(path, None, "no file name"))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = dir.join(format!(".tmp-{}-{name}", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    let res = write_to(&tmp, gals);
    if let Err(e) = res {
        let _ = std::fs::remove_file(&tmp);
        return Err(file_err(path, None, e));
    }
    let sync = std::fs::File::open(&tmp).and_then(|f| f.sync_all());
    if let Err(e) = sync.and_then(|_| std::fs::rename(&tmp, path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(file_err(path, None, format!("fsync/rename: {e}")));
    }
    if let Ok(d) = std::fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

fn write_to(tmp: &Path, gals: &[GalaxyTruth]) -> std::result::Result<(), String> {
    let mut cols: Vec<(String, String, &str)> = vec![("id".into(), "1K".into(), "")];
    cols.extend(
        F_BEFORE
            .iter()
            .map(|(n, u)| (n.to_string(), "1D".into(), *u)),
    );
    cols.push(("n_knots".into(), "1K".into(), ""));
    cols.push(("knot_seed".into(), "1K".into(), ""));
    cols.extend(
        F_AFTER
            .iter()
            .map(|(n, u)| (n.to_string(), "1D".into(), *u)),
    );
    let mut f = Fits::create(tmp)?;
    let spec: Vec<(String, String)> = cols.iter().map(|c| (c.0.clone(), c.1.clone())).collect();
    f.create_table(TRUTH_EXTNAME, &spec, gals.len() as i64)?;
    f.write_key_str(
        "CREATOR",
        &format!("shearfarm {}", env!("CARGO_PKG_VERSION")),
    )?;
    f.write_key_str("TRUTHVER", TRUTH_VERSION)?;
    for (i, c) in cols.iter().enumerate() {
        if !c.2.is_empty() {
            f.write_key_str(&format!("TUNIT{}", i + 1), c.2)?;
        }
    }
    let ids: Vec<i64> = gals.iter().map(|g| g.id).collect();
    f.write_col_i64(1, &ids)?;
    let floats: Vec<[f64; 16]> = gals.iter().map(float_values).collect();
    let nb = F_BEFORE.len();
    for k in 0..nb {
        let v: Vec<f64> = floats.iter().map(|r| r[k]).collect();
        f.write_col_f64((2 + k) as i32, &v)?;
    }
    let nk: Vec<i64> = gals.iter().map(|g| i64::from(g.n_knots)).collect();
    f.write_col_i64((2 + nb) as i32, &nk)?;
    // The u64 seed keeps its bit pattern in an int64 column.
    let seeds: Vec<i64> = gals.iter().map(|g| g.knot_seed as i64).collect();
    f.write_col_i64((3 + nb) as i32, &seeds)?;
    for k in 0..F_AFTER.len() {
        let v: Vec<f64> = floats.iter().map(|r| r[nb + k]).collect();
        f.write_col_f64((4 + nb + k) as i32, &v)?;
    }
    f.close()
}

/// The one-element-per-row column `name` (`None` when absent).
fn scalar_column(f: &mut Fits, path: &Path, name: &str) -> Result<Option<Column>> {
    let Some(col) = f
        .column(name)
        .map_err(|e| file_err(path, None, format!("column `{name}`: {e}")))?
    else {
        return Ok(None);
    };
    if col.repeat != 1 {
        return Err(file_err(
            path,
            None,
            format!(
                "column `{name}` has {} elements per row, expected 1",
                col.repeat
            ),
        ));
    }
    Ok(Some(col))
}

/// A column read as f64 (`None` when absent).
fn read_f64(f: &mut Fits, path: &Path, name: &str, nrows: i64) -> Result<Option<Vec<f64>>> {
    let Some(col) = scalar_column(f, path, name)? else {
        return Ok(None);
    };
    f.read_col_f64(&col, nrows)
        .map(Some)
        .map_err(|e| file_err(path, None, format!("column `{name}`: {e}")))
}

/// A column read as i64 (`None` when absent).
fn read_i64(f: &mut Fits, path: &Path, name: &str, nrows: i64) -> Result<Option<Vec<i64>>> {
    let Some(col) = scalar_column(f, path, name)? else {
        return Ok(None);
    };
    f.read_col_i64(&col, nrows)
        .map(Some)
        .map_err(|e| file_err(path, None, format!("column `{name}`: {e}")))
}

fn required<T>(v: Option<T>, path: &Path, name: &str) -> Result<T> {
    v.ok_or_else(|| {
        file_err(
            path,
            None,
            format!(
                "missing required column `{name}` (a truth catalog needs id, ra, dec, \
                 mag_J129, mag_H158, mag_F184, disk_hlr, bulge_hlr, bulge_frac, knot_frac, \
                 n_knots, knot_seed, g1, g2)"
            ),
        )
    })
}

/// Reads a truth catalog (layout in the module docs).
///
/// # Errors
/// [`Error::File`] naming the file, HDU, row and column of the first problem: a missing file
/// or column, a non-numeric or vector column, a value out of range, a duplicate `id`.
pub fn read_truth_catalog(path: &Path) -> Result<Vec<GalaxyTruth>> {
    let mut f = Fits::open(path).map_err(|e| file_err(path, None, format!("open: {e}")))?;
    let found = f
        .move_to(TRUTH_EXTNAME)
        .map_err(|e| file_err(path, None, e))?;
    if !found {
        f.move_abs(2).map_err(|e| {
            file_err(
                path,
                None,
                format!("no `{TRUTH_EXTNAME}` HDU and no first extension: {e}"),
            )
        })?;
    }
    let t = f.hdu_type().map_err(|e| file_err(path, None, e))?;
    if t != 2 {
        return Err(file_err(path, None, "the truth HDU is not a binary table"));
    }
    let nrows = f.nrows().map_err(|e| file_err(path, None, e))?;
    let id = required(read_i64(&mut f, path, "id", nrows)?, path, "id")?;
    let mut fl: Vec<Vec<f64>> = Vec::new();
    for (name, _) in F_BEFORE.iter().chain(&F_AFTER[..2]) {
        fl.push(required(read_f64(&mut f, path, name, nrows)?, path, name)?);
    }
    let n_knots = required(read_i64(&mut f, path, "n_knots", nrows)?, path, "n_knots")?;
    let seeds = required(
        read_i64(&mut f, path, "knot_seed", nrows)?,
        path,
        "knot_seed",
    )?;
    let mut opt: Vec<Option<Vec<f64>>> = Vec::new();
    for (name, _) in &F_AFTER[2..] {
        opt.push(read_f64(&mut f, path, name, nrows)?);
    }
    let mut seen = HashSet::with_capacity(id.len());
    let mut out = Vec::with_capacity(id.len());
    for r in 0..id.len() {
        let row = Some(r as u64);
        if !seen.insert(id[r]) {
            return Err(file_err(
                path,
                row,
                format!("column `id`: duplicate id {}", id[r]),
            ));
        }
        let nk = u32::try_from(n_knots[r])
            .ok()
            .filter(|&n| n <= 10_000)
            .ok_or_else(|| {
                file_err(
                    path,
                    row,
                    format!("column `n_knots`: {} is not in [0, 10000]", n_knots[r]),
                )
            })?;
        let v = |k: usize| fl[k][r];
        let o = |k: usize| opt[k].as_ref().map_or(f64::NAN, |c| c[r]);
        let mut g = GalaxyTruth {
            id: id[r],
            ra: v(0),
            dec: v(1),
            mag: [v(2), v(3), v(4)],
            disk_hlr: v(5),
            bulge_hlr: v(6),
            bulge_frac: v(7),
            knot_frac: v(8),
            n_knots: nk,
            knot_seed: seeds[r] as u64,
            g: [v(9), v(10)],
            t_input: o(0),
            snr: [o(1), o(2), o(3)],
            snr_multi: o(4),
        };
        // Name the column of the first bad value.
        g.validate().map_err(|e| {
            let msg = e.to_string();
            file_err(path, row, format!("column `{}`: {msg}", column_of(&msg)))
        })?;
        if opt[0].is_none() || g.t_input.is_nan() {
            g.t_input = g.composite_t();
        }
        out.push(g);
    }
    Ok(out)
}

/// The catalog column a [`GalaxyTruth::validate`] message is about: its first `quoted` name.
fn column_of(msg: &str) -> &str {
    let name = msg.split('`').nth(1).unwrap_or("?");
    if name == "g" { "g1/g2" } else { name }
}
