//! The simple-simulation model: regions, deterministic objects, presets.
//!
//! PLACEHOLDER (interface only, being implemented): `SimSpec` will grow the full set of fields
//! (galaxy and PSF models, magnitudes, sizes, ellipticity, stamp rule, ring twins).

use serde::{Deserialize, Serialize};

/// A simulation specification (plain data; a campaign file can override any field).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSpec {
    /// Magnitude of the applied shear in each realisation.
    pub shear: f64,
}

/// The named presets of the paper's Table 3.
pub const PRESETS: &[&str] = &["basic-0.02", "basic-0.05", "basic-0.1", "doublesky-0.02"];

/// A preset by name.
pub fn preset(name: &str) -> Option<SimSpec> {
    let shear = match name {
        "basic-0.02" | "doublesky-0.02" => 0.02,
        "basic-0.05" => 0.05,
        "basic-0.1" => 0.1,
        _ => return None,
    };
    Some(SimSpec { shear })
}
