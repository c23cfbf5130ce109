//! Bearer-token authentication: the server-side interceptor, the client-side one, and token
//! loading (`--token-file` or the `SHEARFARM_TOKEN` environment variable — never the command
//! line, which `ps` shows).
//!
//! When a token is configured, every RPC of the Worker and Campaign services must carry
//! `authorization: Bearer <token>`; otherwise it fails with UNAUTHENTICATED. Health and
//! reflection stay open so probes and `grpcurl list` work without the secret.

use crate::error::CoordinatorError;
use std::path::Path;
use std::sync::Arc;
use tonic::metadata::MetadataValue;
use tonic::{Request, Status};

/// Environment variable holding the token when no file is given.
pub const TOKEN_ENV: &str = "SHEARFARM_TOKEN";

/// Loads the token: the file's contents (trimmed) if given, else `SHEARFARM_TOKEN`, else none.
///
/// # Errors
/// The file cannot be read or is empty.
pub fn load_token(file: Option<&Path>) -> Result<Option<String>, CoordinatorError> {
    if let Some(p) = file {
        let t = std::fs::read_to_string(p).map_err(|source| CoordinatorError::Io {
            what: format!("reading token file {}", p.display()),
            source,
        })?;
        let t = t.trim().to_owned();
        if t.is_empty() {
            return Err(CoordinatorError::Invalid {
                what: "token file",
                reason: format!("{} is empty", p.display()),
            });
        }
        return Ok(Some(t));
    }
    Ok(std::env::var(TOKEN_ENV)
        .ok()
        .map(|t| t.trim().to_owned())
        .filter(|t| !t.is_empty()))
}

fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Server-side check: with a token configured, requires `authorization: Bearer <token>`.
#[derive(Clone)]
pub struct RequireToken {
    token: Option<Arc<str>>,
}

impl RequireToken {
    /// A check for `token` (None: everything passes).
    pub fn new(token: Option<String>) -> Self {
        RequireToken {
            token: token.map(Into::into),
        }
    }

    /// Checks a request's metadata.
    #[allow(clippy::result_large_err)]
    pub fn check<T>(&self, req: &Request<T>) -> Result<(), Status> {
        let Some(expected) = &self.token else {
            return Ok(());
        };
        let got = req
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .ok_or_else(|| Status::unauthenticated("missing bearer token"))?;
        if ct_eq(got.trim().as_bytes(), expected.as_bytes()) {
            Ok(())
        } else {
            Err(Status::unauthenticated("invalid bearer token"))
        }
    }
}

impl tonic::service::Interceptor for RequireToken {
    fn call(&mut self, req: Request<()>) -> Result<Request<()>, Status> {
        self.check(&req)?;
        Ok(req)
    }
}

/// Client-side interceptor adding `authorization: Bearer <token>` when a token is set.
#[derive(Clone)]
pub struct AttachToken {
    value: Option<MetadataValue<tonic::metadata::Ascii>>,
}

impl AttachToken {
    /// An interceptor for `token`.
    ///
    /// # Errors
    /// The token is not valid header text.
    pub fn new(token: Option<&str>) -> Result<Self, CoordinatorError> {
        let value = match token {
            Some(t) => {
                Some(
                    format!("Bearer {t}")
                        .parse()
                        .map_err(|_| CoordinatorError::Invalid {
                            what: "token",
                            reason: "not valid HTTP header text".into(),
                        })?,
                )
            }
            None => None,
        };
        Ok(AttachToken { value })
    }
}

impl tonic::service::Interceptor for AttachToken {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.value {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::service::Interceptor;

    #[test]
    fn token_check() {
        let mut open = RequireToken::new(None);
        assert!(open.call(Request::new(())).is_ok());
        let mut req_tok = RequireToken::new(Some("s3cret".into()));
        let e = req_tok.call(Request::new(())).unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
        let mut attach = AttachToken::new(Some("s3cret")).unwrap();
        let r = attach.call(Request::new(())).unwrap();
        assert!(req_tok.call(r).is_ok());
        let mut wrong = AttachToken::new(Some("s3cre7")).unwrap();
        let e = req_tok
            .call(wrong.call(Request::new(())).unwrap())
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
        assert!(!ct_eq(b"ab", b"abc"));
    }

    #[test]
    fn token_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("t");
        std::fs::write(&p, "abc\n").unwrap();
        assert_eq!(load_token(Some(&p)).unwrap().as_deref(), Some("abc"));
        std::fs::write(&p, "  \n").unwrap();
        assert!(load_token(Some(&p)).is_err());
        assert!(load_token(Some(&d.path().join("missing"))).is_err());
    }
}
