//! PLACEHOLDER: generated gRPC code and conversions (being implemented).
