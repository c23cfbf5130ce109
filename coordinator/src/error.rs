//! Coordinator errors, and their single mapping to gRPC status codes.

use crate::book::BookError;
use std::path::PathBuf;

/// A campaign file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// The file could not be read.
    #[error("cannot read campaign file {path} (check the path)")]
    Read {
        /// Path.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax or type error (names the key and line).
    #[error("campaign file: {0}")]
    Parse(#[source] Box<toml::de::Error>),
    /// A field has an invalid value.
    #[error("campaign field `{field}`: {reason}")]
    Invalid {
        /// Dotted field path, e.g. `lease.ttl_s`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// An error of a campaign file, with the file and (when known) the `:line:column` and the
    /// offending line (`campaign::position`).
    #[error("{}{at}: {message}", path.display())]
    File {
        /// The campaign file.
        path: PathBuf,
        /// `:line:column`, or empty.
        at: String,
        /// The error, with the offending line.
        message: String,
    },
}

/// Errors of the persistent state.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// sled failed (I/O, or corruption detected by sled itself).
    #[error("state database: {0}")]
    Sled(#[from] sled::Error),
    /// A stored value failed its CRC or version check, or did not decode.
    #[error("state database is corrupt: {keyspace} entry {key}: {reason}")]
    Corrupt {
        /// Keyspace (tree).
        keyspace: &'static str,
        /// Key (hex).
        key: String,
        /// What failed.
        reason: String,
    },
    /// A sled transaction aborted.
    #[error("state transaction failed: {0}")]
    Transaction(String),
}

/// Errors of reading or writing row files.
#[derive(Debug, thiserror::Error)]
pub enum RowFileError {
    /// I/O failure.
    #[error("row file {path}: {source}")]
    Io {
        /// Path.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a valid row file.
    #[error("row file {path} is corrupt: {reason}")]
    Corrupt {
        /// Path.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

/// Everything the coordinator can fail with.
#[derive(Debug, thiserror::Error)]
pub enum CoordinatorError {
    /// Campaign file problem.
    #[error(transparent)]
    Campaign(#[from] CampaignError),
    /// Persistent state problem.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Row file problem.
    #[error(transparent)]
    RowFile(#[from] RowFileError),
    /// A lease-bound call refused by the state machine.
    #[error(transparent)]
    Book(#[from] BookError),
    /// A wire message that does not decode.
    #[error("bad request: {0}")]
    Proto(#[from] shearfarm_proto::ProtoError),
    /// A request that is well-formed but wrong (e.g. an upload with a bad digest).
    #[error("invalid {what}: {reason}")]
    Invalid {
        /// What was checked (`upload`, `register`...).
        what: &'static str,
        /// Why it was refused.
        reason: String,
    },
    /// The worker speaks another protocol version.
    #[error("protocol version mismatch: worker {worker}, coordinator {coordinator}")]
    ProtocolVersion {
        /// Worker's version.
        worker: u32,
        /// Ours.
        coordinator: u32,
    },
    /// The state directory does not match the campaign, is lost, or is unusable.
    #[error("state directory {dir}: {reason}")]
    State {
        /// The state directory.
        dir: PathBuf,
        /// What is wrong and what to do.
        reason: String,
    },
    /// Other I/O (output files, TLS material, token file).
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The gRPC server failed.
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// A blocking task panicked or was cancelled.
    #[error("internal task failed: {0}")]
    Task(String),
}

impl CoordinatorError {
    /// An `Invalid` upload error.
    pub fn upload(reason: impl Into<String>) -> Self {
        CoordinatorError::Invalid {
            what: "upload",
            reason: reason.into(),
        }
    }
}

/// The one mapping from coordinator errors to gRPC status codes.
impl From<CoordinatorError> for tonic::Status {
    fn from(e: CoordinatorError) -> Self {
        use tonic::Code;
        let code = match &e {
            CoordinatorError::Book(b) => match b {
                BookError::UnknownJob { .. } => Code::NotFound,
                BookError::StaleEpoch { .. }
                | BookError::NotHolder { .. }
                | BookError::WrongState { .. } => Code::FailedPrecondition,
                BookError::UploadInProgress { .. } => Code::Aborted,
            },
            CoordinatorError::Proto(_) | CoordinatorError::Invalid { .. } => Code::InvalidArgument,
            CoordinatorError::ProtocolVersion { .. } => Code::FailedPrecondition,
            CoordinatorError::Campaign(_) => Code::FailedPrecondition,
            CoordinatorError::Store(StoreError::Corrupt { .. })
            | CoordinatorError::RowFile(RowFileError::Corrupt { .. }) => Code::DataLoss,
            CoordinatorError::Store(_)
            | CoordinatorError::RowFile(_)
            | CoordinatorError::State { .. }
            | CoordinatorError::Io { .. }
            | CoordinatorError::Transport(_)
            | CoordinatorError::Task(_) => Code::Internal,
        };
        tonic::Status::new(code, e.to_string())
    }
}

/// Coordinator result.
pub type Result<T, E = CoordinatorError> = std::result::Result<T, E>;
