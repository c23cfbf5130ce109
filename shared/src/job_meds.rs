//! Jobs whose objects come from MEDS files instead of the simulation.
//!
//! A campaign with a `[source] kind = "meds"` table lists, for every region, one MEDS file per
//! band in each of the four shear sets (directories such as the paper's `g1002`, `g1n002`,
//! `g2002`, `g2n002` for realisations 0..3). The coordinator puts the files of one region and
//! realisation into the job as a [`MedsJob`]; the worker reads them from a shared filesystem.
//!
//! ## Object ids and the row's `object`
//! Objects are matched across the four shear sets **by the MEDS `id` column**, and the row's
//! `object` *is* that id: the estimator pairs realisations by `(region, object)`, so an object
//! counts only when it is present (and unflagged) in all four sets. The row field is a `u32`,
//! so ids must lie in `0..2^32` (the coordinator rejects a file with a negative or larger id,
//! naming the file and the row). A job enumerates the id space `0..n_objects`, where
//! `n_objects = 1 + the largest id of any file of the campaign` (the farm needs the same row
//! count for every job); object index `i` is the object whose id is `i`, and an id that a file
//! does not contain gives a row flagged [`BAD_INPUT`](crate::row::flags::BAD_INPUT) with NaN
//! shapes (ids written by `meds.MEDSMaker`, roman_imsim and shearfarm's writer are `0..n`, so
//! there are no gaps in practice). [`MedsJob::index_of_id`] maps ids to file rows. The
//! coordinator refuses id spaces much sparser than the files (more than 16 × the largest
//! file's object count + 1024) unless `source.n_objects` is set.
//!
//! Truth columns are NaN for MEDS objects (the file carries none).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

mod reader;
pub use reader::MedsJobReader;

/// Tally of flagged rows by flag bit and the first few reasons (for `measure-meds`' summary and
/// job notes).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FlagTally {
    /// Rows seen.
    pub rows: u64,
    /// Rows with any flag.
    pub flagged: u64,
    /// Rows with each row flag bit set, by bit index (0..32).
    pub by_bit: [u64; 32],
    /// Bits set in every flagged row (`u32::MAX` before the first).
    pub common: u32,
    /// The first [`FlagTally::MAX_REASONS`] read-failure reasons.
    pub reasons: Vec<String>,
}

impl FlagTally {
    /// Reasons kept.
    pub const MAX_REASONS: usize = 5;

    /// Counts one row's flags and its read-failure reason, if any.
    pub fn add(&mut self, flags: u32, reason: Option<&ReadFailure>) {
        if self.rows == 0 {
            self.common = u32::MAX;
        }
        self.rows += 1;
        if flags != 0 {
            self.flagged += 1;
            self.common &= flags;
            for (b, n) in self.by_bit.iter_mut().enumerate() {
                if flags & (1 << b) != 0 {
                    *n += 1;
                }
            }
        }
        if let Some(r) = reason
            && self.reasons.len() < Self::MAX_REASONS
        {
            self.reasons.push(r.reason.clone());
        }
    }

    /// `NAME count` per set bit, e.g. `BAD_INPUT 100, NO_EPOCH_CUTOUTS 100`.
    pub fn counts_line(&self) -> String {
        let parts: Vec<String> = (0..32)
            .filter(|&b| self.by_bit[b] > 0)
            .map(|b| format!("{} {}", crate::row::flags::describe(1 << b), self.by_bit[b]))
            .collect();
        parts.join(", ")
    }

    /// Whether every row was flagged with [`NO_EPOCH_CUTOUTS`](crate::row::flags::NO_EPOCH_CUTOUTS)
    /// (no object had a single-epoch cutout).
    pub fn no_epoch_cutouts(&self) -> bool {
        self.rows > 0
            && self.by_bit[crate::row::flags::NO_EPOCH_CUTOUTS.trailing_zeros() as usize]
                == self.rows
    }

    /// A one-line note when every row is flagged (the common bits and what to do), else None.
    pub fn all_flagged_note(&self) -> Option<String> {
        if self.rows == 0 || self.flagged < self.rows {
            return None;
        }
        let common = if self.common == u32::MAX {
            0
        } else {
            self.common
        };
        let mut s = format!("all {} objects flagged", self.rows);
        if common != 0 {
            s.push(' ');
            s.push_str(&crate::row::flags::describe(common));
        } else {
            s.push_str(&format!(" ({})", self.counts_line()));
        }
        if let Some(h) = crate::row::flags::hint(common) {
            s.push_str(": ");
            s.push_str(h);
        }
        Some(s)
    }
}

/// Why an object of a MEDS job could not be measured: the row's flag bits and a sentence
/// naming the file, the row and the cause (the row carries only the flags).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReadFailure {
    /// Row flag bits ([`crate::row::flags`]; always includes `BAD_INPUT`).
    pub flags: u32,
    /// File, row and cause, e.g. "f.fits row 3 (id 3): ncutout = 1: no single-epoch cutout".
    pub reason: String,
}

impl std::fmt::Display for ReadFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.reason)
    }
}

/// Names of the set bits of a MEDS cutout/object flag word ([`crate::meds::flags`]).
pub fn describe_meds_flags(flags: u32) -> String {
    use crate::meds::flags as f;
    const NAMES: &[(u32, &str)] = &[
        (f::NO_CUTOUTS, "NO_CUTOUTS"),
        (f::BAD_NCUTOUT, "BAD_NCUTOUT"),
        (f::NONFINITE_PIXELS, "NONFINITE_PIXELS"),
        (f::ZERO_WEIGHT, "ZERO_WEIGHT"),
        (f::NEGATIVE_WEIGHT, "NEGATIVE_WEIGHT"),
        (f::CUTOUT_OUT_OF_RANGE, "CUTOUT_OUT_OF_RANGE"),
        (f::PSF_MISSING, "PSF_MISSING"),
        (f::PSF_SIZE_MISMATCH, "PSF_SIZE_MISMATCH"),
        (f::PSF_BAD, "PSF_BAD"),
        (f::PSF_MODEL_FAILED, "PSF_MODEL_FAILED"),
        (f::BAD_JACOBIAN, "BAD_JACOBIAN"),
        (f::SHAPE_MISMATCH, "SHAPE_MISMATCH"),
    ];
    let names: Vec<&str> = NAMES
        .iter()
        .filter(|(b, _)| flags & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if names.is_empty() {
        format!("{flags:#x}")
    } else {
        names.join("|")
    }
}

/// Where the PSF of a MEDS object comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MedsPsf {
    /// The file's `psf` HDU (an error flag when the file has none).
    #[default]
    FromFile,
    /// The built-in Roman PSF model, chosen per cutout by the file's `sca` column (for files
    /// such as roman_imsim's that carry no PSF images).
    Roman,
}

/// The MEDS part of a job: the files of one region in one shear realisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MedsJob {
    /// One MEDS file per band (paths on a filesystem shared with the workers).
    pub files: Vec<PathBuf>,
    /// PSF source.
    #[serde(default)]
    pub psf: MedsPsf,
    /// Whether cutout 0 (the coadd) is measured instead of the single-epoch cutouts 1...
    #[serde(default)]
    pub use_coadd: bool,
}

impl MedsJob {
    /// File row of every id (id → row), from the file's `id` column.
    ///
    /// # Errors
    /// [`crate::Error::File`] naming the file and row of an id outside `0..2^32` or repeated.
    pub fn index_of_id(
        path: &Path,
        ids: &[i64],
    ) -> crate::Result<std::collections::HashMap<u32, u32>> {
        let bad = |row: usize, msg: String| crate::Error::File {
            path: path.to_owned(),
            hdu: Some("object_data".into()),
            row: Some(row as u64),
            message: format!("column id: {msg}"),
        };
        let mut out = std::collections::HashMap::with_capacity(ids.len());
        for (row, &id) in ids.iter().enumerate() {
            let id = u32::try_from(id).map_err(|_| bad(row, format!("{id} not in 0..2^32")))?;
            if out.insert(id, row as u32).is_some() {
                return Err(bad(row, format!("id {id} appears twice")));
            }
        }
        Ok(out)
    }
}

/// Reads the `id` column of a MEDS file's `object_data` HDU (`.fits`, `.fits.gz`, `.fits.fz`).
///
/// # Errors
/// [`crate::Error::File`] naming the file (and HDU/column) when it cannot be read.
pub fn read_ids(path: &Path) -> crate::Result<Vec<i64>> {
    let err = |hdu: Option<&str>, what: &str, e: fitsio::errors::Error| crate::Error::File {
        path: path.to_owned(),
        hdu: hdu.map(String::from),
        row: None,
        message: format!("{what}: {e}"),
    };
    let mut f = fitsio::FitsFile::open(path).map_err(|e| err(None, "open", e))?;
    let hdu = f
        .hdu("object_data")
        .map_err(|e| err(Some("object_data"), "missing HDU", e))?;
    hdu.read_col::<i64>(&mut f, "id")
        .map_err(|e| err(Some("object_data"), "column id", e))
}

/// The metacal noise stream of one object (noise-symmetrisation field, fit guesses), the same
/// for simulated and MEDS jobs, so a MEDS file written from in-process renders is measured with
/// the same noise symmetrisation field as the simulation.
///
/// The key is (campaign seed, region, object) and deliberately *not* the variant: a
/// campaign's variants share every random draw, so paired experiments compare them on the same
/// noise (`shearfarm::stats::paired`). `_variant` is kept for the callers; the third key
/// element stays 0, which is what variant 0 always used, so the rows of variant 0 (and of every
/// single-variant campaign) are unchanged.
pub fn metacal_rng(seed: u64, region: u64, object: u32, _variant: usize) -> crate::SfRng {
    crate::SfRng::for_key(
        seed,
        crate::Purpose::MetacalNoise,
        &[region, object as u64, 0],
    )
}

/// Truth of a MEDS object: unknown, all NaN.
pub fn unknown_truth() -> crate::row::Truth {
    let nan = f64::NAN;
    crate::row::Truth {
        mag: nan,
        hlr: nan,
        g: [nan; 2],
        offset: [nan; 2],
        flux: nan,
    }
}

/// Five measurements all flagged with `f` (NaN shapes).
pub fn flagged(f: u32) -> [crate::row::ShapeMeasurement; 5] {
    let mut m = [crate::row::ShapeMeasurement::default(); 5];
    for x in &mut m {
        x.flags = f;
        x.g = [f64::NAN; 2];
    }
    m
}

/// Measures one object read from MEDS (`obs`, or the flag of a read failure) into a row.
#[allow(clippy::too_many_arguments)]
pub fn measure_read_object(
    obs: Result<(crate::MultiBandObsList, u16), u32>,
    cfg: &crate::measure::MeasureConfig,
    seed: u64,
    region: u64,
    realisation: u8,
    object: u32,
    variant: usize,
) -> crate::ShapeRow {
    let (mcal, stamp) = match obs {
        Ok((mb, stamp)) => {
            let mut rng = metacal_rng(seed, region, object, variant);
            (crate::measure::measure_object(&mb, cfg, &mut rng), stamp)
        }
        Err(f) => (flagged(f), 0),
    };
    crate::ShapeRow {
        region,
        realisation,
        object,
        variant: variant as u16,
        ring_twin: false,
        stamp,
        mcal,
        truth: unknown_truth(),
    }
}

/// A measurement configuration from TOML (the `[variants.measure]` table's fields).
///
/// # Errors
/// [`crate::Error::Config`] naming the offending field.
pub fn measure_config_from_toml(text: &str) -> crate::Result<crate::measure::MeasureConfig> {
    let cfg: crate::measure::MeasureConfig =
        toml::from_str(text).map_err(|e| crate::Error::Config {
            field: "measure".into(),
            message: e.to_string(),
        })?;
    cfg.validate()?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_index_rows_and_bad_ids_name_file_and_row() {
        let p = Path::new("/d/f.fits");
        let m = MedsJob::index_of_id(p, &[3, 0, 5]).unwrap();
        assert_eq!(m, [(3, 0), (0, 1), (5, 2)].into_iter().collect());
        assert!(MedsJob::index_of_id(p, &[]).unwrap().is_empty());
        let e = MedsJob::index_of_id(p, &[0, -1]).unwrap_err().to_string();
        assert!(e.contains("/d/f.fits") && e.contains("row 1"), "{e}");
        let e = MedsJob::index_of_id(p, &[2, 7, 2]).unwrap_err().to_string();
        assert!(e.contains("row 2") && e.contains("twice"), "{e}");
        assert!(MedsJob::index_of_id(p, &[1 << 32]).is_err());
    }

    #[test]
    fn read_failures_are_flagged_rows_with_unknown_truth() {
        let cfg = crate::measure::MeasureConfig::default();
        let r = measure_read_object(Err(crate::row::flags::BAD_INPUT), &cfg, 1, 2, 3, 4, 0);
        assert_eq!((r.region, r.realisation, r.object, r.stamp), (2, 3, 4, 0));
        assert_eq!(r.flags(), crate::row::flags::BAD_INPUT);
        assert!(r.truth.mag.is_nan() && r.mcal[0].g[0].is_nan());
    }

    #[test]
    fn measure_toml_errors_name_the_field() {
        let c = measure_config_from_toml("method = \"admom\"\n").unwrap();
        assert_eq!(c.method, crate::measure::Method::Admom);
        let e = measure_config_from_toml("[metacal]\nstep = -1.0\n").unwrap_err();
        assert!(e.to_string().contains("metacal.step"), "{e}");
        assert!(measure_config_from_toml("nope = 1\n").is_err());
    }
}
