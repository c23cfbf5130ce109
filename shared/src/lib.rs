//! # shearfarm: the science core
//!
//! Everything a worker needs to turn a sky region into metacalibrated shape measurements, and
//! everything the coordinator needs to turn those into the multiplicative and additive shear
//! bias (m, c) with bootstrap errors. Pure and synchronous: no async runtime, network or
//! database dependency.
//!
//! ## Layout
//! * [`image`], [`jacobian`], [`observation`]: pixel arrays, local WCS, observation lists.
//! * [`shape`]: ellipticity conventions and shear algebra.
//! * [`profile`], [`render`]: analytic profiles and PSFs, drawing by FFT and point sampling.
//! * [`metacal`]: deconvolve, shear, reconvolve; noise symmetrisation.
//! * [`fit`]: Gaussian mixtures, Levenberg–Marquardt, priors, adaptive moments.
//! * [`campaign`]: the campaign file, its validation and its job list (shared by the
//!   coordinator and batch-mode workers).
//! * [`sim`]: HEALPix regions, deterministic objects, presets of the paper's Table 3.
//! * [`stats`]: response, m and c, paired bootstrap.
//! * [`row`]: the shape row a worker streams back.
//! * [`rng`]: named counter-based random streams.
//!
//! ## Conventions
//! These follow ngmix and MEDS exactly:
//! * pixel arrays are row-major `[row][col]`; positions are zero-offset (the centre of the
//!   first pixel is (0, 0)); the true centre of an `n × n` stamp is `((n−1)/2, (n−1)/2)`;
//! * a local affine WCS maps pixel offsets to sky offsets in arcsec:
//!   `u = dudrow·Δrow + dudcol·Δcol`, `v = dvdrow·Δrow + dvdcol·Δcol`; GalSim's x is u (col)
//!   and y is v (row);
//! * shapes are the reduced-shear ellipticity g; `T = Irr + Icc` in arcsec²; shear composition
//!   is `(g + s)/(1 + s* g)`; the reduced-shear matrix is
//!   `(1 − g²)^(−1/2) [[1 + g1, g2], [g2, 1 − g1]]` acting on (u, v);
//! * Fourier transforms use `f̃(k) = ∫ f(x) e^{−i k·x} d²x` with k in rad/arcsec, so
//!   `f̃(0)` is the flux;
//! * fluxes are in electrons unless a field says otherwise; magnitudes are AB.
#![warn(missing_docs)]

pub mod campaign;
pub mod catalog;
pub mod coadd;
pub mod error;
pub mod fit;
pub mod hlis;
pub mod image;
pub mod input;
pub mod jacobian;
pub mod job;
pub mod job_meds;
pub mod measure;
pub mod meds;
pub mod metacal;
pub mod observation;
pub mod profile;
pub mod render;
pub mod rng;
pub mod roman;
pub mod row;
pub(crate) mod scratch;
pub mod shape;
pub mod sim;
pub mod stats;

pub use error::{Error, Result};
pub use image::Image;
pub use jacobian::Jacobian;
pub use observation::{MultiBandObsList, ObsList, Observation, PsfObs};
pub use rng::{Purpose, SfRng};
pub use row::{MetacalType, ShapeMeasurement, ShapeRow, Truth};
