//! Compiles the `.proto` files with protox (pure Rust, no system `protoc`) and generates the
//! prost messages and tonic services with tonic-prost-build.
//!
//! Adding a service is one line in `PROTOS`.

use std::path::Path;

/// Every `.proto` file, relative to `proto/`.
const PROTOS: &[&str] = &[
    "hwr/replay/v1/replay.proto",
    "hwr/learner/v1/learner.proto",
    "tensorboard/event.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new("proto");
    for file in PROTOS {
        println!("cargo:rerun-if-changed={}", root.join(file).display());
    }
    let fds = protox::compile(PROTOS, [root])?;
    tonic_prost_build::configure()
        // `bytes` fields decode as `bytes::Bytes`: slices of the receive buffer, no copy.
        .bytes(".")
        .compile_fds(fds)?;
    Ok(())
}
