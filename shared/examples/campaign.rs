//! PLACEHOLDER: in-process campaign runner (being implemented).
fn main() {}
