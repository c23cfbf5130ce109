//! Generates the shearfarm.v1 messages and services into OUT_DIR, plus the file descriptor set
//! served by gRPC reflection. Uses the vendored `protoc` unless `PROTOC` is set.

use std::path::PathBuf;

const PROTOS: &[&str] = &["proto/shearfarm/v1/shearfarm.proto"];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if std::env::var_os("PROTOC").is_none() {
        let protoc = protoc_bin_vendored::protoc_bin_path()?;
        // SAFETY: build scripts are single-threaded at this point; nothing else reads the
        // environment concurrently.
        unsafe { std::env::set_var("PROTOC", protoc) };
    }
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("shearfarm_descriptor.bin"))
        .compile_protos(PROTOS, &["proto"])?;
    for p in PROTOS {
        println!("cargo:rerun-if-changed={p}");
    }
    println!("cargo:rerun-if-env-changed=PROTOC");
    println!("cargo:rustc-env=SHEARFARM_BUILD={}", build_identity());
    Ok(())
}

/// `<version>+g<rev>` (release builds in a git checkout), `<version>+dev` (debug builds), or
/// `<version>+<SHEARFARM_BUILD_REV>`. Only release builds watch the git HEAD, so that commits do
/// not rebuild every dependent crate during development.
fn build_identity() -> String {
    let version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    println!("cargo:rerun-if-env-changed=SHEARFARM_BUILD_REV");
    if let Ok(rev) = std::env::var("SHEARFARM_BUILD_REV") {
        return format!("{version}+{rev}");
    }
    if std::env::var("PROFILE").as_deref() != Ok("release") {
        return format!("{version}+dev");
    }
    let git = |args: &[&str]| -> Option<String> {
        let out = std::process::Command::new("git").args(args).output().ok()?;
        out.status
            .success()
            .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
            .filter(|s| !s.is_empty())
    };
    for path in ["HEAD", "packed-refs"] {
        // A missing file would make cargo rerun this script on every build.
        if let Some(p) = git(&["rev-parse", "--path-format=absolute", "--git-path", path])
            .filter(|p| std::path::Path::new(p).exists())
        {
            println!("cargo:rerun-if-changed={p}");
        }
    }
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"])
        .and_then(|r| git(&["rev-parse", "--path-format=absolute", "--git-path", &r]))
        .filter(|p| std::path::Path::new(p).exists())
    {
        println!("cargo:rerun-if-changed={r}");
    }
    match git(&["rev-parse", "--short=12", "HEAD"]) {
        Some(rev) => format!("{version}+g{rev}"),
        None => format!("{version}+unknown"),
    }
}
