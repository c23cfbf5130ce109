//! The crate-level error type. Subsystems define their own enums and convert with `#[from]`.

use thiserror::Error;

/// Errors of the science core. Data-dependent failures (a fit that does not converge, a PSF
/// image that sums to zero, a non-square stamp for noise symmetrisation) are values, never panics.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// An array does not have the expected shape.
    #[error("{what} has shape {actual:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Which array.
        what: &'static str,
        /// Expected (nrow, ncol).
        expected: (usize, usize),
        /// Actual (nrow, ncol).
        actual: (usize, usize),
    },
    /// An input value is invalid (NaN pixels, zero PSF flux, a parameter out of range).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A configuration field is invalid; `field` names it as in the campaign file.
    #[error("invalid configuration `{field}`: {message}")]
    Config {
        /// Dotted field path, e.g. `sim.psf.hlr`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// Rendering failed.
    #[error("render: {0}")]
    Render(String),
    /// Metacalibration failed.
    #[error("metacal: {0}")]
    Metacal(String),
    /// A fit failed in a way that is not a flag on the result.
    #[error("fit: {0}")]
    Fit(String),
    /// A data file (MEDS, FITS catalog) cannot be read or written; names the file and, when
    /// known, the HDU (extension name) and the zero-offset row (object index or table row).
    #[error("{}", file_message(path, hdu.as_deref(), *row, message))]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// Extension name, e.g. `object_data` or `image_cutouts`.
        hdu: Option<String>,
        /// Zero-offset row of the table (for cutout HDUs: the object index).
        row: Option<u64>,
        /// What is wrong.
        message: String,
    },
}

fn file_message(
    path: &std::path::Path,
    hdu: Option<&str>,
    row: Option<u64>,
    message: &str,
) -> String {
    let mut s = path.display().to_string();
    if let Some(h) = hdu {
        s.push_str(&format!(", HDU `{h}`"));
    }
    if let Some(r) = row {
        s.push_str(&format!(", row {r}"));
    }
    s.push_str(": ");
    s.push_str(message);
    s
}

/// `Result` with the crate's [`Error`](enum@Error).
pub type Result<T, E = Error> = std::result::Result<T, E>;
