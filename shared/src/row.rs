//! Shape rows: what a worker streams back for each object, and what the estimator consumes.

use serde::{Deserialize, Serialize};

/// The five metacal image types, in the order used by every array indexed by type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum MetacalType {
    /// No applied shear (reconvolved with the 1p target).
    NoShear = 0,
    /// (+step, 0).
    P1 = 1,
    /// (−step, 0).
    M1 = 2,
    /// (0, +step).
    P2 = 3,
    /// (0, −step).
    M2 = 4,
}

impl MetacalType {
    /// All five types in array order.
    pub const ALL: [MetacalType; 5] = [
        MetacalType::NoShear,
        MetacalType::P1,
        MetacalType::M1,
        MetacalType::P2,
        MetacalType::M2,
    ];

    /// The DES/ngmix suffix: `noshear`, `1p`, `1m`, `2p`, `2m`.
    pub fn name(self) -> &'static str {
        match self {
            MetacalType::NoShear => "noshear",
            MetacalType::P1 => "1p",
            MetacalType::M1 => "1m",
            MetacalType::P2 => "2p",
            MetacalType::M2 => "2m",
        }
    }

    /// The applied metacal shear for a step `s`.
    pub fn shear(self, step: f64) -> (f64, f64) {
        match self {
            MetacalType::NoShear => (0.0, 0.0),
            MetacalType::P1 => (step, 0.0),
            MetacalType::M1 => (-step, 0.0),
            MetacalType::P2 => (0.0, step),
            MetacalType::M2 => (0.0, -step),
        }
    }
}

/// Named flag bits of a [`ShapeMeasurement`] (and of the whole object in [`ShapeRow::flags`]).
pub mod flags {
    /// The PSF fit failed.
    pub const PSF_FAILURE: u32 = 1 << 0;
    /// The galaxy fit failed to converge (all retries).
    pub const GAL_FAILURE: u32 = 1 << 1;
    /// The covariance matrix was singular or not positive definite.
    pub const BAD_COVARIANCE: u32 = 1 << 2;
    /// Metacalibration failed (e.g. a PSF image that sums to zero).
    pub const METACAL_FAILURE: u32 = 1 << 3;
    /// The input had non-finite pixels.
    pub const NONFINITE_INPUT: u32 = 1 << 4;
    /// Every pixel had zero weight.
    pub const ZERO_WEIGHT: u32 = 1 << 5;
    /// Noise symmetrisation needs a square stamp.
    pub const NOT_SQUARE: u32 = 1 << 6;
    /// The fit hit the iteration limit.
    pub const MAXITER: u32 = 1 << 7;
    /// |g| ≥ 1 or T ≤ 0 at the solution.
    pub const RANGE_ERROR: u32 = 1 << 8;
    /// Adaptive moments: centroid moved more than the allowed shift.
    pub const CEN_SHIFT: u32 = 1 << 9;
    /// Rendering the object failed.
    pub const RENDER_FAILURE: u32 = 1 << 10;
    /// The input could not be read (MEDS cutout missing, dtype wrong...).
    pub const BAD_INPUT: u32 = 1 << 11;
    /// The fit stopped without converging and without reaching its evaluation limit (the
    /// damped normal equations unsolvable, the LM damping beyond 1e300, steps negligible only
    /// because the damping grew, or MINPACK tolerances below machine precision).
    pub const FIT_STALLED: u32 = 1 << 12;
    /// The fit is pinned against a flat-prior bound (T, a flux) or |g| → 1: the undamped
    /// Gauss–Newton step from its end point leaves the allowed range.
    pub const AT_BOUND: u32 = 1 << 13;
    /// With [`BAD_INPUT`]: the MEDS object has no single-epoch cutout (only the coadd slot,
    /// cutout 0, as in coadd-only MEDS files) and the coadd was not asked for
    /// (`--use-coadd`, `[source] use_coadd = true`).
    pub const NO_EPOCH_CUTOUTS: u32 = 1 << 14;
    /// A band the variant measures (`measure.input.bands`) has no observation of the object
    /// (off every SCA in that band; the paper's flag 3).
    pub const MISSING_BAND: u32 = 1 << 15;
    /// A band the variant measures has no usable epoch (each has fewer good pixels than
    /// `measure.input.min_good_fraction`, or sums to zero; the paper's flag 5).
    pub const NO_USABLE_EPOCH: u32 = 1 << 16;

    /// `(bit, name)` pairs, for reports and FITS headers.
    pub const NAMES: &[(u32, &str)] = &[
        (PSF_FAILURE, "PSF_FAILURE"),
        (GAL_FAILURE, "GAL_FAILURE"),
        (BAD_COVARIANCE, "BAD_COVARIANCE"),
        (METACAL_FAILURE, "METACAL_FAILURE"),
        (NONFINITE_INPUT, "NONFINITE_INPUT"),
        (ZERO_WEIGHT, "ZERO_WEIGHT"),
        (NOT_SQUARE, "NOT_SQUARE"),
        (MAXITER, "MAXITER"),
        (RANGE_ERROR, "RANGE_ERROR"),
        (CEN_SHIFT, "CEN_SHIFT"),
        (RENDER_FAILURE, "RENDER_FAILURE"),
        (BAD_INPUT, "BAD_INPUT"),
        (FIT_STALLED, "FIT_STALLED"),
        (AT_BOUND, "AT_BOUND"),
        (NO_EPOCH_CUTOUTS, "NO_EPOCH_CUTOUTS"),
        (MISSING_BAND, "MISSING_BAND"),
        (NO_USABLE_EPOCH, "NO_USABLE_EPOCH"),
    ];

    /// What to do about flag bits that have a fix on the user's side (`None` for the
    /// measurement's own failures).
    pub fn hint(flags: u32) -> Option<&'static str> {
        if flags & NO_EPOCH_CUTOUTS != 0 {
            Some(
                "the MEDS objects have only the coadd cutout (index 0): measure the coadd with `--use-coadd` (campaigns: `use_coadd = true` in [source])",
            )
        } else if flags & BAD_INPUT != 0 {
            Some(
                "the input could not be read: `shearfarm-worker measure-meds FILE` prints the reason per object",
            )
        } else {
            None
        }
    }

    /// Human-readable names of the set bits, `|`-separated (`"0"` when none).
    pub fn describe(flags: u32) -> String {
        if flags == 0 {
            return "0".into();
        }
        let names: Vec<&str> = NAMES
            .iter()
            .filter(|(b, _)| flags & b != 0)
            .map(|(_, n)| *n)
            .collect();
        names.join("|")
    }
}

/// The shape measurement of one object in one metacal type.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShapeMeasurement {
    /// Reduced-shear ellipticity (g1, g2) of the fitted model (for adaptive moments: e→g).
    pub g: [f64; 2],
    /// Covariance of g: `[c11, c12, c22]`.
    pub g_cov: [f64; 3],
    /// Pre-PSF size `T = Irr + Icc` in arcsec².
    pub t: f64,
    /// Error on T.
    pub t_err: f64,
    /// Flux (electrons), summed over bands when several.
    pub flux: f64,
    /// Error on the flux.
    pub flux_err: f64,
    /// ngmix's s2n: `Σ d m w / sqrt(Σ m² w)`.
    pub s2n: f64,
    /// PSF ellipticity (g1, g2) of the fitted PSF model (mean over epochs).
    pub psf_g: [f64; 2],
    /// PSF size T in arcsec² (mean over epochs).
    pub psf_t: f64,
    /// Number of iterations (LM function evaluations, or admom iterations).
    pub n_iter: u32,
    /// Flag bits, see [`flags`].
    pub flags: u32,
}

/// Truth values of a simulated object (NaN when reading real data).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// AB magnitude.
    pub mag: f64,
    /// Half-light radius in arcsec.
    pub hlr: f64,
    /// Intrinsic ellipticity (g convention) before the applied shear.
    pub g: [f64; 2],
    /// Sub-pixel offset (row, col) of the object centre from the stamp's true centre, pixels.
    pub offset: [f64; 2],
    /// Total flux in electrons.
    pub flux: f64,
}

/// One object's measurement in one job: the row a worker streams back.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShapeRow {
    /// HEALPix nested pixel (or MEDS region id).
    pub region: u64,
    /// Shear realisation index 0..4: (+g,0), (−g,0), (0,+g), (0,−g).
    pub realisation: u8,
    /// Object index within the region (the id used to pair realisations).
    pub object: u32,
    /// Index of the measurement variant within the campaign.
    pub variant: u16,
    /// Whether this object is the 90°-rotated ring twin of `object - 1`.
    pub ring_twin: bool,
    /// Stamp size in pixels.
    pub stamp: u16,
    /// One measurement per metacal type, indexed by [`MetacalType`] as `usize`.
    pub mcal: [ShapeMeasurement; 5],
    /// Truth values (simulations only).
    pub truth: Truth,
}

impl ShapeRow {
    /// OR of the flags of all five types.
    pub fn flags(&self) -> u32 {
        self.mcal.iter().fold(0, |f, m| f | m.flags)
    }

    /// The measurement of one type.
    pub fn get(&self, t: MetacalType) -> &ShapeMeasurement {
        &self.mcal[t as usize]
    }
}
