//! The simple-simulation model: regions, deterministic objects, presets.
//!
//! PLACEHOLDER (interface only, being implemented).
