//! Compiles the API's protos with protox (no system protoc needed) and keeps
//! the encoded descriptor set for gRPC reflection.

use std::path::PathBuf;

use protox::prost::Message;

const PROTOS: &[&str] = &[
    "proto/actionpriors/v1/types.proto",
    "proto/actionpriors/v1/learning.proto",
    "proto/actionpriors/v1/domains.proto",
    "proto/actionpriors/v1/priors.proto",
    "proto/actionpriors/v1/sessions.proto",
    "proto/actionpriors/v1/runs.proto",
    "proto/actionpriors/v1/admin.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    for proto in PROTOS {
        println!("cargo:rerun-if-changed={proto}");
    }
    let fds = protox::compile(PROTOS, ["proto"])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("actionpriors_descriptor.bin"),
        fds.encode_to_vec(),
    )?;
    tonic_prost_build::configure()
        .codec_path("crate::service::grpc::codec::ProtoCodec")
        .compile_fds(fds)?;
    Ok(())
}
