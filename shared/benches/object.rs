//! PLACEHOLDER: per-object benchmark (being implemented).
fn main() {}
