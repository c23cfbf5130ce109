//! The realistic Roman High Latitude Imaging Survey (HLIS) simulation (paper Sec. 3): a galaxy
//! population per region ([`population`]), the dithered, rotated exposures that see each object
//! ([`exposure`]) and the detector effects of each exposure ([`detector`]).

pub mod detector;
pub mod exposure;
pub mod population;
pub mod sim;
