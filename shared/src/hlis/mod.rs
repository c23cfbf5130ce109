//! The realistic Roman High Latitude Imaging Survey (HLIS) simulation (paper Sec. 3): a galaxy
//! population per region ([`population`]), the dithered, rotated exposures that see each object
//! ([`exposure`]) and the detector effects of each exposure ([`detector`]); [`sim`] renders one
//! object's epochs in every band for the farm (preset `roman-hlis`, `docs/hlis.md`).

pub mod detector;
pub mod exposure;
pub mod population;
pub mod sim;
