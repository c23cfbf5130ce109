//! Measuring one object: metacal, then PSF and galaxy fits, for every type.
//!
//! PLACEHOLDER (interface only, integrated once metacal and fit land).

use serde::{Deserialize, Serialize};

/// Which shape measurement runs on each metacal image.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// One-Gaussian PSF fit and `gauss` galaxy LM fit with the paper's priors (default).
    #[default]
    LmGauss,
    /// Adaptive moments (faster).
    Admom,
}

/// Measurement configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeasureConfig {
    /// Shape method.
    pub method: Method,
    /// Metacal shear step.
    pub step: f64,
    /// Noise symmetrisation (90°-rotated noise field).
    pub fixnoise: bool,
}

impl Default for MeasureConfig {
    fn default() -> Self {
        Self {
            method: Method::LmGauss,
            step: 0.01,
            fixnoise: true,
        }
    }
}
