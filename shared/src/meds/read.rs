//! The MEDS reader: [`MedsFile`].

use super::fits::{Column, Fits};
use super::{
    CutoutInfo, CutoutKind, ImageInfo, MedsMetadata, MedsObject, MedsVariant, MetaValue, PsfSource,
    PsfWeight, ReadOptions, flags,
};
use crate::error::{Error, Result};
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::observation::{Observation, PsfObs};
use std::os::raw::c_int;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Largest stamp side (pixels) accepted for cutouts and PSFs; larger values are corrupt data.
pub(crate) const MAX_BOX: i64 = 4096;

/// A per-object or per-cutout column: `repeat` values per row (1 = one value per object,
/// broadcast to every cutout).
#[derive(Clone, Debug)]
struct Col<T> {
    data: Vec<T>,
    repeat: usize,
}

impl<T: Copy> Col<T> {
    fn get(&self, i: usize, j: usize) -> Option<T> {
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
struct ObjectTable {
    n: usize,
    /// Cutout slots per object (repeat of `start_row`).
    nmax: usize,
    id: Col<i64>,
    ncutout: Col<i64>,
    box_size: Col<i64>,
    ra: Option<Col<f64>>,
    dec: Option<Col<f64>>,
    number: Option<Col<i64>>,
    file_id: Option<Col<i64>>,
    start_row: Col<i64>,
    orig_row: Option<Col<f64>>,
    orig_col: Option<Col<f64>>,
    orig_start_row: Option<Col<i64>>,
    orig_start_col: Option<Col<i64>>,
    cutout_row: Col<f64>,
    cutout_col: Col<f64>,
    dudrow: Col<f64>,
    dudcol: Col<f64>,
    dvdrow: Col<f64>,
    dvdcol: Col<f64>,
    psf_row_size: Option<Col<i64>>,
    psf_col_size: Option<Col<i64>>,
    psf_box_size: Option<Col<i64>>,
    psf_start_row: Option<Col<i64>>,
    psf_cutout_row: Option<Col<f64>>,
    psf_cutout_col: Option<Col<f64>>,
    sca: Option<Col<i64>>,
    dither: Option<Col<i64>>,
}

/// A 1-d image HDU: its 1-offset number and length in pixels.
#[derive(Clone, Copy, Debug)]
struct PixHdu {
    num: c_int,
    len: i64,
}

/// An open MEDS file. `Send + Sync`: the cfitsio handle sits behind a mutex, so concurrent
/// `read_object` calls are safe (and serialised on the I/O; decoding runs in parallel).
pub struct MedsFile {
    path: PathBuf,
    fits: Mutex<Fits>,
    variant: MedsVariant,
    objects: ObjectTable,
    image_info: Vec<ImageInfo>,
    metadata: MedsMetadata,
    /// Indexed like [`CutoutKind::ALL`].
    cutout_hdus: [Option<PixHdu>; 6],
    psf_hdu: Option<PixHdu>,
}

impl std::fmt::Debug for MedsFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MedsFile")
            .field("path", &self.path)
            .field("variant", &self.variant)
            .field("n_objects", &self.objects.n)
            .finish_non_exhaustive()
    }
}

fn kind_slot(kind: CutoutKind) -> usize {
    CutoutKind::ALL.iter().position(|k| *k == kind).unwrap_or(0)
}

/// Error helper: file + HDU + row.
fn ferr(path: &Path, hdu: &str, row: Option<u64>, message: impl Into<String>) -> Error {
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
fn open_table(fits: &mut Fits, path: &Path, name: &str) -> Result<Option<i64>> {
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

fn open_pix_hdu(fits: &mut Fits, path: &Path, name: &str) -> Result<Option<PixHdu>> {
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

fn read_object_table(fits: &mut Fits, path: &Path) -> Result<ObjectTable> {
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
        sca: t.opt_i64("sca")?,
        dither: t.opt_i64("dither")?,
    };
    Ok(ot)
}

fn read_image_info(fits: &mut Fits, path: &Path) -> Result<Vec<ImageInfo>> {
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
fn read_metadata(fits: &mut Fits, path: &Path) -> Result<MedsMetadata> {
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

impl MedsFile {
    /// Opens a MEDS file (`.fits`, `.fits.gz`, tile-compressed `.fits.fz`) and reads its
    /// object_data, image_info and metadata tables.
    ///
    /// # Errors
    /// [`Error::File`] if the file cannot be opened, `object_data` or `image_info` is missing,
    /// a required object_data column is missing or unreadable (`id`, `ncutout`, `box_size`,
    /// `start_row`, `cutout_row/col`, `dudrow`, `dudcol`, `dvdrow`, `dvdcol`), or
    /// `image_cutouts` is missing or a `*_cutouts`/`psf` extension is not an image.
    pub fn open(path: &Path) -> Result<MedsFile> {
        let mut fits = Fits::open(path).map_err(|m| ferr(path, "", None, m))?;
        let objects = read_object_table(&mut fits, path)?;
        let image_info = read_image_info(&mut fits, path)?;
        let metadata = read_metadata(&mut fits, path)?;
        let mut cutout_hdus = [None; 6];
        for (slot, kind) in CutoutKind::ALL.iter().enumerate() {
            cutout_hdus[slot] = open_pix_hdu(&mut fits, path, kind.extname())?;
        }
        if cutout_hdus[0].is_none() {
            return Err(ferr(path, "image_cutouts", None, "missing HDU"));
        }
        let psf_hdu = open_pix_hdu(&mut fits, path, "psf")?;
        let variant = if objects.sca.is_some() && objects.dither.is_some() {
            MedsVariant::RomanImsim
        } else {
            MedsVariant::Standard
        };
        Ok(MedsFile {
            path: path.to_path_buf(),
            fits: Mutex::new(fits),
            variant,
            objects,
            image_info,
            metadata,
            cutout_hdus,
            psf_hdu,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of objects (rows of object_data).
    pub fn n_objects(&self) -> usize {
        self.objects.n
    }

    /// The object_data `id` of object `index` (−1 if `index` is out of range).
    pub fn id(&self, index: usize) -> i64 {
        self.objects.id.get(index, 0).unwrap_or(-1)
    }

    /// The object_data `number` (SExtractor number; roman_imsim: truth row), if present.
    pub fn number(&self, index: usize) -> Option<i64> {
        self.objects.number.as_ref()?.get(index, 0)
    }

    /// (ra, dec) in degrees, if the columns exist.
    pub fn ra_dec(&self, index: usize) -> Option<(f64, f64)> {
        Some((
            self.objects.ra.as_ref()?.get(index, 0)?,
            self.objects.dec.as_ref()?.get(index, 0)?,
        ))
    }

    /// The object's `box_size` in pixels (0 if out of range or negative).
    pub fn box_size(&self, index: usize) -> usize {
        self.objects
            .box_size
            .get(index, 0)
            .unwrap_or(0)
            .clamp(0, MAX_BOX) as usize
    }

    /// The object_data `ncutout` (coadd included), clipped to `0..=` the cutout slots.
    pub fn ncutout(&self, index: usize) -> usize {
        self.objects
            .ncutout
            .get(index, 0)
            .unwrap_or(0)
            .clamp(0, self.objects.nmax as i64) as usize
    }

    /// Cutout slots per object in object_data (`NMAX`).
    pub fn max_cutouts(&self) -> usize {
        self.objects.nmax
    }

    /// Standard MEDS or roman_imsim.
    pub fn variant(&self) -> MedsVariant {
        self.variant
    }

    /// Row 0 of the `metadata` HDU (empty if the file has none).
    pub fn metadata(&self) -> &MedsMetadata {
        &self.metadata
    }

    /// The `image_info` rows.
    pub fn image_info(&self) -> &[ImageInfo] {
        &self.image_info
    }

    /// Whether the file has the `kind` cutout HDU.
    pub fn has_cutouts(&self, kind: CutoutKind) -> bool {
        self.cutout_hdus[kind_slot(kind)].is_some()
    }

    /// Whether the file has a `psf` HDU.
    pub fn has_psf(&self) -> bool {
        self.psf_hdu.is_some()
    }

    fn check_index(&self, index: usize) -> Result<()> {
        if index >= self.objects.n {
            return Err(ferr(
                &self.path,
                "object_data",
                Some(index as u64),
                format!("object index out of range (file has {})", self.objects.n),
            ));
        }
        Ok(())
    }

    /// What object_data says about cutout `icut` of object `index` (no pixels read).
    /// `flags` holds problems visible from the table alone (range, Jacobian, PSF sizes).
    ///
    /// # Errors
    /// [`Error::File`] if `index` or `icut` is out of range.
    pub fn cutout_info(&self, index: usize, icut: usize) -> Result<CutoutInfo> {
        self.check_index(index)?;
        if icut >= self.objects.nmax {
            return Err(ferr(
                &self.path,
                "object_data",
                Some(index as u64),
                format!("cutout {icut} out of range ({} slots)", self.objects.nmax),
            ));
        }
        let o = &self.objects;
        let (i, j) = (index, icut);
        let f = |c: &Option<Col<f64>>| c.as_ref().and_then(|c| c.get(i, j));
        let g = |c: &Option<Col<i64>>| c.as_ref().and_then(|c| c.get(i, j));
        let roman = self.variant == MedsVariant::RomanImsim;
        let off = if roman { 1.0 } else { 0.0 };
        let mut flags = 0;
        let box_size = o.box_size.get(i, 0).unwrap_or(0);
        let start_row = o.start_row.get(i, j).unwrap_or(-1);
        let npix = box_size.saturating_mul(box_size);
        let image_len = self.cutout_hdus[0].map_or(0, |h| h.len);
        if box_size <= 0 || box_size > MAX_BOX || start_row < 0 || start_row + npix > image_len {
            flags |= flags::CUTOUT_OUT_OF_RANGE;
        }
        let cutout_row = o.cutout_row.get(i, j).unwrap_or(f64::NAN);
        let cutout_col = o.cutout_col.get(i, j).unwrap_or(f64::NAN);
        let jacobian = Jacobian::new(
            cutout_row,
            cutout_col,
            o.dvdrow.get(i, j).unwrap_or(f64::NAN),
            o.dvdcol.get(i, j).unwrap_or(f64::NAN),
            o.dudrow.get(i, j).unwrap_or(f64::NAN),
            o.dudcol.get(i, j).unwrap_or(f64::NAN),
        );
        let jac_ok = [
            jacobian.row0,
            jacobian.col0,
            jacobian.dvdrow,
            jacobian.dvdcol,
            jacobian.dudrow,
            jacobian.dudcol,
        ]
        .iter()
        .all(|x| x.is_finite())
            && jacobian.det() != 0.0;
        if !jac_ok {
            flags |= flags::BAD_JACOBIAN;
        }
        let psf_shape = match (g(&o.psf_row_size), g(&o.psf_col_size), g(&o.psf_box_size)) {
            (Some(r), Some(c), _) => Some((r, c)),
            (_, _, Some(b)) => Some((b, b)),
            _ => None,
        };
        let psf_shape = psf_shape.map(|(r, c)| {
            if r < 0 || c < 0 || r > MAX_BOX || c > MAX_BOX {
                flags |= flags::PSF_SIZE_MISMATCH;
                (0, 0)
            } else {
                (r as usize, c as usize)
            }
        });
        let psf_center = psf_shape.map(|(r, c)| {
            let pr = f(&o.psf_cutout_row).filter(|x| x.is_finite());
            let pc = f(&o.psf_cutout_col).filter(|x| x.is_finite());
            (
                pr.unwrap_or((r as f64 - 1.0) / 2.0),
                pc.unwrap_or((c as f64 - 1.0) / 2.0),
            )
        });
        Ok(CutoutInfo {
            icut,
            file_id: g(&o.file_id).unwrap_or(-1),
            start_row,
            box_size: box_size.clamp(0, MAX_BOX) as usize,
            orig_row: f(&o.orig_row).unwrap_or(f64::NAN) - off,
            orig_col: f(&o.orig_col).unwrap_or(f64::NAN) - off,
            orig_start_row: g(&o.orig_start_row).map_or(-9999, |x| x - off as i64),
            orig_start_col: g(&o.orig_start_col).map_or(-9999, |x| x - off as i64),
            cutout_row,
            cutout_col,
            jacobian,
            psf_shape,
            psf_start_row: g(&o.psf_start_row),
            psf_center,
            sca: g(&o.sca),
            dither: g(&o.dither),
            flags,
            obs_index: None,
        })
    }

    /// Reads `n` pixels at `start` of `hdu` as f64 (range already checked by the caller).
    fn read_pixels(
        &self,
        hdu: PixHdu,
        name: &str,
        row: usize,
        start: i64,
        n: usize,
    ) -> Result<Vec<f64>> {
        if start < 0 || start.saturating_add(n as i64) > hdu.len {
            return Err(ferr(
                &self.path,
                name,
                Some(row as u64),
                format!(
                    "pixels {start}..{} outside the HDU ({} pixels)",
                    start + n as i64,
                    hdu.len
                ),
            ));
        }
        let mut f = self.fits.lock().unwrap_or_else(|p| p.into_inner());
        f.move_abs(hdu.num)
            .and_then(|_| f.read_pix_f64(start, n))
            .map_err(|m| ferr(&self.path, name, Some(row as u64), m))
    }

    fn read_pixels_i32(
        &self,
        hdu: PixHdu,
        name: &str,
        row: usize,
        start: i64,
        n: usize,
    ) -> Result<Vec<i32>> {
        if start < 0 || start.saturating_add(n as i64) > hdu.len {
            return Err(ferr(
                &self.path,
                name,
                Some(row as u64),
                format!(
                    "pixels {start}..{} outside the HDU ({} pixels)",
                    start + n as i64,
                    hdu.len
                ),
            ));
        }
        let mut f = self.fits.lock().unwrap_or_else(|p| p.into_inner());
        f.move_abs(hdu.num)
            .and_then(|_| f.read_pix_i32(start, n))
            .map_err(|m| ferr(&self.path, name, Some(row as u64), m))
    }

    /// One cutout of one object as an image (integer kinds converted to f64).
    ///
    /// # Errors
    /// [`Error::File`] naming the HDU and the object's row if the HDU is absent, the indices
    /// are out of range, the cutout lies outside the HDU, or cfitsio fails.
    pub fn read_cutout(&self, index: usize, icut: usize, kind: CutoutKind) -> Result<Image> {
        let info = self.cutout_info(index, icut)?;
        let name = kind.extname();
        let hdu = self.cutout_hdus[kind_slot(kind)]
            .ok_or_else(|| ferr(&self.path, name, None, "missing HDU"))?;
        let b = info.box_size;
        if b == 0 {
            return Err(ferr(
                &self.path,
                "object_data",
                Some(index as u64),
                "box_size ≤ 0",
            ));
        }
        let data = self.read_pixels(hdu, name, index, info.start_row, b * b)?;
        Image::from_vec(b, b, data)
            .map_err(|e| ferr(&self.path, name, Some(index as u64), e.to_string()))
    }

    /// The PSF image of a cutout from the `psf` HDU, or the flag saying why there is none.
    fn read_psf_image(
        &self,
        index: usize,
        info: &CutoutInfo,
    ) -> Result<std::result::Result<Image, u32>> {
        let Some(hdu) = self.psf_hdu else {
            return Ok(Err(flags::PSF_MISSING));
        };
        let (Some((nr, nc)), Some(start)) = (info.psf_shape, info.psf_start_row) else {
            return Ok(Err(flags::PSF_MISSING));
        };
        if info.flags & flags::PSF_SIZE_MISMATCH != 0 {
            return Ok(Err(flags::PSF_SIZE_MISMATCH));
        }
        if nr == 0 || nc == 0 {
            return Ok(Err(flags::PSF_MISSING));
        }
        let n = nr * nc;
        if start < 0 || start + n as i64 > hdu.len {
            return Ok(Err(flags::PSF_SIZE_MISMATCH));
        }
        let data = self.read_pixels(hdu, "psf", index, start, n)?;
        let img = Image::from_vec(nr, nc, data)
            .map_err(|e| ferr(&self.path, "psf", Some(index as u64), e.to_string()))?;
        if !img.all_finite() || !(img.sum() > 0.0) {
            return Ok(Err(flags::PSF_BAD));
        }
        Ok(Ok(img))
    }

    /// One object's cutouts as observations of one band (see the module docs).
    ///
    /// # Errors
    /// [`Error::File`] naming file, HDU and row when `index` is out of range, the file has no
    /// `weight_cutouts`, or cfitsio fails to read pixels (corrupt or truncated data).
    /// Problems of single cutouts are flags, not errors.
    pub fn read_object(&self, index: usize, opts: &ReadOptions) -> Result<MedsObject> {
        self.check_index(index)?;
        let raw_n = self.objects.ncutout.get(index, 0).unwrap_or(0);
        let mut oflags = 0;
        if raw_n < 0 || raw_n > self.objects.nmax as i64 {
            oflags |= flags::BAD_NCUTOUT;
        }
        let ncut = self.ncutout(index);
        let first = if opts.use_coadd && self.variant == MedsVariant::Standard {
            0
        } else {
            1
        };
        let weight_hdu = self.cutout_hdus[kind_slot(CutoutKind::Weight)];
        let noise_hdu = if opts.use_noise {
            self.cutout_hdus[kind_slot(CutoutKind::Noise)]
        } else {
            None
        };
        let bmask_hdu = self.cutout_hdus[kind_slot(CutoutKind::Bmask)];
        let image_hdu = self.cutout_hdus[0].expect("checked at open");
        let mut obs = Vec::new();
        let mut cutouts = Vec::new();
        for icut in first..ncut {
            let mut info = self.cutout_info(index, icut)?;
            if info.flags & (flags::CUTOUT_OUT_OF_RANGE | flags::BAD_JACOBIAN) == 0 {
                let Some(whdu) = weight_hdu else {
                    return Err(ferr(
                        &self.path,
                        "weight_cutouts",
                        Some(index as u64),
                        "missing HDU",
                    ));
                };
                match self.build_obs(index, &info, image_hdu, whdu, noise_hdu, bmask_hdu, opts)? {
                    Ok(o) => {
                        info.obs_index = Some(obs.len());
                        obs.push(o);
                    }
                    Err(f) => info.flags |= f,
                }
            }
            oflags |= info.flags;
            cutouts.push(info);
        }
        if obs.is_empty() {
            oflags |= flags::NO_CUTOUTS;
        }
        Ok(MedsObject {
            index,
            id: self.id(index),
            obs,
            cutouts,
            flags: oflags,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn build_obs(
        &self,
        index: usize,
        info: &CutoutInfo,
        image_hdu: PixHdu,
        weight_hdu: PixHdu,
        noise_hdu: Option<PixHdu>,
        bmask_hdu: Option<PixHdu>,
        opts: &ReadOptions,
    ) -> Result<std::result::Result<Observation, u32>> {
        let b = info.box_size;
        let n = b * b;
        let start = info.start_row;
        for h in [Some(weight_hdu), noise_hdu, bmask_hdu]
            .into_iter()
            .flatten()
        {
            if start + n as i64 > h.len {
                return Ok(Err(flags::CUTOUT_OUT_OF_RANGE));
            }
        }
        let image = self.read_pixels(image_hdu, "image_cutouts", index, start, n)?;
        let weight = self.read_pixels(weight_hdu, "weight_cutouts", index, start, n)?;
        let mut f = 0;
        if !image.iter().chain(&weight).all(|x| x.is_finite()) {
            f |= flags::NONFINITE_PIXELS;
        }
        if weight.iter().any(|w| *w < 0.0) {
            f |= flags::NEGATIVE_WEIGHT;
        }
        if weight.iter().all(|w| *w == 0.0) {
            f |= flags::ZERO_WEIGHT;
        }
        if f != 0 {
            return Ok(Err(f));
        }
        let noise = match noise_hdu {
            Some(h) => {
                let v = self.read_pixels(h, "noise_cutouts", index, start, n)?;
                if !v.iter().all(|x| x.is_finite()) {
                    return Ok(Err(flags::NONFINITE_PIXELS));
                }
                Some(Image::from_vec(b, b, v).map_err(|e| {
                    ferr(
                        &self.path,
                        "noise_cutouts",
                        Some(index as u64),
                        e.to_string(),
                    )
                })?)
            }
            None => None,
        };
        let bmask = match bmask_hdu {
            Some(h) => Some(
                self.read_pixels_i32(h, "bmask_cutouts", index, start, n)?
                    .into_iter()
                    .map(|x| x as u32)
                    .collect(),
            ),
            None => None,
        };
        let psf = match &opts.psf {
            PsfSource::FromFile => match self.read_psf_image(index, info)? {
                Ok(img) => {
                    let (r0, c0) = info.psf_center.unwrap_or(img.true_center());
                    let jac = info.jacobian.with_center(r0, c0);
                    let w = match opts.psf_weight {
                        PsfWeight::Uniform(w) => w,
                        PsfWeight::NgmixMaxOver1000 => {
                            let s = img.max() / 1000.0;
                            1.0 / (s * s)
                        }
                    };
                    PsfObs::new(img, w, jac)
                }
                Err(f) => return Ok(Err(f)),
            },
            PsfSource::Model(m) => match m(info) {
                Ok(p) => p,
                Err(_) => return Ok(Err(flags::PSF_MODEL_FAILED)),
            },
        };
        let mk = |v: Vec<f64>| Image::from_vec(b, b, v);
        let (Ok(image), Ok(weight)) = (mk(image), mk(weight)) else {
            return Ok(Err(flags::SHAPE_MISMATCH));
        };
        match Observation::try_new(image, weight, noise, bmask, info.jacobian, psf) {
            Ok(o) => Ok(Ok(o)),
            Err(_) => Ok(Err(flags::SHAPE_MISMATCH)),
        }
    }
}
