//! Drawing profiles onto stamps: FFT with analytic k-values, point sampling, noise, photometry.
//!
//! PLACEHOLDER (interface only, being implemented).
