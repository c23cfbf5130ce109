//! Measuring one object: metacal, then PSF and galaxy fits, for every type.
//!
//! PLACEHOLDER (interface only, integrated once metacal and fit land).
