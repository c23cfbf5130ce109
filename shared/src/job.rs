//! Jobs: one region × one shear realisation, measured for every variant of the campaign.
//!
//! The coordinator and the worker exchange [`JobSpec`]s; a worker calls [`measure_object`]
//! for each (variant, object) — in parallel, in any order — and streams the rows back.

use crate::measure::MeasureConfig;
use crate::row::ShapeRow;
use crate::sim::SimSpec;
use serde::{Deserialize, Serialize};

/// The four shear realisations: (+g, 0), (−g, 0), (0, +g), (0, −g).
pub const N_REALISATIONS: u8 = 4;

/// The applied shear of realisation `r` for a shear magnitude `g`.
///
/// # Panics
/// If `r >= 4`.
pub fn realisation_shear(r: u8, g: f64) -> (f64, f64) {
    match r {
        0 => (g, 0.0),
        1 => (-g, 0.0),
        2 => (0.0, g),
        3 => (0.0, -g),
        _ => panic!("realisation {r} out of range 0..4"),
    }
}

/// One measurement variant: a simulation and a measurement (one row of the paper's Table 3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VariantSpec {
    /// Name shown in tables, e.g. `basic-0.02`.
    pub name: String,
    /// What is simulated.
    pub sim: SimSpec,
    /// How it is measured.
    pub measure: MeasureConfig,
}

/// One job: a region in one realisation, for every variant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobSpec {
    /// Campaign seed: every random draw is keyed by it.
    pub campaign_seed: u64,
    /// HEALPix nside=512 nested pixel index of the region.
    pub region: u64,
    /// Realisation index, 0..4.
    pub realisation: u8,
    /// Objects in the region (per variant).
    pub n_objects: u32,
    /// The campaign's variants.
    pub variants: Vec<VariantSpec>,
}

impl JobSpec {
    /// Total rows the job produces: `n_objects × variants`.
    pub fn n_rows(&self) -> u64 {
        self.n_objects as u64 * self.variants.len() as u64
    }
}

/// Measures one object of one variant. Pure: the same inputs give the same row, bit for bit.
///
/// PLACEHOLDER: until the science core is integrated this returns a deterministic synthetic
/// row (shapes from the object's random stream plus the applied shear), so the farm can be
/// built and tested; it is NOT a measurement.
pub fn measure_object(spec: &JobSpec, variant: usize, object: u32) -> ShapeRow {
    use crate::rng::{Purpose, SfRng};
    use crate::row::{ShapeMeasurement, Truth};
    let v = &spec.variants[variant];
    let (s1, s2) = realisation_shear(spec.realisation, v.sim.shear);
    let mut rng = SfRng::for_key(
        spec.campaign_seed,
        Purpose::Object,
        &[spec.region, object as u64, variant as u64],
    );
    let e = [0.27 * rng.normal(), 0.27 * rng.normal()];
    let mut mcal = [ShapeMeasurement::default(); 5];
    for (i, m) in mcal.iter_mut().enumerate() {
        let (d1, d2) = crate::row::MetacalType::ALL[i].shear(v.measure.step);
        m.g = [e[0] * 0.3 + s1 + d1, e[1] * 0.3 + s2 + d2];
        m.t = 1.0;
        m.flux = 1000.0;
        m.s2n = 50.0;
    }
    ShapeRow {
        region: spec.region,
        realisation: spec.realisation,
        object,
        variant: variant as u16,
        ring_twin: false,
        stamp: 64,
        mcal,
        truth: Truth {
            g: e,
            ..Default::default()
        },
    }
}
