//! Metacalibration (ngmix recipe, psf = 'gauss' / 'azgauss').
//!
//! PLACEHOLDER (interface only, being implemented).
