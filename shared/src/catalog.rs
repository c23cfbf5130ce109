//! FITS shape catalogs: one row per object and variant, in the DES metacal column convention.
//!
//! Written by `shearfarm-coordinator export --format fits` (merged and per job) and by
//! `shearfarm-worker measure-meds`. Readable by Python `fitsio`, `astropy.io.fits` and TOPCAT;
//! `scripts/check_catalog.py` checks a file against this description.
//!
//! # File layout
//! * HDU 0: empty primary array carrying the campaign keywords below.
//! * HDU 1: binary table, `EXTNAME = 'SHAPES'`, one row per (object, variant), in the order
//!   the rows were pushed. Units are in `TUNITn`; a one-line description of each column is the
//!   comment of its `TTYPEn` keyword.
//!
//! Header keywords (primary and table): `CREATOR` (`shearfarm <version>`), `CATVERS` (format
//! version, 1), `CAMPAIGN` (name), `SOURCE` (`simulation` or `meds`), `SEED` (campaign seed as
//! a decimal string: a u64 does not fit a FITS integer), `MCALSTEP` (metacal shear step: the
//! `1p`/`1m`/`2p`/`2m` images are sheared by ±`MCALSTEP`), `NVARIANT`, and per variant `k`
//! (0-based, the `variant` column) `VNAMEk` (name) and `VSHEARk` (applied shear magnitude |g|
//! of the realisations), and `FLAGBITb` = name of flag bit `b` (see [`crate::row::flags`]).
//! `MCALSTEP` and `VSHEARk` are absent when unknown (e.g. `measure-meds` knows no applied
//! shear; FITS keywords cannot hold NaN).
//!
//! # Columns
//! `{t}` is each metacal type in turn: `noshear`, `1p`, `1m`, `2p`, `2m`. Types: K = int64,
//! J = int32, I = int16, B = uint8, D = float64; `[n]` is a vector of n elements.
//!
//! | column | type | unit | meaning |
//! |---|---|---|---|
//! | `region` | K | | HEALPix nside-512 nested pixel (or MEDS region id) |
//! | `realisation` | I | | shear realisation 0..3: (+g,0), (−g,0), (0,+g), (0,−g) |
//! | `object` | K | | object id within the region (simulation index or MEDS `id`); pairs realisations |
//! | `variant` | J | | variant index (names in `VNAMEk`) |
//! | `ring_twin` | B | | 1 when the object is the 90°-rotated ring twin of `object − 1` |
//! | `stamp` | J | pix | stamp side in pixels |
//! | `flags` | J | | object flags: OR of the five `mcal_flags_{t}` |
//! | `mcal_flags` | J | | DES name for the same OR over the metacal types |
//! | `shear` | D\[2\] | | applied shear (g1, g2) of the realisation (NaN when unknown) |
//! | `mcal_g_{t}` | D\[2\] | | reduced-shear ellipticity (g1, g2) |
//! | `mcal_g_cov_{t}` | D\[4\] | | covariance of g as a 2×2 matrix (`TDIM = (2,2)`): c11, c12, c12, c22 |
//! | `mcal_T_{t}` | D | arcsec**2 | pre-PSF size T = Irr + Icc |
//! | `mcal_T_err_{t}` | D | arcsec**2 | error on T |
//! | `mcal_s2n_{t}` | D | | ngmix's s2n: Σ d m w / sqrt(Σ m² w) |
//! | `mcal_flux_{t}` | D | electron | flux, summed over bands |
//! | `mcal_flux_err_{t}` | D | electron | error on the flux |
//! | `mcal_psf_g_{t}` | D\[2\] | | PSF ellipticity (g1, g2) of the metacal PSF (mean over epochs) |
//! | `mcal_psf_T_{t}` | D | arcsec**2 | PSF size T (mean over epochs) |
//! | `mcal_n_iter_{t}` | J | | fit iterations (LM evaluations or admom iterations) |
//! | `mcal_flags_{t}` | J | | flag bits of this type (`FLAGBITb`) |
//! | `true_mag` | D | mag | AB magnitude (NaN for real data / MEDS input) |
//! | `true_hlr` | D | arcsec | half-light radius |
//! | `true_g` | D\[2\] | | intrinsic ellipticity (g1, g2) before the applied shear |
//! | `true_offset` | D\[2\] | pix | offset (row, col) of the object centre from the stamp's true centre |
//! | `true_flux` | D | electron | total flux |
//!
//! Flagged measurements may hold NaN. Select objects with `flags == 0`.
//!
//! # Writing
//! [`CatalogWriter`] streams rows: they are buffered [`CHUNK_ROWS`] at a time and written
//! column by column, so memory does not grow with the catalog. The file is written under a
//! temporary name in the destination directory, closed, fsynced and renamed, and the directory
//! fsynced: a reader never sees a half-written catalog. A destination ending in `.gz` is
//! gzip-compressed by cfitsio.

use crate::job::realisation_shear;
use crate::row::{MetacalType, ShapeRow, flags};
use fitsio::FitsFile;
use fitsio::hdu::FitsHdu;
use fitsio::tables::{ColumnDataType, ColumnDescription, ConcreteColumnDescription};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Catalog format version (`CATVERS`).
pub const CATALOG_VERSION: i64 = 1;
/// Rows buffered before a chunk is written.
pub const CHUNK_ROWS: usize = 8192;
/// Name of the table extension.
pub const EXTNAME: &str = "SHAPES";

/// Errors writing a catalog; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum CatalogError {
    /// cfitsio failed.
    #[error("{path}: {what}: {message}")]
    Fits {
        /// The file being written.
        path: PathBuf,
        /// What was being done.
        what: String,
        /// cfitsio's message.
        message: String,
    },
    /// A filesystem operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The metadata cannot be written (e.g. a variant name that is not printable ASCII).
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// What the header says about the campaign.
#[derive(Clone, Debug, PartialEq)]
pub struct CatalogMeta {
    /// Campaign name (`CAMPAIGN`).
    pub campaign: String,
    /// Campaign seed (`SEED`).
    pub seed: u64,
    /// Metacal shear step (`MCALSTEP`).
    pub shear_step: f64,
    /// `simulation` or `meds` (`SOURCE`).
    pub source: String,
    /// Variant names and applied shear magnitudes, by variant index (`VNAMEk`, `VSHEARk`).
    pub variants: Vec<(String, f64)>,
}

/// Element type of a column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// float64 (`D`).
    F64,
    /// int64 (`K`).
    I64,
    /// int32 (`J`).
    I32,
    /// int16 (`I`).
    I16,
    /// uint8 (`B`).
    U8,
}

impl Kind {
    /// Bytes of one element in the FITS table.
    pub fn bytes(self) -> usize {
        match self {
            Kind::F64 | Kind::I64 => 8,
            Kind::I32 => 4,
            Kind::I16 => 2,
            Kind::U8 => 1,
        }
    }
}

/// Bytes of one catalog row (`NAXIS1` of the FITS table): one object in one shear
/// realisation and variant, its five metacal types side by side.
pub fn row_bytes() -> usize {
    columns().iter().map(|c| c.repeat * c.kind.bytes()).sum()
}

type Getter = Box<dyn Fn(&ShapeRow, &CatalogMeta, &mut Vec<f64>) + Send + Sync>;

/// One catalog column: name, type, unit, description and how to fill it from a row.
pub struct Column {
    /// Column name (`TTYPEn`).
    pub name: String,
    /// Element type.
    pub kind: Kind,
    /// Elements per row (1 for scalars).
    pub repeat: usize,
    /// Unit (`TUNITn`, FITS spelling), empty when dimensionless.
    pub unit: &'static str,
    /// One-line description (the `TTYPEn` comment).
    pub doc: String,
    get: Getter,
}

impl Column {
    /// Appends this column's `repeat` values for `row` to `out` (integers exactly as f64).
    pub fn values(&self, row: &ShapeRow, meta: &CatalogMeta, out: &mut Vec<f64>) {
        (self.get)(row, meta, out)
    }
}

fn col(
    name: impl Into<String>,
    kind: Kind,
    repeat: usize,
    unit: &'static str,
    doc: impl Into<String>,
    get: impl Fn(&ShapeRow, &CatalogMeta, &mut Vec<f64>) + Send + Sync + 'static,
) -> Column {
    Column {
        name: name.into(),
        kind,
        repeat,
        unit,
        doc: doc.into(),
        get: Box::new(get),
    }
}

/// The catalog's columns, in file order (see the module docs).
pub fn columns() -> Vec<Column> {
    use Kind::*;
    let mut c = vec![
        col(
            "region",
            I64,
            1,
            "",
            "HEALPix nside-512 nested pixel",
            |r, _, o| o.push(r.region as f64),
        ),
        col(
            "realisation",
            I16,
            1,
            "",
            "shear realisation 0..3",
            |r, _, o| o.push(r.realisation as f64),
        ),
        col(
            "object",
            I64,
            1,
            "",
            "object id within the region",
            |r, _, o| o.push(r.object as f64),
        ),
        col(
            "variant",
            I32,
            1,
            "",
            "variant index (VNAMEk)",
            |r, _, o| o.push(r.variant as f64),
        ),
        col(
            "ring_twin",
            U8,
            1,
            "",
            "1: ring twin of object-1",
            |r, _, o| o.push(r.ring_twin as u8 as f64),
        ),
        col("stamp", I32, 1, "pix", "stamp side", |r, _, o| {
            o.push(r.stamp as f64)
        }),
        col(
            "flags",
            I32,
            1,
            "",
            "object flags (OR of types)",
            |r, _, o| o.push(r.flags() as f64),
        ),
        col(
            "mcal_flags",
            I32,
            1,
            "",
            "OR of mcal_flags_{t}",
            |r, _, o| o.push(r.flags() as f64),
        ),
        col("shear", F64, 2, "", "applied shear (g1, g2)", |r, m, o| {
            let g = m.variants.get(r.variant as usize).map(|v| v.1);
            match g {
                Some(g) if g.is_finite() && r.realisation < crate::job::N_REALISATIONS => {
                    let s = realisation_shear(r.realisation, g);
                    o.extend([s.0, s.1]);
                }
                _ => o.extend([f64::NAN; 2]),
            }
        }),
    ];
    for t in MetacalType::ALL {
        let n = t.name();
        let i = t as usize;
        c.push(col(
            format!("mcal_g_{n}"),
            F64,
            2,
            "",
            format!("g (g1, g2), {n}"),
            move |r, _, o| o.extend(r.mcal[i].g),
        ));
        c.push(col(
            format!("mcal_g_cov_{n}"),
            F64,
            4,
            "",
            format!("cov of g, 2x2, {n}"),
            move |r, _, o| {
                let [c11, c12, c22] = r.mcal[i].g_cov;
                o.extend([c11, c12, c12, c22]);
            },
        ));
        type F = fn(&crate::row::ShapeMeasurement) -> f64;
        let scalars: [(&str, &'static str, &str, F); 7] = [
            ("T", "arcsec**2", "pre-PSF T = Irr + Icc", |m| m.t),
            ("T_err", "arcsec**2", "error on T", |m| m.t_err),
            ("s2n", "", "ngmix s2n", |m| m.s2n),
            ("flux", "electron", "flux", |m| m.flux),
            ("flux_err", "electron", "error on the flux", |m| m.flux_err),
            ("psf_T", "arcsec**2", "PSF T", |m| m.psf_t),
            ("n_iter", "", "fit iterations", |m| m.n_iter as f64),
        ];
        for (q, unit, doc, f) in scalars {
            let kind = if q == "n_iter" { I32 } else { F64 };
            c.push(col(
                format!("mcal_{q}_{n}"),
                kind,
                1,
                unit,
                format!("{doc}, {n}"),
                move |r, _, o| o.push(f(&r.mcal[i])),
            ));
            if q == "flux_err" {
                c.push(col(
                    format!("mcal_psf_g_{n}"),
                    F64,
                    2,
                    "",
                    format!("PSF g (g1, g2), {n}"),
                    move |r, _, o| o.extend(r.mcal[i].psf_g),
                ));
            }
        }
        c.push(col(
            format!("mcal_flags_{n}"),
            I32,
            1,
            "",
            format!("flag bits, {n}"),
            move |r, _, o| o.push(r.mcal[i].flags as f64),
        ));
    }
    c.extend([
        col("true_mag", F64, 1, "mag", "true AB magnitude", |r, _, o| {
            o.push(r.truth.mag)
        }),
        col(
            "true_hlr",
            F64,
            1,
            "arcsec",
            "true half-light radius",
            |r, _, o| o.push(r.truth.hlr),
        ),
        col("true_g", F64, 2, "", "intrinsic g (g1, g2)", |r, _, o| {
            o.extend(r.truth.g)
        }),
        col(
            "true_offset",
            F64,
            2,
            "pix",
            "centre offset (row, col)",
            |r, _, o| o.extend(r.truth.offset),
        ),
        col(
            "true_flux",
            F64,
            1,
            "electron",
            "true total flux",
            |r, _, o| o.push(r.truth.flux),
        ),
    ]);
    c
}

static TMP_SEQ: AtomicU64 = AtomicU64::new(0);

/// Streams rows into a FITS catalog; [`finish`](Self::finish) makes it durable and visible.
/// Dropped unfinished, the temporary file is removed and the destination is untouched.
pub struct CatalogWriter {
    dest: PathBuf,
    tmp: PathBuf,
    fits: Option<FitsFile>,
    hdu: FitsHdu,
    columns: Vec<Column>,
    meta: CatalogMeta,
    buf: Vec<ShapeRow>,
    written: usize,
}

impl std::fmt::Debug for CatalogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CatalogWriter")
            .field("dest", &self.dest)
            .field("written", &self.written)
            .finish()
    }
}

fn fits_err(
    path: &Path,
    what: impl Into<String>,
) -> impl FnOnce(fitsio::errors::Error) -> CatalogError {
    let (path, what) = (path.to_owned(), what.into());
    move |e| CatalogError::Fits {
        path,
        what,
        message: e.to_string(),
    }
}

fn check_ascii(path: &Path, s: &str) -> Result<(), CatalogError> {
    if s.chars().all(|c| (' '..='~').contains(&c)) && !s.contains('\'') && s.len() <= 68 {
        Ok(())
    } else {
        Err(CatalogError::Invalid {
            path: path.to_owned(),
            message: format!(
                "header value {s:?} must be printable ASCII without quotes, ≤ 68 characters"
            ),
        })
    }
}

fn write_meta(
    f: &mut FitsFile,
    hdu: &FitsHdu,
    path: &Path,
    meta: &CatalogMeta,
) -> Result<(), CatalogError> {
    macro_rules! key {
        ($name:expr, $val:expr) => {
            hdu.write_key(f, &$name, $val)
                .map_err(fits_err(path, format!("keyword {}", $name)))?
        };
    }
    check_ascii(path, &meta.campaign)?;
    check_ascii(path, &meta.source)?;
    let creator = format!("shearfarm {}", env!("CARGO_PKG_VERSION"));
    key!(
        "CREATOR",
        (creator.as_str(), "program that wrote the catalog")
    );
    key!(
        "CATVERS",
        (CATALOG_VERSION, "shearfarm catalog format version")
    );
    key!("CAMPAIGN", (meta.campaign.as_str(), "campaign name"));
    key!(
        "SOURCE",
        (meta.source.as_str(), "objects from: simulation or meds")
    );
    key!(
        "SEED",
        (
            meta.seed.to_string().as_str(),
            "campaign seed (u64, decimal)"
        )
    );
    // FITS has no NaN keyword values: unknown numbers are left out.
    if meta.shear_step.is_finite() {
        key!(
            "MCALSTEP",
            (meta.shear_step, "metacal shear step (1p/1m/2p/2m)")
        );
    }
    key!(
        "NVARIANT",
        (meta.variants.len() as i64, "number of variants")
    );
    for (k, (name, shear)) in meta.variants.iter().enumerate() {
        check_ascii(path, name)?;
        key!(
            format!("VNAME{k}"),
            (name.as_str(), "name of variant (column variant)")
        );
        if shear.is_finite() {
            key!(
                format!("VSHEAR{k}"),
                (*shear, "applied shear magnitude |g| of variant")
            );
        }
    }
    for (b, name) in flags::NAMES {
        key!(
            format!("FLAGBIT{}", b.trailing_zeros()),
            (*name, "flag bit name")
        );
    }
    Ok(())
}

impl CatalogWriter {
    /// Creates the temporary file next to `dest` and writes the headers.
    ///
    /// # Errors
    /// [`CatalogError`] naming the file.
    pub fn create(dest: &Path, meta: &CatalogMeta) -> Result<Self, CatalogError> {
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        let name = dest
            .file_name()
            .ok_or_else(|| CatalogError::Invalid {
                path: dest.to_owned(),
                message: "not a file name".into(),
            })?
            .to_string_lossy()
            .into_owned();
        // The temporary keeps the destination's suffix so that `.gz` compresses the same way.
        let seq = TMP_SEQ.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".tmp-{}-{seq}-{name}", std::process::id()));
        let _ = std::fs::remove_file(&tmp);
        let mut f = FitsFile::create(&tmp)
            .open()
            .map_err(fits_err(&tmp, "create"))?;
        let w = |f: &mut FitsFile| -> Result<FitsHdu, CatalogError> {
            let primary = f.primary_hdu().map_err(fits_err(&tmp, "primary HDU"))?;
            write_meta(f, &primary, &tmp, meta)?;
            let columns = columns();
            let descs: Vec<ConcreteColumnDescription> = columns
                .iter()
                .map(|c| {
                    let typ = match c.kind {
                        Kind::F64 => ColumnDataType::Double,
                        Kind::I64 => ColumnDataType::LongLong,
                        Kind::I32 => ColumnDataType::Int,
                        Kind::I16 => ColumnDataType::Short,
                        Kind::U8 => ColumnDataType::Byte,
                    };
                    ColumnDescription::new(c.name.as_str())
                        .with_type(typ)
                        .that_repeats(c.repeat)
                        .create()
                        .map_err(fits_err(&tmp, format!("column {}", c.name)))
                })
                .collect::<Result<_, _>>()?;
            let hdu = f
                .create_table(EXTNAME, &descs)
                .map_err(fits_err(&tmp, "create table"))?;
            for (i, c) in columns.iter().enumerate() {
                let n = i + 1;
                // Re-writing TTYPEn through cfitsio's update call adds the description.
                update_comment(f, &tmp, &format!("TTYPE{n}"), &c.doc)?;
                if !c.unit.is_empty() {
                    hdu.write_key(f, &format!("TUNIT{n}"), (c.unit, "unit"))
                        .map_err(fits_err(&tmp, format!("TUNIT{n}")))?;
                }
                if c.repeat == 4 {
                    hdu.write_key(f, &format!("TDIM{n}"), ("(2,2)", "2x2 matrix"))
                        .map_err(fits_err(&tmp, format!("TDIM{n}")))?;
                }
            }
            write_meta(f, &hdu, &tmp, meta)?;
            Ok(hdu)
        };
        let hdu = match w(&mut f) {
            Ok(h) => h,
            Err(e) => {
                drop(f);
                let _ = std::fs::remove_file(&tmp);
                return Err(e);
            }
        };
        Ok(Self {
            dest: dest.to_owned(),
            tmp,
            fits: Some(f),
            hdu,
            columns: columns(),
            meta: meta.clone(),
            buf: Vec::with_capacity(CHUNK_ROWS),
            written: 0,
        })
    }

    /// Adds one row (written when the chunk is full).
    ///
    /// # Errors
    /// [`CatalogError`] when writing a full chunk fails.
    pub fn push(&mut self, row: &ShapeRow) -> Result<(), CatalogError> {
        self.buf.push(*row);
        if self.buf.len() >= CHUNK_ROWS {
            self.flush_chunk()?;
        }
        Ok(())
    }

    /// Rows pushed so far.
    pub fn count(&self) -> u64 {
        (self.written + self.buf.len()) as u64
    }

    fn flush_chunk(&mut self) -> Result<(), CatalogError> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let f = self.fits.as_mut().expect("open until finish");
        let n = self.buf.len();
        let mut vals = Vec::with_capacity(n * 4);
        for c in &self.columns {
            vals.clear();
            for r in &self.buf {
                c.values(r, &self.meta, &mut vals);
            }
            debug_assert_eq!(vals.len(), n * c.repeat);
            // fitsio's write_col_range writes `range.len()` elements starting at the first
            // element of row `range.start`, continuing into the following rows: for a vector
            // column the range therefore spans n × repeat elements.
            let range = self.written..self.written + n * c.repeat;
            let e = fits_err(&self.tmp, format!("writing column {}", c.name));
            let r = match c.kind {
                Kind::F64 => self.hdu.write_col_range(f, c.name.as_str(), &vals, &range),
                Kind::I64 => {
                    let v: Vec<i64> = vals.iter().map(|&x| x as i64).collect();
                    self.hdu.write_col_range(f, c.name.as_str(), &v, &range)
                }
                Kind::I32 => {
                    let v: Vec<i32> = vals.iter().map(|&x| x as i32).collect();
                    self.hdu.write_col_range(f, c.name.as_str(), &v, &range)
                }
                Kind::I16 => {
                    let v: Vec<i16> = vals.iter().map(|&x| x as i16).collect();
                    self.hdu.write_col_range(f, c.name.as_str(), &v, &range)
                }
                Kind::U8 => {
                    let v: Vec<u8> = vals.iter().map(|&x| x as u8).collect();
                    self.hdu.write_col_range(f, c.name.as_str(), &v, &range)
                }
            };
            r.map_err(e)?;
        }
        self.written += n;
        self.buf.clear();
        Ok(())
    }

    /// Writes the last chunk, closes, fsyncs and renames the file into place; returns the
    /// number of rows.
    ///
    /// # Errors
    /// [`CatalogError`] naming the file; the destination is then untouched.
    pub fn finish(mut self) -> Result<u64, CatalogError> {
        self.flush_chunk()?;
        let rows = self.written as u64;
        let f = self.fits.take().expect("open until finish");
        drop(f); // closes: cfitsio writes the header's NAXIS2 and pads the last block
        let io = |p: &Path| {
            let p = p.to_owned();
            move |source| CatalogError::Io { path: p, source }
        };
        std::fs::File::open(&self.tmp)
            .and_then(|f| f.sync_all())
            .map_err(io(&self.tmp))?;
        std::fs::rename(&self.tmp, &self.dest).map_err(io(&self.dest))?;
        if let Some(dir) = self.dest.parent().filter(|p| !p.as_os_str().is_empty()) {
            // Directory fsync makes the rename durable (best effort where unsupported).
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(rows)
    }
}

impl Drop for CatalogWriter {
    fn drop(&mut self) {
        if let Some(f) = self.fits.take() {
            drop(f);
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Sets the comment of an existing keyword (cfitsio `ffmcom`).
fn update_comment(
    f: &mut FitsFile,
    path: &Path,
    key: &str,
    comment: &str,
) -> Result<(), CatalogError> {
    let k = std::ffi::CString::new(key).expect("keyword has no NUL");
    let c = std::ffi::CString::new(comment).map_err(|_| CatalogError::Invalid {
        path: path.to_owned(),
        message: format!("comment of {key} contains NUL"),
    })?;
    let mut status = 0;
    // SAFETY: the pointer is the open file's, valid for the call; the strings are NUL-terminated
    // and outlive it; the table HDU created last is the current HDU.
    unsafe {
        fitsio::sys::ffmcom(f.as_raw(), k.as_ptr(), c.as_ptr(), &mut status);
    }
    if status != 0 {
        return Err(CatalogError::Fits {
            path: path.to_owned(),
            what: format!("comment of {key}"),
            message: format!("cfitsio status {status}"),
        });
    }
    Ok(())
}

/// Writes `rows` as a catalog at `dest` (atomically); returns the row count.
///
/// # Errors
/// [`CatalogError`] naming the file.
pub fn write_catalog<'a>(
    dest: &Path,
    meta: &CatalogMeta,
    rows: impl IntoIterator<Item = &'a ShapeRow>,
) -> Result<u64, CatalogError> {
    let mut w = CatalogWriter::create(dest, meta)?;
    for r in rows {
        w.push(r)?;
    }
    w.finish()
}

/// Reads a catalog back into rows (for tests and small files: all rows in memory).
///
/// # Errors
/// [`CatalogError`] naming the file, HDU or column that cannot be read.
pub fn read_catalog(path: &Path) -> Result<Vec<ShapeRow>, CatalogError> {
    let mut f = FitsFile::open(path).map_err(fits_err(path, "open"))?;
    let hdu = f
        .hdu(EXTNAME)
        .map_err(fits_err(path, format!("HDU {EXTNAME}")))?;
    let mut cols = std::collections::HashMap::new();
    for c in columns() {
        let v: Vec<f64> = hdu
            .read_col(&mut f, &c.name)
            .map_err(fits_err(path, format!("HDU {EXTNAME} column {}", c.name)))?;
        cols.insert(c.name.clone(), v);
    }
    let n = cols["region"].len();
    let get = |name: &str, i: usize| cols[name][i];
    let pair = |name: &str, i: usize| [cols[name][2 * i], cols[name][2 * i + 1]];
    let mut rows = Vec::with_capacity(n);
    for i in 0..n {
        let mut mcal = [crate::row::ShapeMeasurement::default(); 5];
        for t in MetacalType::ALL {
            let s = t.name();
            let cov = &cols[&format!("mcal_g_cov_{s}")][4 * i..4 * i + 4];
            mcal[t as usize] = crate::row::ShapeMeasurement {
                g: pair(&format!("mcal_g_{s}"), i),
                g_cov: [cov[0], cov[1], cov[3]],
                t: get(&format!("mcal_T_{s}"), i),
                t_err: get(&format!("mcal_T_err_{s}"), i),
                flux: get(&format!("mcal_flux_{s}"), i),
                flux_err: get(&format!("mcal_flux_err_{s}"), i),
                s2n: get(&format!("mcal_s2n_{s}"), i),
                psf_g: pair(&format!("mcal_psf_g_{s}"), i),
                psf_t: get(&format!("mcal_psf_T_{s}"), i),
                n_iter: get(&format!("mcal_n_iter_{s}"), i) as u32,
                flags: get(&format!("mcal_flags_{s}"), i) as u32,
            };
        }
        rows.push(ShapeRow {
            region: get("region", i) as u64,
            realisation: get("realisation", i) as u8,
            object: get("object", i) as u32,
            variant: get("variant", i) as u16,
            ring_twin: get("ring_twin", i) != 0.0,
            stamp: get("stamp", i) as u16,
            mcal,
            truth: crate::row::Truth {
                mag: get("true_mag", i),
                hlr: get("true_hlr", i),
                g: pair("true_g", i),
                offset: pair("true_offset", i),
                flux: get("true_flux", i),
            },
        });
    }
    Ok(rows)
}

#[cfg(test)]
#[path = "catalog_tests.rs"]
mod tests;
