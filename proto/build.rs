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
    Ok(())
}
