//! The MEDS reader: [`MedsFile`].

use super::fits::Fits;
use super::tables::{
    Col, MAX_BOX, ObjectTable, PixHdu, ferr, open_pix_hdu, read_image_info, read_metadata,
    read_object_table,
};
use super::{
    CutoutInfo, CutoutKind, ImageInfo, MedsMetadata, MedsObject, MedsVariant, PsfSource, PsfWeight,
    ReadOptions, flags,
};
use crate::error::Result;
use crate::image::Image;
use crate::jacobian::Jacobian;
use crate::observation::{Observation, PsfObs};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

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

impl MedsFile {
    /// Opens a MEDS file (`.fits`, `.fits.gz`, tile-compressed `.fits.fz`) and reads its
    /// object_data, image_info and metadata tables.
    ///
    /// # Errors
    /// [`Error::File`] if the file cannot be opened, `object_data` or `image_info` is missing,
    /// a required object_data column is missing or unreadable (`id`, `ncutout`, `box_size`,
    /// `start_row`, `cutout_row/col`, `dudrow`, `dudcol`, `dvdrow`, `dvdcol`), or
    /// `image_cutouts` is missing or a `*_cutouts`/`psf` extension is not an image. Paths
    /// containing `[` are refused (cfitsio would parse them as extended filename syntax).
    /// A `.gz` file is decompressed into memory by cfitsio (memory = uncompressed size).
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
        if box_size <= 0
            || box_size > MAX_BOX
            || start_row < 0
            || start_row.saturating_add(npix) > image_len
        {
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
            orig_start_row: g(&o.orig_start_row).map_or(-9999, |x| x.saturating_sub(off as i64)),
            orig_start_col: g(&o.orig_start_col).map_or(-9999, |x| x.saturating_sub(off as i64)),
            cutout_row,
            cutout_col,
            jacobian,
            psf_shape,
            psf_start_row: g(&o.psf_start_row),
            psf_center,
            // A cutout without PSF derivatives (the writer's default value, or none) keeps the
            // cutout's; a singular or non-finite set is treated as absent too.
            psf_derivs: o.psf_derivs.as_ref().and_then(|cols| {
                let v: Vec<f64> = cols.iter().filter_map(|c| c.get(i, j)).collect();
                (v.len() == 4
                    && v.iter()
                        .all(|x| x.is_finite() && *x != super::DEFVAL as f64)
                    && v[0] * v[3] - v[1] * v[2] != 0.0)
                    .then(|| [v[0], v[1], v[2], v[3]])
            }),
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
                    start.saturating_add(n as i64),
                    hdu.len
                ),
            ));
        }
        let mut f = self.fits.lock().unwrap_or_else(|p| p.into_inner());
        f.move_abs(hdu.num)
            .and_then(|_| f.read_pix_f64(start, n))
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
        spans: &mut ObjectSpans,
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
        if start < 0 || start.saturating_add(n as i64) > hdu.len {
            return Ok(Err(flags::PSF_SIZE_MISMATCH));
        }
        let data = self.span_read(spans, 4, hdu, "psf", index, start, n)?;
        let img = Image::from_vec(nr, nc, data)
            .map_err(|e| ferr(&self.path, "psf", Some(index as u64), e.to_string()))?;
        if !img.all_finite() || img.sum() <= 0.0 {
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
        let image_hdu = self.cutout_hdus[0]
            .ok_or_else(|| ferr(&self.path, "image_cutouts", None, "missing HDU"))?;
        let mut obs = Vec::new();
        let mut cutouts = Vec::new();
        let infos: Vec<CutoutInfo> = (first..ncut)
            .map(|icut| self.cutout_info(index, icut))
            .collect::<Result<_>>()?;
        let mut spans = ObjectSpans::new(&infos);
        for mut info in infos {
            if info.flags & (flags::CUTOUT_OUT_OF_RANGE | flags::BAD_JACOBIAN) == 0 {
                let Some(whdu) = weight_hdu else {
                    return Err(ferr(
                        &self.path,
                        "weight_cutouts",
                        Some(index as u64),
                        "missing HDU",
                    ));
                };
                let hdus = [Some(image_hdu), Some(whdu), noise_hdu, bmask_hdu];
                match self.build_obs(index, &info, hdus, &mut spans, opts)? {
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

    /// Reads `n` pixels of cutout kind `slot` (0 image, 1 weight, 2 noise, 3 bmask, 4 psf)
    /// from the object's span when it covers them (one cfitsio read per HDU and object, which
    /// matters for tile-compressed files), else directly.
    #[allow(clippy::too_many_arguments)]
    fn span_read(
        &self,
        spans: &mut ObjectSpans,
        slot: usize,
        hdu: PixHdu,
        name: &str,
        index: usize,
        start: i64,
        n: usize,
    ) -> Result<Vec<f64>> {
        let (s0, len) = spans.range[if slot == 4 { 1 } else { 0 }];
        let end = start.saturating_add(n as i64);
        if len > 0 && start >= s0 && end <= s0 + len && s0 + len <= hdu.len {
            if spans.data[slot].is_none() {
                spans.data[slot] = Some(self.read_pixels(hdu, name, index, s0, len as usize)?);
            }
            if let Some(d) = &spans.data[slot] {
                let off = (start - s0) as usize;
                return Ok(d[off..off + n].to_vec());
            }
        }
        self.read_pixels(hdu, name, index, start, n)
    }

    fn build_obs(
        &self,
        index: usize,
        info: &CutoutInfo,
        hdus: [Option<PixHdu>; 4],
        spans: &mut ObjectSpans,
        opts: &ReadOptions,
    ) -> Result<std::result::Result<Observation, u32>> {
        let b = info.box_size;
        let n = b * b;
        let start = info.start_row;
        for h in hdus.iter().flatten() {
            if start.saturating_add(n as i64) > h.len {
                return Ok(Err(flags::CUTOUT_OUT_OF_RANGE));
            }
        }
        let [Some(image_hdu), Some(weight_hdu), noise_hdu, bmask_hdu] = hdus else {
            return Ok(Err(flags::CUTOUT_OUT_OF_RANGE));
        };
        let image = self.span_read(spans, 0, image_hdu, "image_cutouts", index, start, n)?;
        let weight = self.span_read(spans, 1, weight_hdu, "weight_cutouts", index, start, n)?;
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
                let v = self.span_read(spans, 2, h, "noise_cutouts", index, start, n)?;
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
                // 32-bit integers are exact in f64; `as i64 as u32` keeps the bits of negatives.
                self.span_read(spans, 3, h, "bmask_cutouts", index, start, n)?
                    .into_iter()
                    .map(|x| x as i64 as u32)
                    .collect(),
            ),
            None => None,
        };
        let psf = match &opts.psf {
            PsfSource::FromFile => match self.read_psf_image(index, info, spans)? {
                Ok(img) => {
                    let (r0, c0) = info.psf_center.unwrap_or(img.true_center());
                    let jac = match info.psf_derivs {
                        // dudrow, dudcol, dvdrow, dvdcol.
                        Some([a, b, c, d]) => Jacobian::new(r0, c0, c, d, a, b),
                        None => info.jacobian.with_center(r0, c0),
                    };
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

/// The pixel ranges an object's cutouts (and PSFs) occupy, when they are contiguous as MEDS
/// lays them out, with the pixels read so far (image, weight, noise, bmask, psf).
struct ObjectSpans {
    /// (start, length) for the cutout HDUs and for `psf`; length 0 = not contiguous.
    range: [(i64, i64); 2],
    data: [Option<Vec<f64>>; 5],
}

impl ObjectSpans {
    fn new(infos: &[CutoutInfo]) -> Self {
        let ok =
            |c: &&CutoutInfo| c.flags & (flags::CUTOUT_OUT_OF_RANGE | flags::BAD_JACOBIAN) == 0;
        let contiguous = |parts: Vec<(i64, i64)>| -> (i64, i64) {
            let (Some(s), Some(e)) = (
                parts.iter().map(|p| p.0).min(),
                parts.iter().map(|p| p.0.saturating_add(p.1)).max(),
            ) else {
                return (0, 0);
            };
            let need: i64 = parts.iter().map(|p| p.1).sum();
            if s >= 0 && e - s <= need {
                (s, e - s)
            } else {
                (0, 0)
            }
        };
        let cut = contiguous(
            infos
                .iter()
                .filter(ok)
                .map(|c| (c.start_row, (c.box_size * c.box_size) as i64))
                .collect(),
        );
        let psf = contiguous(
            infos
                .iter()
                .filter(ok)
                .filter_map(|c| match (c.psf_shape, c.psf_start_row) {
                    (Some((r, q)), Some(s)) if r * q > 0 => Some((s, (r * q) as i64)),
                    _ => None,
                })
                .collect(),
        );
        Self {
            range: [cut, psf],
            data: Default::default(),
        }
    }
}
