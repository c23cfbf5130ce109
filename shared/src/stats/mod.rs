//! Shear-bias estimators (m, c) and the paired bootstrap.
//!
//! PLACEHOLDER (interface only, being implemented).
