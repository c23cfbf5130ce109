//! The MEDS writer: [`write_meds`].

use super::fits::Fits;
use super::{ImageInfo, MedsMetadata, MetaValue};
use crate::error::{Error, Result};
use crate::image::{BitMask, Image};
use crate::jacobian::Jacobian;
use crate::observation::{Observation, PsfObs};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Value of unused per-cutout slots in object_data (meds' `DEFVAL`).
pub const DEFVAL: i64 = -9999;

/// One cutout to write. Cutout 0 of every object is the coadd slot.
#[derive(Clone, Debug, PartialEq)]
pub struct CutoutIn {
    /// Image (square, `box_size × box_size`, the same for every cutout of the object).
    pub image: Image,
    /// Inverse variance.
    pub weight: Image,
    /// Optional noise realisation (written to `noise_cutouts`; zeros where absent).
    pub noise: Option<Image>,
    /// Optional bit mask (written to `bmask_cutouts`; zeros where absent).
    pub bmask: Option<BitMask>,
    /// Optional segmentation map, row-major (written to `seg_cutouts`; zeros where absent).
    pub seg: Option<Vec<i32>>,
    /// Jacobian; `row0, col0` become `cutout_row, cutout_col`.
    pub jacobian: Jacobian,
    /// PSF. Its centre is stored as `psf_cutout_row/col`; a PSF on the cutout's pixel grid
    /// (the same derivatives) takes the cutout's Jacobian when read back, and a PSF with other
    /// derivatives (an oversampled image) gets them written to `psf_dudrow`, `psf_dudcol`,
    /// `psf_dvdrow`, `psf_dvdcol` (a shearfarm extension; other MEDS readers ignore it and
    /// would take such a PSF as being on the cutout's grid). `None` writes a zero-size PSF slot.
    pub psf: Option<PsfObs>,
    /// Row of `image_info` this cutout comes from.
    pub file_id: i64,
    /// Zero-offset source-image position of the cutout's pixel (0, 0).
    pub orig_start: (i64, i64),
}

impl CutoutIn {
    /// A cutout from an observation (noise and mask included when present).
    pub fn from_obs(obs: &Observation, file_id: i64) -> Self {
        Self {
            image: obs.image.clone(),
            weight: obs.weight.clone(),
            noise: obs.noise.clone(),
            bmask: obs.bmask.clone(),
            seg: None,
            jacobian: obs.jacobian,
            psf: Some(obs.psf.clone()),
            file_id,
            orig_start: (0, 0),
        }
    }

    /// An empty coadd slot: image and weight zero, no PSF, the Jacobian of `like` (the layout
    /// of roman_imsim's files; ngmix's `NGMixMEDS.get_obslist` fails on it, so
    /// [`MedsObjectIn::from_epochs`] writes [`CutoutIn::coadd`] instead).
    pub fn placeholder(like: &Observation) -> Self {
        let (nr, nc) = like.image.shape();
        Self {
            image: Image::zeros(nr, nc),
            weight: Image::zeros(nr, nc),
            noise: None,
            bmask: None,
            seg: None,
            jacobian: like.jacobian,
            psf: None,
            file_id: 0,
            orig_start: (0, 0),
        }
    }
}

/// One object to write.
#[derive(Clone, Debug, PartialEq)]
pub struct MedsObjectIn {
    /// object_data `id`.
    pub id: i64,
    /// Right ascension, degrees.
    pub ra: f64,
    /// Declination, degrees.
    pub dec: f64,
    /// Cutouts, coadd slot first.
    pub cutouts: Vec<CutoutIn>,
}

impl MedsObjectIn {
    /// An object from its single-epoch observations: cutout 0 is the coadd slot filled as
    /// [`CutoutIn::coadd`] does (for one epoch a copy of it, as meds' maker writes for a
    /// single image), epoch `k` gets `file_id = k + 1`. Readers that iterate over every cutout
    /// including the coadd (ngmix's `NGMixMEDS.get_obslist`) thus find a valid image, weight
    /// and PSF there; shearfarm's reader skips cutout 0 unless `use_coadd`.
    pub fn from_epochs(id: i64, ra: f64, dec: f64, epochs: &[Observation]) -> Self {
        let mut cutouts = Vec::with_capacity(epochs.len() + 1);
        cutouts.extend(CutoutIn::coadd(epochs));
        for (k, o) in epochs.iter().enumerate() {
            cutouts.push(CutoutIn::from_obs(o, k as i64 + 1));
        }
        Self {
            id,
            ra,
            dec,
            cutouts,
        }
    }
}

impl CutoutIn {
    /// The coadd slot (cutout 0, `file_id` 0) of an object with the single-epoch observations
    /// `epochs` (not empty):
    /// * one epoch: a copy of it (image, weight, noise, mask, Jacobian, PSF);
    /// * several epochs on the same pixel grid (equal shapes and Jacobians) with PSFs of one
    ///   shape: the inverse-variance weighted mean per pixel (weight: the sum of the weights;
    ///   noise likewise when every epoch has one; mask: the OR), and as its PSF the mean of the
    ///   epochs' unit-sum PSF images weighted by each epoch's mean weight, scaled to the first
    ///   epoch's PSF sum;
    /// * otherwise (different grids: a real coadd needs resampling, which this writer does not
    ///   do): a copy of the epoch with the largest total weight. Documented, not hidden: such a
    ///   slot is one epoch, not a coadd.
    ///
    /// `None` when `epochs` is empty.
    pub fn coadd(epochs: &[Observation]) -> Option<Self> {
        let first = epochs.first()?;
        let copy = |o: &Observation| Self {
            file_id: 0,
            ..Self::from_obs(o, 0)
        };
        if epochs.len() == 1 {
            return Some(copy(first));
        }
        let same_grid = epochs.iter().all(|o| {
            o.image.shape() == first.image.shape()
                && o.weight.shape() == first.weight.shape()
                && o.jacobian == first.jacobian
                && o.psf.image.shape() == first.psf.image.shape()
                && o.psf.image.sum() > 0.0
        });
        if !same_grid {
            let total = |o: &Observation| o.weight.data().iter().sum::<f64>();
            let best = epochs
                .iter()
                .max_by(|a, b| total(a).total_cmp(&total(b)))
                .unwrap_or(first);
            return Some(copy(best));
        }
        let (nr, nc) = first.image.shape();
        let n = nr * nc;
        let mut wsum = vec![0.0; n];
        let mut isum = vec![0.0; n];
        let with_noise = epochs.iter().all(|o| o.noise.is_some());
        let mut nsum = vec![0.0; if with_noise { n } else { 0 }];
        let mut mask: Option<Vec<u32>> = None;
        for o in epochs {
            let (w, im) = (o.weight.data(), o.image.data());
            for k in 0..n {
                wsum[k] += w[k];
                isum[k] += w[k] * im[k];
            }
            if let Some(nz) = o.noise.as_ref().filter(|_| with_noise) {
                for (k, x) in nz.data().iter().enumerate() {
                    nsum[k] += w[k] * x;
                }
            }
            if let Some(b) = &o.bmask {
                let m = mask.get_or_insert_with(|| vec![0; b.len()]);
                for (a, x) in m.iter_mut().zip(b) {
                    *a |= x;
                }
            }
        }
        let mean = |num: &[f64]| -> Vec<f64> {
            num.iter()
                .zip(&wsum)
                .map(|(x, w)| if *w > 0.0 { x / w } else { 0.0 })
                .collect()
        };
        let image = Image::from_vec(nr, nc, mean(&isum)).unwrap_or_else(|_| first.image.clone());
        let noise = with_noise
            .then(|| Image::from_vec(nr, nc, mean(&nsum)).ok())
            .flatten();
        let weight = Image::from_vec(nr, nc, wsum.clone()).unwrap_or_else(|_| first.weight.clone());
        let (pr, pc) = first.psf.image.shape();
        let mut psf = vec![0.0; pr * pc];
        let mut wtot = 0.0;
        for o in epochs {
            let mw = o.weight.data().iter().sum::<f64>() / n.max(1) as f64;
            let s = o.psf.image.sum();
            for (a, x) in psf.iter_mut().zip(o.psf.image.data()) {
                *a += mw * x / s;
            }
            wtot += mw;
        }
        if wtot <= 0.0 {
            // Every epoch has zero weight: nothing to average.
            return Some(copy(first));
        }
        let scale = first.psf.image.sum() / wtot;
        psf.iter_mut().for_each(|x| *x *= scale);
        let psf = PsfObs {
            image: Image::from_vec(pr, pc, psf).unwrap_or_else(|_| first.psf.image.clone()),
            ..first.psf.clone()
        };
        Some(Self {
            image,
            weight,
            noise,
            bmask: mask,
            seg: None,
            jacobian: first.jacobian,
            psf: Some(psf),
            file_id: 0,
            orig_start: (0, 0),
        })
    }
}

/// File-level options of [`write_meds`].
#[derive(Clone, Debug, PartialEq)]
pub struct WriteOptions {
    /// `image_info` rows; empty → one default row per `file_id` used.
    pub image_info: Vec<ImageInfo>,
    /// Extra `metadata` columns (`meds_fmt_version` and `writer` are always added).
    pub metadata: MedsMetadata,
    /// Write image, weight, noise and PSF pixels as float64 (default; the round trip is exact)
    /// instead of MEDS' default float32.
    pub float64: bool,
    /// Tile-compress the cutout and PSF HDUs (lossless GZIP_2, no float quantisation); name the
    /// file `.fits.fz` by convention.
    pub compress: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self {
            image_info: Vec::new(),
            metadata: MedsMetadata::default(),
            float64: true,
            compress: false,
        }
    }
}

fn werr(path: &Path, hdu: &str, row: Option<u64>, message: impl Into<String>) -> Error {
    Error::File {
        path: path.to_path_buf(),
        hdu: (!hdu.is_empty()).then(|| hdu.to_string()),
        row,
        message: message.into(),
    }
}

/// A temporary name beside `path` that keeps its suffix (so `.gz` still means gzip).
fn temp_path(path: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "meds.fits".into());
    path.with_file_name(format!(".tmp{}-{n}.{name}", std::process::id()))
}

/// Per-cutout columns, flattened `nobj × nmax`.
struct Layout {
    nmax: usize,
    box_size: Vec<i64>,
    ncutout: Vec<i64>,
    i64_cols: Vec<(&'static str, &'static str, Vec<i64>)>,
    f64_cols: Vec<(&'static str, Vec<f64>)>,
    npix: i64,
    npsf: i64,
}

fn validate(path: &Path, objects: &[MedsObjectIn], ninfo: usize) -> Result<()> {
    for (i, o) in objects.iter().enumerate() {
        let row = Some(i as u64);
        let Some(first) = o.cutouts.first() else {
            continue;
        };
        let b = first.image.nrow();
        for (j, c) in o.cutouts.iter().enumerate() {
            let bad = |m: String| Err(werr(path, "object_data", row, format!("cutout {j}: {m}")));
            if c.image.shape() != (b, b) {
                return bad(format!(
                    "image {:?}, expected square {b}×{b} like cutout 0",
                    c.image.shape()
                ));
            }
            if c.weight.shape() != (b, b) || c.noise.as_ref().is_some_and(|n| n.shape() != (b, b)) {
                return bad("weight or noise shape differs from the image".into());
            }
            if c.bmask.as_ref().is_some_and(|m| m.len() != b * b)
                || c.seg.as_ref().is_some_and(|m| m.len() != b * b)
            {
                return bad("bmask or seg length differs from box_size²".into());
            }
            if ninfo > 0 && (c.file_id < 0 || c.file_id as usize >= ninfo) {
                return bad(format!(
                    "file_id {} outside image_info ({ninfo} rows)",
                    c.file_id
                ));
            }
        }
    }
    Ok(())
}

fn layout(objects: &[MedsObjectIn]) -> Layout {
    let nmax = objects
        .iter()
        .map(|o| o.cutouts.len())
        .max()
        .unwrap_or(0)
        .max(2);
    let n = objects.len() * nmax;
    let mut file_id = vec![DEFVAL; n];
    let mut start_row = vec![DEFVAL; n];
    let mut osr = vec![DEFVAL; n];
    let mut osc = vec![DEFVAL; n];
    let mut psf_rows = vec![0i64; n];
    let mut psf_cols = vec![0i64; n];
    let mut psf_start = vec![DEFVAL; n];
    let d = DEFVAL as f64;
    let mut fcols: Vec<Vec<f64>> = vec![vec![d; n]; 10];
    let mut psf_derivs: Vec<Vec<f64>> = vec![vec![d; n]; 4];
    let mut psf_off_grid = false;
    let (mut npix, mut npsf) = (0i64, 0i64);
    let mut box_size = Vec::with_capacity(objects.len());
    let mut ncutout = Vec::with_capacity(objects.len());
    for (i, o) in objects.iter().enumerate() {
        let b = o.cutouts.first().map_or(0, |c| c.image.nrow()) as i64;
        box_size.push(b);
        ncutout.push(o.cutouts.len() as i64);
        for (j, c) in o.cutouts.iter().enumerate() {
            let k = i * nmax + j;
            file_id[k] = c.file_id;
            start_row[k] = npix;
            npix += b * b;
            osr[k] = c.orig_start.0;
            osc[k] = c.orig_start.1;
            let jac = c.jacobian;
            let vals = [
                c.orig_start.0 as f64 + jac.row0,
                c.orig_start.1 as f64 + jac.col0,
                jac.row0,
                jac.col0,
                jac.dudrow,
                jac.dudcol,
                jac.dvdrow,
                jac.dvdcol,
            ];
            for (col, v) in fcols.iter_mut().zip(vals) {
                col[k] = v;
            }
            if let Some(p) = &c.psf {
                let (pr, pc) = p.image.shape();
                psf_rows[k] = pr as i64;
                psf_cols[k] = pc as i64;
                psf_start[k] = npsf;
                npsf += (pr * pc) as i64;
                fcols[8][k] = p.jacobian.row0;
                fcols[9][k] = p.jacobian.col0;
                let pj = p.jacobian;
                let own = [pj.dudrow, pj.dudcol, pj.dvdrow, pj.dvdcol];
                let cut = [jac.dudrow, jac.dudcol, jac.dvdrow, jac.dvdcol];
                // A PSF off its cutout's grid (an oversampled image): its derivatives go into
                // psf_dudrow... (the columns are written only if some cutout needs them).
                if own != cut {
                    psf_off_grid = true;
                }
                for (col, v) in psf_derivs.iter_mut().zip(own) {
                    col[k] = v;
                }
            }
        }
    }
    let names = [
        "orig_row",
        "orig_col",
        "cutout_row",
        "cutout_col",
        "dudrow",
        "dudcol",
        "dvdrow",
        "dvdcol",
        "psf_cutout_row",
        "psf_cutout_col",
    ];
    Layout {
        nmax,
        box_size,
        ncutout,
        i64_cols: vec![
            ("file_id", "K", file_id),
            ("start_row", "K", start_row),
            ("orig_start_row", "K", osr),
            ("orig_start_col", "K", osc),
            ("psf_row_size", "J", psf_rows),
            ("psf_col_size", "J", psf_cols),
            ("psf_start_row", "K", psf_start),
        ],
        f64_cols: {
            let mut cols: Vec<_> = names.into_iter().zip(fcols).collect();
            if psf_off_grid {
                let extra = ["psf_dudrow", "psf_dudcol", "psf_dvdrow", "psf_dvdcol"];
                cols.extend(extra.into_iter().zip(psf_derivs));
            }
            cols
        },
        npix,
        npsf,
    }
}

fn write_tables(
    f: &mut Fits,
    path: &Path,
    objects: &[MedsObjectIn],
    lay: &Layout,
    opts: &WriteOptions,
) -> Result<()> {
    let e = |hdu: &'static str| move |m: String| werr(path, hdu, None, m);
    // object_data
    let nobj = objects.len() as i64;
    let nmax = lay.nmax;
    let mut cols: Vec<(String, String)> = ["id", "number", "box_size", "ncutout"]
        .iter()
        .map(|n| (n.to_string(), "1K".to_string()))
        .collect();
    cols.push(("ra".into(), "1D".into()));
    cols.push(("dec".into(), "1D".into()));
    for (name, t, _) in &lay.i64_cols {
        cols.push((name.to_string(), format!("{nmax}{t}")));
    }
    for (name, _) in &lay.f64_cols {
        cols.push((name.to_string(), format!("{nmax}D")));
    }
    f.create_table("object_data", &cols, nobj)
        .map_err(e("object_data"))?;
    let ids: Vec<i64> = objects.iter().map(|o| o.id).collect();
    let number: Vec<i64> = (1..=nobj).collect();
    let mut c = 1;
    for data in [&ids, &number, &lay.box_size, &lay.ncutout] {
        f.write_col_i64(c, data).map_err(e("object_data"))?;
        c += 1;
    }
    let ra: Vec<f64> = objects.iter().map(|o| o.ra).collect();
    let dec: Vec<f64> = objects.iter().map(|o| o.dec).collect();
    for data in [&ra, &dec] {
        f.write_col_f64(c, data).map_err(e("object_data"))?;
        c += 1;
    }
    for (_, _, data) in &lay.i64_cols {
        f.write_col_i64(c, data).map_err(e("object_data"))?;
        c += 1;
    }
    for (_, data) in &lay.f64_cols {
        f.write_col_f64(c, data).map_err(e("object_data"))?;
        c += 1;
    }

    // image_info
    let mut info = opts.image_info.clone();
    if info.is_empty() {
        let n = objects
            .iter()
            .flat_map(|o| o.cutouts.iter().map(|c| c.file_id))
            .max()
            .map_or(1, |m| (m.max(0) + 1) as usize);
        info = (0..n)
            .map(|k| ImageInfo {
                image_path: if k == 0 {
                    "coadd".into()
                } else {
                    format!("epoch_{k}")
                },
                image_ext: "0".into(),
                image_id: k as i64,
                ..ImageInfo::default()
            })
            .collect();
    }
    let plen = info
        .iter()
        .map(|i| i.image_path.len())
        .max()
        .unwrap_or(0)
        .max(1);
    let mut cols: Vec<(String, String)> = Vec::new();
    for kind in ["image", "weight", "seg", "bmask", "bkg"] {
        cols.push((format!("{kind}_path"), format!("{plen}A")));
        cols.push((format!("{kind}_ext"), "1I".into()));
    }
    for (n, t) in [
        ("image_id", "1K"),
        ("image_flags", "1K"),
        ("magzp", "1E"),
        ("scale", "1E"),
        ("position_offset", "1D"),
    ] {
        cols.push((n.into(), t.into()));
    }
    f.create_table("image_info", &cols, info.len() as i64)
        .map_err(e("image_info"))?;
    let paths: Vec<String> = info.iter().map(|i| i.image_path.clone()).collect();
    let exts: Vec<i64> = info
        .iter()
        .map(|i| i.image_ext.trim().parse().unwrap_or(0))
        .collect();
    for k in 0..5 {
        f.write_col_str(1 + 2 * k, &paths)
            .map_err(e("image_info"))?;
        f.write_col_i64(2 + 2 * k, &exts).map_err(e("image_info"))?;
    }
    let ints = |g: fn(&ImageInfo) -> i64| info.iter().map(g).collect::<Vec<i64>>();
    let flts = |g: fn(&ImageInfo) -> f64| info.iter().map(g).collect::<Vec<f64>>();
    f.write_col_i64(11, &ints(|i| i.image_id))
        .map_err(e("image_info"))?;
    f.write_col_i64(12, &ints(|i| i.image_flags))
        .map_err(e("image_info"))?;
    f.write_col_f64(13, &flts(|i| i.magzp))
        .map_err(e("image_info"))?;
    f.write_col_f64(14, &flts(|i| i.scale))
        .map_err(e("image_info"))?;
    f.write_col_f64(15, &flts(|i| i.position_offset))
        .map_err(e("image_info"))?;

    // metadata
    let mut meta = opts.metadata.values.clone();
    meta.insert("meds_fmt_version".into(), MetaValue::Str("0.9.1".into()));
    meta.insert(
        "writer".into(),
        MetaValue::Str(format!("shearfarm {}", env!("CARGO_PKG_VERSION"))),
    );
    let cols: Vec<(String, String)> = meta
        .iter()
        .map(|(k, v)| {
            let t = match v {
                MetaValue::Int(_) => "1K".to_string(),
                MetaValue::Float(_) => "1D".to_string(),
                MetaValue::Str(s) => format!("{}A", s.len().max(1)),
            };
            (k.clone(), t)
        })
        .collect();
    f.create_table("metadata", &cols, 1)
        .map_err(e("metadata"))?;
    for (c, v) in meta.values().enumerate() {
        let c = c as i32 + 1;
        match v {
            MetaValue::Int(i) => f.write_col_i64(c, &[*i]),
            MetaValue::Float(x) => f.write_col_f64(c, &[*x]),
            MetaValue::Str(s) => f.write_col_str(c, std::slice::from_ref(s)),
        }
        .map_err(e("metadata"))?;
    }
    Ok(())
}

fn write_pixels(
    f: &mut Fits,
    path: &Path,
    objects: &[MedsObjectIn],
    lay: &Layout,
    opts: &WriteOptions,
) -> Result<()> {
    let cuts = || objects.iter().flat_map(|o| o.cutouts.iter());
    let fbits = if opts.float64 { -64 } else { -32 };
    if opts.compress {
        f.set_compression(Some(10_000))
            .map_err(|m| werr(path, "", None, m))?;
    }
    let float_hdu =
        |f: &mut Fits, name: &str, get: &dyn Fn(&CutoutIn) -> Option<&[f64]>| -> Result<()> {
            let mut data = Vec::with_capacity(lay.npix as usize);
            for c in cuts() {
                let n = c.image.nrow() * c.image.ncol();
                match get(c) {
                    Some(v) => data.extend_from_slice(v),
                    None => data.resize(data.len() + n, 0.0),
                }
            }
            f.create_image_1d(name, fbits, data.len() as i64)
                .and_then(|_| f.write_pix_f64(0, &data))
                .map_err(|m| werr(path, name, None, m))
        };
    float_hdu(f, "image_cutouts", &|c| Some(c.image.data()))?;
    float_hdu(f, "weight_cutouts", &|c| Some(c.weight.data()))?;
    if cuts().any(|c| c.seg.is_some()) {
        let mut data: Vec<i32> = Vec::with_capacity(lay.npix as usize);
        for c in cuts() {
            let n = c.image.nrow() * c.image.ncol();
            match &c.seg {
                Some(v) => data.extend_from_slice(v),
                None => data.resize(data.len() + n, 0),
            }
        }
        f.create_image_1d("seg_cutouts", 32, data.len() as i64)
            .and_then(|_| f.write_pix_i32(0, &data))
            .map_err(|m| werr(path, "seg_cutouts", None, m))?;
    }
    if cuts().any(|c| c.bmask.is_some()) {
        let mut data: Vec<i32> = Vec::with_capacity(lay.npix as usize);
        for c in cuts() {
            let n = c.image.nrow() * c.image.ncol();
            match &c.bmask {
                // Stored as FITS 32-bit signed integers, bit-for-bit (i32 reinterpretation).
                Some(v) => data.extend(v.iter().map(|&x| x as i32)),
                None => data.resize(data.len() + n, 0),
            }
        }
        f.create_image_1d("bmask_cutouts", 32, data.len() as i64)
            .and_then(|_| f.write_pix_i32(0, &data))
            .map_err(|m| werr(path, "bmask_cutouts", None, m))?;
    }
    if cuts().any(|c| c.noise.is_some()) {
        float_hdu(f, "noise_cutouts", &|c| c.noise.as_ref().map(|n| n.data()))?;
    }
    let mut psf = Vec::with_capacity(lay.npsf as usize);
    for c in cuts() {
        if let Some(p) = &c.psf {
            psf.extend_from_slice(p.image.data());
        }
    }
    f.create_image_1d("psf", fbits, psf.len() as i64)
        .and_then(|_| f.write_pix_f64(0, &psf))
        .map_err(|m| werr(path, "psf", None, m))?;
    Ok(())
}

/// Writes `objects` as a standard MEDS file at `path`, atomically: everything goes to a
/// temporary file in the same directory, which is renamed onto `path` only when complete (an
/// existing file is replaced). The layout is meds/maker.py's: `object_data` (NMAX = max
/// ncutout, at least 2; unused slots −9999), `image_info`, `metadata`,
/// `image_cutouts`, `weight_cutouts`, `seg/bmask/noise_cutouts` when any cutout has them,
/// and `psf` with per-cutout `psf_row_size`, `psf_col_size`, `psf_start_row`,
/// `psf_cutout_row/col`. `number` is the 1-offset object index.
///
/// # Errors
/// [`Error::File`] naming the HDU (and object row for invalid input: non-square or unequal
/// cutouts, a `file_id` outside `image_info`, a PSF Jacobian whose derivatives differ from the
/// cutout's) or the cfitsio / rename failure.
pub fn write_meds(path: &Path, objects: &[MedsObjectIn], opts: &WriteOptions) -> Result<()> {
    validate(path, objects, opts.image_info.len())?;
    let lay = layout(objects);
    let tmp = temp_path(path);
    let _ = std::fs::remove_file(&tmp);
    let result = (|| -> Result<()> {
        let mut f = super::fits::Fits::create(&tmp).map_err(|m| werr(path, "", None, m))?;
        write_tables(&mut f, path, objects, &lay, opts)?;
        write_pixels(&mut f, path, objects, &lay, opts)?;
        f.close().map_err(|m| werr(path, "", None, m))?;
        std::fs::rename(&tmp, path).map_err(|e| werr(path, "", None, format!("rename: {e}")))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
