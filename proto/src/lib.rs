//! Wire types of shearfarm (gRPC package `shearfarm.v1`) and every conversion between them and
//! the `shearfarm` domain types.
//!
//! # Layout
//! - [`pb`]: the code generated from `proto/shearfarm/v1/shearfarm.proto` (messages, enums,
//!   `worker_server`/`worker_client`, `campaign_server`/`campaign_client`).
//! - [`convert`]: conversions, one file per area ([`convert::job`]: [`JobKey`], job specs;
//!   [`convert::rows`]: shape rows ↔ columnar batches).
//! - [`digest`]: the canonical fixed-size encoding of a row and the row digest (CRC-32) that
//!   upload trailers and row files carry.
//! - [`rowfile`]: the row-file format (header with key, build, schema and digest), written by
//!   the coordinator from an upload and by a worker running a job on its own (batch mode).
//! - [`build_info`]: the build identity and job-spec schema version that `Register` checks and
//!   row files carry.
//! - [`ProtoError`]: why a wire message could not be decoded.
//!
//! # Changing the protocol
//! Add fields compatibly; bump [`PROTOCOL_VERSION`] when an old worker can no longer talk to a
//! new coordinator; a breaking wire change gets a new package (`shearfarm.v2`) in a new
//! directory.
#![warn(missing_docs)]

/// Generated messages, enums and service stubs of `shearfarm.v1`.
pub mod pb {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("shearfarm.v1");
}

pub mod build_info;
pub mod convert;
pub mod digest;
mod error;
pub mod rowfile;
pub mod testing;

pub use convert::job::JobKey;
pub use error::ProtoError;

/// Protocol version, checked in `Register` (FAILED_PRECONDITION on mismatch). 0 means unset and
/// is never valid. Bump it when a worker built from an older commit can no longer work with the
/// coordinator (changed semantics of an existing field, a new required step).
pub const PROTOCOL_VERSION: u32 = 1;

/// Maximum encoded gRPC message size, bytes, used for both decoding and encoding on the
/// coordinator's services and the clients.
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024 * 1024;

/// Rows per `RowBatch` workers should send: about 2.6 MB per message, well under
/// [`MAX_MESSAGE_BYTES`].
pub const DEFAULT_BATCH_ROWS: usize = 4096;

/// The encoded `FileDescriptorSet` of `shearfarm.v1`, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("shearfarm_descriptor");

/// The gRPC service names, for health reporting.
pub mod service_names {
    /// Fully qualified name of the worker service.
    pub const WORKER: &str = "shearfarm.v1.Worker";
    /// Fully qualified name of the user service.
    pub const CAMPAIGN: &str = "shearfarm.v1.Campaign";
}
