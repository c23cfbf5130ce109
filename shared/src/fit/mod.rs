//! Gaussian-mixture models, Levenberg–Marquardt fits with priors, adaptive moments.
//!
//! PLACEHOLDER (interface only, being implemented).
