//! Entrance-pupil masks.
//!
//! The Roman masks are GalSim 2.8.5's `share/roman/RST_WIM_Filter_skinny_SCA_<n>.fits.gz`
//! (short-wave: Y106, J129, H158) and `RST_WIM_Filter_F184_SCA_<n>.fits.gz` (long-wave: F184),
//! 2048² at 1.17347 mm per pixel at the entrance pupil, as `getPSF(pupil_bin=4)` uses them:
//! binned 4×4 (a binned pixel is open when any sub-pixel is), flipped up-down (exit-pupil to
//! WFI orientation), 512² at 4.6939 mm. `scripts/roman_psf_reference.py data` wrote them from
//! GalSim's own `Aperture.illuminated` array, run-length encoded, into
//! `shared/data/roman/pupil/`, so this pupil is GalSim's, pixel for pixel. They carry the
//! central obscuration (radius ≈ 0.35 m; larger with the F184 cold stop) and the six
//! non-radial struts (three pairs, about 8 cm wide).
//!
//! Analytic pupils (a clear or annular disk) are provided for the known-answer tests.

use crate::error::{Error, Result};
use crate::render::Band;

const SHORT: [&str; 18] = [
    include_str!("../../data/roman/pupil/skinny_sca_01.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_02.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_03.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_04.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_05.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_06.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_07.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_08.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_09.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_10.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_11.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_12.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_13.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_14.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_15.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_16.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_17.rle"),
    include_str!("../../data/roman/pupil/skinny_sca_18.rle"),
];
const LONG: [&str; 18] = [
    include_str!("../../data/roman/pupil/F184_sca_01.rle"),
    include_str!("../../data/roman/pupil/F184_sca_02.rle"),
    include_str!("../../data/roman/pupil/F184_sca_03.rle"),
    include_str!("../../data/roman/pupil/F184_sca_04.rle"),
    include_str!("../../data/roman/pupil/F184_sca_05.rle"),
    include_str!("../../data/roman/pupil/F184_sca_06.rle"),
    include_str!("../../data/roman/pupil/F184_sca_07.rle"),
    include_str!("../../data/roman/pupil/F184_sca_08.rle"),
    include_str!("../../data/roman/pupil/F184_sca_09.rle"),
    include_str!("../../data/roman/pupil/F184_sca_10.rle"),
    include_str!("../../data/roman/pupil/F184_sca_11.rle"),
    include_str!("../../data/roman/pupil/F184_sca_12.rle"),
    include_str!("../../data/roman/pupil/F184_sca_13.rle"),
    include_str!("../../data/roman/pupil/F184_sca_14.rle"),
    include_str!("../../data/roman/pupil/F184_sca_15.rle"),
    include_str!("../../data/roman/pupil/F184_sca_16.rle"),
    include_str!("../../data/roman/pupil/F184_sca_17.rle"),
    include_str!("../../data/roman/pupil/F184_sca_18.rle"),
];

/// A square pupil bitmap: `open[row·npix + col]`, row = pupil v, column = pupil u, the
/// pupil centre (u, v) = (0, 0) at index `(npix/2, npix/2)`, `scale` metres per pixel.
#[derive(Clone, Debug)]
pub struct PupilMask {
    /// Side in pixels (even).
    pub npix: usize,
    /// Metres per pixel at the entrance pupil.
    pub scale: f64,
    /// Open pixels, row-major.
    pub open: Vec<bool>,
}

impl PupilMask {
    /// The Roman mask of `sca` for `band` (F184 uses the long-wave mask, the others the
    /// short-wave one).
    ///
    /// # Errors
    /// [`Error::Config`] for an SCA outside 1..=18; [`Error::InvalidInput`] for a malformed
    /// embedded file (names the file and line).
    pub fn roman(sca: u8, band: Band) -> Result<Self> {
        if !(1..=18).contains(&sca) {
            return Err(Error::Config {
                field: "sim.psf.sca".into(),
                message: format!("SCA must be in 1..=18, got {sca}"),
            });
        }
        let (kind, text) = match band {
            Band::F184 => ("F184", LONG[sca as usize - 1]),
            _ => ("skinny", SHORT[sca as usize - 1]),
        };
        Self::parse_rle(text, &format!("pupil/{kind}_sca_{sca:02}.rle"))
    }

    /// Parses the run-length text format of `shared/data/roman/pupil/` (`#` comments,
    /// `npix N`, `scale_m S`, `open_pixels K`, then one line per row of `start length`
    /// pairs).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] naming `name` and the line.
    pub fn parse_rle(text: &str, name: &str) -> Result<Self> {
        let bad = |line: usize, what: &str| Error::InvalidInput(format!("{name}:{line}: {what}"));
        let mut npix = 0usize;
        let mut scale = f64::NAN;
        let mut expect = usize::MAX;
        let mut open = Vec::new();
        let mut row = 0usize;
        for (i, l) in text.lines().enumerate() {
            let ln = i + 1;
            if l.starts_with('#') {
                continue;
            }
            let mut f = l.split_whitespace();
            let first = f.clone().next();
            match first {
                Some("npix") => {
                    npix = f
                        .nth(1)
                        .and_then(|s| s.parse().ok())
                        .ok_or(bad(ln, "npix"))?;
                    if npix == 0 || npix % 2 == 1 || npix > 8192 {
                        return Err(bad(ln, "npix must be even, 2..=8192"));
                    }
                    open = vec![false; npix * npix];
                }
                Some("scale_m") => {
                    scale = f
                        .nth(1)
                        .and_then(|s| s.parse().ok())
                        .ok_or(bad(ln, "scale_m"))?;
                }
                Some("open_pixels") => {
                    expect = f
                        .nth(1)
                        .and_then(|s| s.parse().ok())
                        .ok_or(bad(ln, "open_pixels"))?;
                }
                _ => {
                    if npix == 0 {
                        return Err(bad(ln, "data before npix"));
                    }
                    if row >= npix {
                        return Err(bad(ln, "more rows than npix"));
                    }
                    let v: Vec<usize> = f
                        .map(|s| s.parse::<usize>())
                        .collect::<std::result::Result<_, _>>()
                        .map_err(|e| bad(ln, &e.to_string()))?;
                    if v.len() % 2 == 1 {
                        return Err(bad(ln, "odd number of run values"));
                    }
                    for p in v.chunks(2) {
                        let (s, n) = (p[0], p[1]);
                        if s + n > npix {
                            return Err(bad(ln, "run beyond the row"));
                        }
                        open[row * npix + s..row * npix + s + n].fill(true);
                    }
                    row += 1;
                }
            }
        }
        if row != npix {
            return Err(bad(0, &format!("{row} rows, expected {npix}")));
        }
        if !(scale.is_finite() && scale > 0.0) {
            return Err(bad(0, "missing or bad scale_m"));
        }
        let count = open.iter().filter(|&&o| o).count();
        if expect != usize::MAX && count != expect {
            return Err(bad(
                0,
                &format!("{count} open pixels, header says {expect}"),
            ));
        }
        Ok(Self { npix, scale, open })
    }

    /// An analytic annulus of outer diameter `diam` (m) and linear obscuration `obscuration`
    /// on an `npix²` grid of `scale` m (a pixel is open when its centre is inside).
    pub fn annulus(npix: usize, scale: f64, diam: f64, obscuration: f64) -> Self {
        let r_out = 0.5 * diam;
        let r_in = obscuration * r_out;
        let c = (npix / 2) as f64;
        let open = (0..npix * npix)
            .map(|i| {
                let v = ((i / npix) as f64 - c) * scale;
                let u = ((i % npix) as f64 - c) * scale;
                let r = u.hypot(v);
                r <= r_out && r >= r_in
            })
            .collect();
        Self { npix, scale, open }
    }

    /// Open area in m².
    pub fn area(&self) -> f64 {
        self.open.iter().filter(|&&o| o).count() as f64 * self.scale * self.scale
    }
}
