//! MEDS files (Multi-Epoch Data Structure, esheldon/meds) in and out.
//!
//! A MEDS file holds, for every object, square postage stamps ("cutouts") from every image
//! covering it, plus the local WCS Jacobian of each. This module reads them into the science
//! core's [`Observation`]s and writes the objects a worker rendered as a standard MEDS file.
//!
//! ## Reading
//! ```no_run
//! use shearfarm::meds::{MedsFile, ReadOptions};
//! let m = MedsFile::open("tile.fits.fz".as_ref())?;
//! for i in 0..m.n_objects() {
//!     let obj = m.read_object(i, &ReadOptions::default())?;
//!     // obj.obs: the single-epoch observations (coadd skipped), obj.flags: what was wrong
//! }
//! # Ok::<(), shearfarm::Error>(())
//! ```
//! * [`MedsFile::open`] reads `object_data`, `image_info` and `metadata` into memory and keeps
//!   the file open (behind a mutex: `MedsFile` is `Send + Sync`, reads are serialised).
//!   `.fits`, `.fits.gz` (cfitsio decompresses it into memory) and tile-compressed `.fits.fz`
//!   all work; cfitsio picks the format from the content.
//! * [`MedsFile::read_object`] returns the object's cutouts as one band of observations.
//!   Cutout 0 is the coadd and is skipped unless [`ReadOptions::use_coadd`]. Per-cutout problems
//!   (NaN pixels, all-zero or negative weights, a PSF that is missing or whose size does not fit
//!   the `psf` HDU, a cutout outside its HDU) drop that cutout and set a bit of [`flags`] on it
//!   and on the object; `ncutout = 0` gives an object with no observations and
//!   [`flags::NO_CUTOUTS`]. Errors are reserved for unreadable files, missing required HDUs or
//!   columns and I/O failures, and always name the file, the HDU and the row
//!   ([`Error::File`](crate::Error::File)).
//! * The PSF comes from the file's `psf` HDU ([`PsfSource::FromFile`]; sizes from
//!   `psf_row_size`/`psf_col_size` or `psf_box_size`, centre from `psf_cutout_row/col` or the
//!   stamp's true centre, Jacobian = the cutout's Jacobian re-centred there, as ngmix does,
//!   unless the file has shearfarm's `psf_dudrow`, `psf_dudcol`, `psf_dvdrow`, `psf_dvdcol`
//!   columns, written for PSF images off the cutout's grid such as oversampled ones) or from a
//!   model called per cutout ([`PsfSource::Model`]), e.g. the Roman PSF by SCA.
//!
//! ## API at a glance
//! * [`MedsFile`]: `open(&Path)`, `path()`, `n_objects()`, `id(i)`, `number(i)`, `ra_dec(i)`,
//!   `box_size(i)`, `ncutout(i)` (coadd included), `max_cutouts()`, `variant()`, `metadata()`,
//!   `image_info()`, `has_cutouts(kind)`, `has_psf()`, `cutout_info(i, j)`,
//!   `read_object(i, &ReadOptions) -> MedsObject`, `read_cutout(i, j, CutoutKind) -> Image`.
//! * [`ReadOptions`] `{ use_coadd, psf: PsfSource, psf_weight: PsfWeight, use_noise }`
//!   (`Default`: no coadd, PSF from the file with unit weight, noise image used).
//! * [`MedsObject`] `{ index, id, obs: ObsList, cutouts: Vec<CutoutInfo>, flags }`.
//! * [`write_meds`]`(&Path, &[MedsObjectIn], &WriteOptions)`; [`MedsObjectIn::from_epochs`]
//!   wraps rendered observations; [`CutoutIn::from_obs`] one observation.
//! * Errors: [`Error::File`](crate::Error::File) `{ path, hdu, row, message }`, displayed as
//!   `FILE, HDU `name`, row N: message`.
//!
//! ## Conventions (those of MEDS and ngmix)
//! * every position in [`CutoutInfo`] is **zero-offset** (the centre of the first pixel is 0);
//!   cutouts are row-major `[row][col]`, each `box_size²` pixels from `start_row` in the 1-d
//!   `*_cutouts` HDUs;
//! * the Jacobian of cutout `j` is `Jacobian::new(cutout_row, cutout_col, dvdrow, dvdcol,
//!   dudrow, dudcol)`: its reference pixel is the object centre and
//!   `u = dudrow·Δrow + dudcol·Δcol`, `v = dvdrow·Δrow + dvdcol·Δcol` in arcsec (ngmix's
//!   `Jacobian(row=cutout_row, col=cutout_col, dvdrow=…, dvdcol=…, dudrow=…, dudcol=…)`);
//! * index 0 of every object is the coadd.
//!
//! ## The roman_imsim variant
//! Files written by roman_imsim (Yamamoto et al.; see `meds-psc-roman-imsim.md` §C.5) are
//! recognised by their `sca` and `dither` object_data columns ([`MedsVariant::RomanImsim`]):
//! cutout 0 is an all-zero placeholder and is never read, `orig_row/col` and
//! `orig_start_row/col` are GalSim 1-offset SCA positions and are converted to zero-offset in
//! [`CutoutInfo`] (`cutout_row/col` are differences, already correct), the cutouts are float64
//! (read as any type), and there is no `psf` HDU: use [`PsfSource::Model`], which receives the
//! cutout's `sca`, position and Jacobian.
//!
//! ## Writing
//! [`write_meds`] writes objects given as [`MedsObjectIn`] (cutout 0 first = the coadd slot;
//! [`MedsObjectIn::from_epochs`] puts a zero-weight placeholder there) with `object_data`,
//! `image_info`, `metadata`, `image/weight[/seg/bmask/noise]_cutouts` and `psf`, to a temporary
//! file renamed into place. Pixels are written as float64 by default so the round trip is
//! exact; [`WriteOptions::compress`] tile-compresses the image HDUs losslessly.

pub(crate) mod fits;
mod read;
pub mod region;
mod tables;
mod write;

pub use read::MedsFile;
pub use write::{CutoutIn, DEFVAL, MedsObjectIn, WriteOptions, write_meds};

use crate::Result;
use crate::jacobian::Jacobian;
use crate::observation::{ObsList, PsfObs};
use std::collections::BTreeMap;
use std::sync::Arc;

/// Bits of [`CutoutInfo::flags`] and [`MedsObject::flags`] (the object's is the OR of its
/// cutouts' plus [`NO_CUTOUTS`](flags::NO_CUTOUTS)). Flagged cutouts are not in the ObsList.
pub mod flags {
    /// The object has no usable cutout (`ncutout` = 0, or every cutout was dropped).
    pub const NO_CUTOUTS: u32 = 1 << 0;
    /// `ncutout` is negative or larger than the per-cutout columns; it was clipped.
    pub const BAD_NCUTOUT: u32 = 1 << 1;
    /// Image or weight has a NaN or infinite pixel.
    pub const NONFINITE_PIXELS: u32 = 1 << 2;
    /// Every weight pixel is zero.
    pub const ZERO_WEIGHT: u32 = 1 << 3;
    /// A weight pixel is negative.
    pub const NEGATIVE_WEIGHT: u32 = 1 << 4;
    /// The cutout (`start_row`, `box_size`) does not lie inside the `*_cutouts` HDU, or
    /// `box_size` is not positive.
    pub const CUTOUT_OUT_OF_RANGE: u32 = 1 << 5;
    /// No PSF: no `psf` HDU, or a zero PSF size for this cutout.
    pub const PSF_MISSING: u32 = 1 << 6;
    /// The PSF size columns do not fit the `psf` HDU (or are negative).
    pub const PSF_SIZE_MISMATCH: u32 = 1 << 7;
    /// The PSF image has a non-finite pixel or a non-positive sum.
    pub const PSF_BAD: u32 = 1 << 8;
    /// The PSF model ([`PsfSource::Model`](super::PsfSource::Model)) returned an error.
    pub const PSF_MODEL_FAILED: u32 = 1 << 9;
    /// A Jacobian column is non-finite or the Jacobian is singular.
    pub const BAD_JACOBIAN: u32 = 1 << 10;
    /// Noise or mask shapes disagree with the image (should not happen in a valid file).
    pub const SHAPE_MISMATCH: u32 = 1 << 11;
}

/// Which flavour of MEDS file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MedsVariant {
    /// The esheldon/meds format: zero-offset positions, cutout 0 = coadd.
    Standard,
    /// roman_imsim's files: `sca`/`dither` columns, empty coadd slot, 1-offset `orig_*`.
    RomanImsim,
}

/// A cutout type (a `*_cutouts` HDU).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CutoutKind {
    /// `image_cutouts`.
    Image,
    /// `weight_cutouts` (inverse variance).
    Weight,
    /// `seg_cutouts` (segmentation map, 1-offset object numbers).
    Seg,
    /// `bmask_cutouts` (bit mask).
    Bmask,
    /// `ormask_cutouts`.
    Ormask,
    /// `noise_cutouts` (a noise realisation).
    Noise,
}

impl CutoutKind {
    /// Every kind, in HDU order.
    pub const ALL: [CutoutKind; 6] = [
        CutoutKind::Image,
        CutoutKind::Weight,
        CutoutKind::Seg,
        CutoutKind::Bmask,
        CutoutKind::Ormask,
        CutoutKind::Noise,
    ];

    /// The extension name, e.g. `image_cutouts`.
    pub fn extname(self) -> &'static str {
        match self {
            CutoutKind::Image => "image_cutouts",
            CutoutKind::Weight => "weight_cutouts",
            CutoutKind::Seg => "seg_cutouts",
            CutoutKind::Bmask => "bmask_cutouts",
            CutoutKind::Ormask => "ormask_cutouts",
            CutoutKind::Noise => "noise_cutouts",
        }
    }
}

/// A value of the `metadata` table (first row).
#[derive(Clone, Debug, PartialEq)]
pub enum MetaValue {
    /// An integer column.
    Int(i64),
    /// A floating-point column.
    Float(f64),
    /// A string column.
    Str(String),
}

/// What the `metadata` HDU says: the columns of its first row, by lower-case name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MedsMetadata {
    /// Column name (lower case) → value of row 0.
    pub values: BTreeMap<String, MetaValue>,
}

impl MedsMetadata {
    /// A number (integer columns converted), e.g. `magzp_ref`.
    pub fn get_f64(&self, name: &str) -> Option<f64> {
        match self.values.get(&name.to_ascii_lowercase())? {
            MetaValue::Int(i) => Some(*i as f64),
            MetaValue::Float(x) => Some(*x),
            MetaValue::Str(s) => s.trim().parse().ok(),
        }
    }

    /// A string column, e.g. `meds_version`.
    pub fn get_str(&self, name: &str) -> Option<&str> {
        match self.values.get(&name.to_ascii_lowercase())? {
            MetaValue::Str(s) => Some(s),
            _ => None,
        }
    }
}

/// One row of `image_info` (missing optional columns take the defaults shown).
#[derive(Clone, Debug, PartialEq)]
pub struct ImageInfo {
    /// `image_path` (empty if absent).
    pub image_path: String,
    /// `image_ext` (as text; `image_ext` may be an integer or a string column).
    pub image_ext: String,
    /// `image_id` (−1 if absent or not an integer).
    pub image_id: i64,
    /// `image_flags` (0 if absent).
    pub image_flags: i64,
    /// `magzp`, AB zero point (NaN if absent).
    pub magzp: f64,
    /// `scale`, the flux scale applied to the image (1 if absent).
    pub scale: f64,
    /// `position_offset` of the source WCS (0 if absent; 1 for FITS WCS).
    pub position_offset: f64,
}

impl Default for ImageInfo {
    fn default() -> Self {
        Self {
            image_path: String::new(),
            image_ext: String::new(),
            image_id: -1,
            image_flags: 0,
            magzp: f64::NAN,
            scale: 1.0,
            position_offset: 0.0,
        }
    }
}

/// Everything object_data says about one cutout, in zero-offset conventions.
#[derive(Clone, Debug, PartialEq)]
pub struct CutoutInfo {
    /// Cutout index within the object (0 = coadd).
    pub icut: usize,
    /// Row of `image_info` (`file_id`).
    pub file_id: i64,
    /// First pixel of the cutout in the `*_cutouts` HDUs.
    pub start_row: i64,
    /// Stamp side in pixels.
    pub box_size: usize,
    /// Object centre in the source image (zero-offset; roman_imsim's 1-offset converted).
    pub orig_row: f64,
    /// Object centre in the source image (zero-offset).
    pub orig_col: f64,
    /// Source-image position of the cutout's pixel (0, 0) (zero-offset).
    pub orig_start_row: i64,
    /// Source-image position of the cutout's pixel (0, 0) (zero-offset).
    pub orig_start_col: i64,
    /// Object centre inside the cutout (zero-offset pixels).
    pub cutout_row: f64,
    /// Object centre inside the cutout (zero-offset pixels).
    pub cutout_col: f64,
    /// Pixel → sky (arcsec) about (`cutout_row`, `cutout_col`).
    pub jacobian: Jacobian,
    /// PSF stamp (nrow, ncol) if the file has PSF columns.
    pub psf_shape: Option<(usize, usize)>,
    /// First pixel of the PSF in the `psf` HDU.
    pub psf_start_row: Option<i64>,
    /// PSF centre in its stamp (zero-offset): `psf_cutout_row/col`, else the true centre.
    pub psf_center: Option<(f64, f64)>,
    /// The PSF stamp's own derivatives (`psf_dudrow`, `psf_dudcol`, `psf_dvdrow`,
    /// `psf_dvdcol`, a shearfarm extension for oversampled PSF images), when the file has them;
    /// otherwise the PSF is on the cutout's grid and takes [`jacobian`](Self::jacobian)'s.
    pub psf_derivs: Option<[f64; 4]>,
    /// `sca` column (Roman detector, 1–18) when present.
    pub sca: Option<i64>,
    /// `dither` column (pointing index) when present.
    pub dither: Option<i64>,
    /// Problems found with this cutout ([`flags`]); nonzero means it is not in the ObsList.
    pub flags: u32,
    /// Position of this cutout's observation in [`MedsObject::obs`], if it was used.
    pub obs_index: Option<usize>,
}

/// A PSF built by the caller for one cutout (e.g. the Roman PSF at the cutout's SCA).
pub type PsfModelFn = dyn Fn(&CutoutInfo) -> Result<PsfObs> + Send + Sync;

/// Where each observation's PSF comes from.
#[derive(Clone, Default)]
pub enum PsfSource {
    /// The file's `psf` HDU (absent → the cutout is flagged [`flags::PSF_MISSING`]).
    #[default]
    FromFile,
    /// A model called per cutout with what the file says about it (sca, position, Jacobian).
    Model(Arc<PsfModelFn>),
}

impl std::fmt::Debug for PsfSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PsfSource::FromFile => write!(f, "FromFile"),
            PsfSource::Model(_) => write!(f, "Model(..)"),
        }
    }
}

/// The weight given to PSF images read from the file (MEDS stores none).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PsfWeight {
    /// A constant inverse variance per pixel; `Uniform(1.0)` matches what
    /// [`crate::job::render_object`] attaches to its PSF images (the default).
    Uniform(f64),
    /// ngmix's MEDS reader: σ = max(PSF)/1000, weight `1/σ²`.
    NgmixMaxOver1000,
}

/// How [`MedsFile::read_object`] builds observations.
#[derive(Clone, Debug)]
pub struct ReadOptions {
    /// Include cutout 0 (the coadd) as an observation (never for roman_imsim files).
    pub use_coadd: bool,
    /// PSF source.
    pub psf: PsfSource,
    /// Weight of PSF images read from the file.
    pub psf_weight: PsfWeight,
    /// Attach `noise_cutouts` (when the file has them) as `Observation::noise`, which metacal
    /// uses for noise symmetrisation (ngmix's `use_noise_image`). Default true.
    pub use_noise: bool,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            use_coadd: false,
            psf: PsfSource::FromFile,
            psf_weight: PsfWeight::Uniform(1.0),
            use_noise: true,
        }
    }
}

/// One object read from a MEDS file.
#[derive(Clone, Debug)]
pub struct MedsObject {
    /// Row in object_data (zero-offset).
    pub index: usize,
    /// object_data `id`.
    pub id: i64,
    /// The usable cutouts as observations of one band, in cutout order.
    pub obs: ObsList,
    /// Every cutout considered (coadd included only with `use_coadd`), used or flagged.
    pub cutouts: Vec<CutoutInfo>,
    /// OR of the cutout flags, plus [`flags::NO_CUTOUTS`] when `obs` is empty.
    pub flags: u32,
}
