//! Errors of converting wire messages into domain types.

/// A wire message that cannot be turned into a domain value.
#[derive(Debug, thiserror::Error)]
pub enum ProtoError {
    /// A required message field was absent.
    #[error("missing field `{field}`")]
    Missing {
        /// Dotted field path, e.g. `grant.spec`.
        field: &'static str,
    },
    /// A column of a row batch had the wrong number of entries.
    #[error("column `{field}` has {actual} entries, expected {expected}")]
    ColumnLength {
        /// Column path, e.g. `noshear.g1`.
        field: String,
        /// Rows in the batch (length of `region`).
        expected: usize,
        /// Entries found.
        actual: usize,
    },
    /// A value does not fit the domain type.
    #[error("field `{field}` value {value} out of range")]
    OutOfRange {
        /// Field path.
        field: &'static str,
        /// Offending value.
        value: u64,
    },
    /// A JSON-encoded field failed to decode.
    #[error("field `{field}` is not valid JSON for its type: {source}")]
    Json {
        /// Field path.
        field: &'static str,
        /// The decoder's error.
        #[source]
        source: serde_json::Error,
    },
    /// An enum field holds an unknown or unspecified value.
    #[error("field `{field}` has unknown enum value {value}")]
    UnknownEnum {
        /// Field path.
        field: &'static str,
        /// Raw value.
        value: i32,
    },
}
