//! Conversions between `pb` wire types and `shearfarm` domain types, one file per area.

pub mod job;
pub mod rows;
