//! End-to-end tests (being implemented).
