//! Deterministic sample values for tests of this crate and its users (not measurements).

use shearfarm::job::{JobSpec, VariantSpec};
use shearfarm::row::{ShapeMeasurement, ShapeRow, Truth};

/// A row with distinct, deterministic, finite values in every field (test fixture).
pub fn sample_row(region: u64, realisation: u8, object: u32, variant: u16) -> ShapeRow {
    let base =
        (region as f64) * 1e-3 + realisation as f64 * 0.1 + object as f64 * 1e-2 + variant as f64;
    let mut mcal = [ShapeMeasurement::default(); 5];
    for (i, m) in mcal.iter_mut().enumerate() {
        let b = base + i as f64 * 0.5;
        m.g = [0.01 * b, -0.02 * b];
        m.g_cov = [1e-4 + b * 1e-6, 2e-6, 1.1e-4];
        m.t = 0.3 + b * 1e-3;
        m.t_err = 0.01;
        m.flux = 1000.0 + b;
        m.flux_err = 30.0;
        m.s2n = 40.0 + b;
        m.psf_g = [0.001, -0.002];
        m.psf_t = 0.08;
        m.n_iter = 10 + i as u32;
        m.flags = 0;
    }
    ShapeRow {
        region,
        realisation,
        object,
        variant,
        ring_twin: object % 2 == 1,
        stamp: 48,
        mcal,
        truth: Truth {
            mag: 23.5,
            hlr: 0.4,
            g: [0.1, -0.05],
            offset: [0.25, -0.5],
            flux: 1234.5,
        },
    }
}

/// A one-variant job spec (preset `basic-0.02`, default measurement) for tests.
pub fn sample_spec(region: u64, realisation: u8, n_objects: u32) -> JobSpec {
    JobSpec {
        campaign_seed: 20261212,
        region,
        realisation,
        n_objects,
        variants: vec![VariantSpec {
            name: "basic-0.02".into(),
            sim: shearfarm::sim::preset("basic-0.02").expect("preset exists"),
            measure: Default::default(),
        }],
        meds: None,
    }
}
