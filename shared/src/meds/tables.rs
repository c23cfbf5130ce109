//! Loading the object_data, image_info and metadata tables, and locating pixel HDUs.

use super::fits::{Column, Fits};
use super::{ImageInfo, MedsMetadata, MetaValue};
use crate::error::{Error, Result};
use std::os::raw::c_int;
use std::path::Path;

/// Largest stamp side (pixels) accepted for cutouts and PSFs; larger values are corrupt data.
pub(crate) const MAX_BOX: i64 = 2048;

/// A per-object or per-cutout column: `repeat` values per row (1 = one value per object,
/// broadcast to every cutout).
#[derive(Clone, Debug)]
pub(super) struct Col<T> {
    data: Vec<T>,
    repeat: usize,
}

impl<T: Copy> Col<T> {
    pub(super) fn get(&self, i: usize, j: usize) -> Option<T> {
        if self.repeat == 1 {
            self.data.get(i).copied()
        } else if j < self.repeat {
            self.data.get(i * self.repeat + j).copied()
        } else {
            None
        }
    }
}

/// object_data, column by column.
#[derive(Debug)]
pub(super) struct ObjectTable {
    pub(super) n: usize,
    /// Cutout slots per object (repeat of `start_row`).
    pub(super) nmax: usize,
    pub(super) id: Col<i64>,
    pub(super) ncutout: Col<i64>,
    pub(super) box_size: Col<i64>,
    pub(super) ra: Option<Col<f64>>,
    pub(super) dec: Option<Col<f64>>,
    pub(super) number: Option<Col<i64>>,
    pub(super) file_id: Option<Col<i64>>,
    pub(super) start_row: Col<i64>,
    pub(super) orig_row: Option<Col<f64>>,
    pub(super) orig_col: Option<Col<f64>>,
    pub(super) orig_start_row: Option<Col<i64>>,
    pub(super) orig_start_col: Option<Col<i64>>,
    pub(super) cutout_row: Col<f64>,
    pub(super) cutout_col: Col<f64>,
    pub(super) dudrow: Col<f64>,
    pub(super) dudcol: Col<f64>,
    pub(super) dvdrow: Col<f64>,
    pub(super) dvdcol: Col<f64>,
    pub(super) psf_row_size: Option<Col<i64>>,
    pub(super) psf_col_size: Option<Col<i64>>,
    pub(super) psf_box_size: Option<Col<i64>>,
    pub(super) psf_start_row: Option<Col<i64>>,
    pub(super) psf_cutout_row: Option<Col<f64>>,
    pub(super) psf_cutout_col: Option<Col<f64>>,
    /// The PSF stamp's own pixel → sky derivatives (dudrow, dudcol, dvdrow, dvdcol): written
    /// only for PSFs not on their cutout's pixel grid (oversampled PSF images).
    pub(super) psf_derivs: Option<[Col<f64>; 4]>,
    pub(super) sca: Option<Col<i64>>,
    pub(super) dither: Option<Col<i64>>,
}

/// A 1-d image HDU: its 1-offset number and length in pixels.
#[derive(Clone, Copy, Debug)]
pub(super) struct PixHdu {
    pub(super) num: c_int,
    pub(super) len: i64,
}

/// Error helper: file + HDU + row.
pub(super) fn ferr(path: &Path, hdu: &str, row: Option<u64>, message: impl Into<String>) -> Error {
    Error::File {
        path: path.to_path_buf(),
        hdu: (!hdu.is_empty()).then(|| hdu.to_string()),
        row,
        message: message.into(),
    }
}

/// Reads table columns of the current HDU, turning cfitsio errors into [`Error::File`].
struct TableReader<'a> {
    fits: &'a mut Fits,
    path: &'a Path,
    hdu: &'a str,
    nrows: i64,
}

impl TableReader<'_> {
    fn column(&mut self, name: &str) -> Result<Option<Column>> {
        self.fits
            .column(name)
            .map_err(|m| ferr(self.path, self.hdu, None, format!("column `{name}`: {m}")))
    }

    fn opt_i64(&mut self, name: &str) -> Result<Option<Col<i64>>> {
        let Some(c) = self.column(name)? else {
            return Ok(None);
        };
        let data = self
            .fits
            .read_col_i64(&c, self.nrows)
            .map_err(|m| ferr(self.path, self.hdu, None, format!("column `{name}`: {m}")))?;
        Ok(Some(Col {
            data,
            repeat: c.repeat.max(1) as usize,
        }))
    }

    fn opt_f64(&mut self, name: &str) -> Result<Option<Col<f64>>> {
        let Some(c) = self.column(name)? else {
            return Ok(None);
        };
        let data = self
            .fits
            .read_col_f64(&c, self.nrows)
            .map_err(|m| ferr(self.path, self.hdu, None, format!("column `{name}`: {m}")))?;
        Ok(Some(Col {
            data,
            repeat: c.repeat.max(1) as usize,
        }))
    }

    fn opt_str(&mut self, name: &str) -> Result<Option<Vec<String>>> {
        let Some(c) = self.column(name)? else {
            return Ok(None);
        };
        if !c.is_string() {
            return Ok(None);
        }
        self.fits
            .read_col_str(&c, self.nrows)
            .map(Some)
            .map_err(|m| ferr(self.path, self.hdu, None, format!("column `{name}`: {m}")))
    }

    fn req_i64(&mut self, name: &str) -> Result<Col<i64>> {
        self.opt_i64(name)?.ok_or_else(|| {
            ferr(
                self.path,
                self.hdu,
                None,
                format!("missing column `{name}`"),
            )
        })
    }

    fn req_f64(&mut self, name: &str) -> Result<Col<f64>> {
        self.opt_f64(name)?.ok_or_else(|| {
            ferr(
                self.path,
                self.hdu,
                None,
                format!("missing column `{name}`"),
            )
        })
    }
}

/// Moves to table `name`; `Ok(None)` if absent, `Err` if it is not a binary table.
pub(super) fn open_table(fits: &mut Fits, path: &Path, name: &str) -> Result<Option<i64>> {
    let found = fits.move_to(name).map_err(|m| ferr(path, name, None, m))?;
    if !found {
        return Ok(None);
    }
    let t = fits.hdu_type().map_err(|m| ferr(path, name, None, m))?;
    if t != 2 {
        return Err(ferr(path, name, None, "is not a binary table"));
    }
    fits.nrows()
        .map(Some)
        .map_err(|m| ferr(path, name, None, m))
}

pub(super) fn open_pix_hdu(fits: &mut Fits, path: &Path, name: &str) -> Result<Option<PixHdu>> {
    let found = fits.move_to(name).map_err(|m| ferr(path, name, None, m))?;
    if !found {
        return Ok(None);
    }
    let t = fits.hdu_type().map_err(|m| ferr(path, name, None, m))?;
    if t != 0 {
        return Err(ferr(path, name, None, "is a table, expected a 1-d image"));
    }
    let (len, _bitpix) = fits.image_len().map_err(|m| ferr(path, name, None, m))?;
    Ok(Some(PixHdu {
        num: fits.hdu_num(),
        len,
    }))
}

pub(super) fn read_object_table(fits: &mut Fits, path: &Path) -> Result<ObjectTable> {
    let hdu = "object_data";
    let nrows = open_table(fits, path, hdu)?
        .ok_or_else(|| ferr(path, hdu, None, "missing HDU (not a MEDS file?)"))?;
    let mut t = TableReader {
        fits,
        path,
        hdu,
        nrows,
    };
    let start_row = t.req_i64("start_row")?;
    let ot = ObjectTable {
        n: nrows as usize,
        nmax: start_row.repeat,
        id: t.req_i64("id")?,
        ncutout: t.req_i64("ncutout")?,
        box_size: t.req_i64("box_size")?,
        ra: t.opt_f64("ra")?,
        dec: t.opt_f64("dec")?,
        number: t.opt_i64("number")?,
        file_id: t.opt_i64("file_id")?,
        start_row,
        orig_row: t.opt_f64("orig_row")?,
        orig_col: t.opt_f64("orig_col")?,
        orig_start_row: t.opt_i64("orig_start_row")?,
        orig_start_col: t.opt_i64("orig_start_col")?,
        cutout_row: t.req_f64("cutout_row")?,
        cutout_col: t.req_f64("cutout_col")?,
        dudrow: t.req_f64("dudrow")?,
        dudcol: t.req_f64("dudcol")?,
        dvdrow: t.req_f64("dvdrow")?,
        dvdcol: t.req_f64("dvdcol")?,
        psf_row_size: t.opt_i64("psf_row_size")?,
        psf_col_size: t.opt_i64("psf_col_size")?,
        psf_box_size: t.opt_i64("psf_box_size")?,
        psf_start_row: t.opt_i64("psf_start_row")?,
        psf_cutout_row: t.opt_f64("psf_cutout_row")?,
        psf_cutout_col: t.opt_f64("psf_cutout_col")?,
        psf_derivs: match (
            t.opt_f64("psf_dudrow")?,
            t.opt_f64("psf_dudcol")?,
            t.opt_f64("psf_dvdrow")?,
            t.opt_f64("psf_dvdcol")?,
        ) {
            (Some(a), Some(b), Some(c), Some(d)) => Some([a, b, c, d]),
            _ => None,
        },
        sca: t.opt_i64("sca")?,
        dither: t.opt_i64("dither")?,
    };
    Ok(ot)
}

pub(super) fn read_image_info(fits: &mut Fits, path: &Path) -> Result<Vec<ImageInfo>> {
    let hdu = "image_info";
    let nrows = open_table(fits, path, hdu)?.ok_or_else(|| ferr(path, hdu, None, "missing HDU"))?;
    let mut t = TableReader {
        fits,
        path,
        hdu,
        nrows,
    };
    let n = nrows as usize;
    let image_path = t.opt_str("image_path")?;
    let ext_str = t.opt_str("image_ext")?;
    let ext_num = if ext_str.is_none() {
        t.opt_i64("image_ext")?
    } else {
        None
    };
    let image_id = match t.column("image_id")? {
        Some(c) if !c.is_string() => t.opt_i64("image_id")?,
        _ => None,
    };
    let image_flags = t.opt_i64("image_flags")?;
    let magzp = t.opt_f64("magzp")?;
    let scale = t.opt_f64("scale")?;
    let position_offset = t.opt_f64("position_offset")?;
    let d = ImageInfo::default();
    Ok((0..n)
        .map(|i| ImageInfo {
            image_path: image_path
                .as_ref()
                .and_then(|v| v.get(i).cloned())
                .unwrap_or_default(),
            image_ext: match (&ext_str, &ext_num) {
                (Some(v), _) => v.get(i).cloned().unwrap_or_default(),
                (None, Some(c)) => c.get(i, 0).map(|x| x.to_string()).unwrap_or_default(),
                _ => String::new(),
            },
            image_id: image_id
                .as_ref()
                .and_then(|c| c.get(i, 0))
                .unwrap_or(d.image_id),
            image_flags: image_flags
                .as_ref()
                .and_then(|c| c.get(i, 0))
                .unwrap_or(d.image_flags),
            magzp: magzp.as_ref().and_then(|c| c.get(i, 0)).unwrap_or(d.magzp),
            scale: scale.as_ref().and_then(|c| c.get(i, 0)).unwrap_or(d.scale),
            position_offset: position_offset
                .as_ref()
                .and_then(|c| c.get(i, 0))
                .unwrap_or(d.position_offset),
        })
        .collect())
}

/// Reads row 0 of `metadata` (absent HDU → empty metadata; the Python reader would fail).
pub(super) fn read_metadata(fits: &mut Fits, path: &Path) -> Result<MedsMetadata> {
    let hdu = "metadata";
    let Some(nrows) = open_table(fits, path, hdu)? else {
        return Ok(MedsMetadata::default());
    };
    let mut meta = MedsMetadata::default();
    if nrows == 0 {
        return Ok(meta);
    }
    let names = fits.column_names().map_err(|m| ferr(path, hdu, None, m))?;
    let mut t = TableReader {
        fits,
        path,
        hdu,
        nrows: 1,
    };
    for name in names {
        let Some(c) = t.column(&name)? else { continue };
        let value = if c.is_string() {
            t.opt_str(&name)?
                .and_then(|v| v.into_iter().next())
                .map(MetaValue::Str)
        } else if matches!(
            c.typecode.abs(),
            11 | 14 | 21 | 31 | 41 | 81 | 20 | 30 | 40 | 80
        ) {
            t.opt_i64(&name)?
                .and_then(|c| c.get(0, 0))
                .map(MetaValue::Int)
        } else {
            t.opt_f64(&name)?
                .and_then(|c| c.get(0, 0))
                .map(MetaValue::Float)
        };
        if let Some(v) = value {
            meta.values.insert(name.to_ascii_lowercase(), v);
        }
    }
    Ok(meta)
}
