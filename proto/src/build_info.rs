//! What build a process is, so that rows, logs and `Register` can say which code made them.
//!
//! - [`SPEC_SCHEMA`]: the version of the job-spec encoding (the JSON of `shearfarm::job::JobSpec`
//!   and the measurement config inside it). A worker whose schema differs from the coordinator's
//!   cannot be trusted to decode a job the same way, so `Register` refuses it. Bump it whenever a
//!   field of the job spec is added, removed or changes meaning.
//! - [`BUILD`]: a human-readable build identity, `<package version>+g<git revision>` for release
//!   builds made inside a git checkout, `<package version>+dev` for debug builds (whose revision
//!   is not tracked, so that every commit does not rebuild the workspace), or the value of
//!   `SHEARFARM_BUILD_REV` at build time when set. It is informational: two builds with the same
//!   [`SPEC_SCHEMA`] and protocol version work together.

/// Version of the job-spec schema (see the module docs). 0 means unset and is never valid.
pub const SPEC_SCHEMA: u32 = 1;

/// The build identity (see the module docs).
pub const BUILD: &str = env!("SHEARFARM_BUILD");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn build_names_the_package_version() {
        assert!(BUILD.starts_with(env!("CARGO_PKG_VERSION")), "{BUILD}");
        assert!(BUILD.len() > env!("CARGO_PKG_VERSION").len() + 1, "{BUILD}");
        assert_ne!(SPEC_SCHEMA, 0);
    }
}
