//! The connection to the coordinator: channel, bearer token, message size limits.

use shearfarm_proto::pb::worker_client::WorkerClient;
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};
use tonic::{Request, Status};

/// Adds `authorization: Bearer <token>` to every call when a token is configured.
#[derive(Clone, Debug, Default)]
pub struct BearerToken {
    header: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
}

impl BearerToken {
    /// An interceptor for `token` (none: calls go out unauthenticated).
    ///
    /// # Errors
    /// If the token contains characters not allowed in an HTTP header.
    pub fn new(token: Option<&str>) -> Result<Self, String> {
        let header = match token {
            None => None,
            Some(t) => Some(format!("Bearer {}", t.trim()).parse().map_err(|_| {
                "the token contains characters not allowed in an HTTP header".to_string()
            })?),
        };
        Ok(Self { header })
    }
}

impl Interceptor for BearerToken {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(h) = &self.header {
            req.metadata_mut().insert("authorization", h.clone());
        }
        Ok(req)
    }
}

/// The worker-service client type used throughout the worker.
pub type Client = WorkerClient<InterceptedService<Channel, BearerToken>>;

/// TLS settings for an `https://` coordinator URL.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TlsSettings {
    /// PEM of the CA that signed the coordinator's certificate.
    pub ca_pem: Vec<u8>,
    /// Server name to verify (defaults to the URL's host).
    pub domain: Option<String>,
}

/// Builds a lazily connecting client for `url` (`http://host:port` or `https://...`).
///
/// The channel reconnects by itself; a call made while the coordinator is away fails with
/// `UNAVAILABLE`, which the run loop answers with backoff.
///
/// # Errors
/// If the URL or the TLS settings are invalid.
pub fn client(url: &str, token: Option<&str>, tls: Option<&TlsSettings>) -> Result<Client, String> {
    let mut endpoint = Endpoint::from_shared(url.to_string())
        .map_err(|e| format!("invalid coordinator URL {url:?}: {e}"))?
        .connect_timeout(std::time::Duration::from_secs(5))
        .tcp_nodelay(true)
        .http2_keep_alive_interval(std::time::Duration::from_secs(30))
        .keep_alive_while_idle(true);
    if let Some(tls) = tls {
        let mut cfg = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&tls.ca_pem));
        if let Some(d) = &tls.domain {
            cfg = cfg.domain_name(d.clone());
        }
        endpoint = endpoint
            .tls_config(cfg)
            .map_err(|e| format!("TLS configuration: {e}"))?;
    }
    let channel = endpoint.connect_lazy();
    let auth = BearerToken::new(token)?;
    Ok(WorkerClient::with_interceptor(channel, auth)
        .max_decoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(shearfarm_proto::MAX_MESSAGE_BYTES))
}

/// Whether a failed call may succeed if retried later (the coordinator is away, restarting or
/// overloaded), as opposed to a definite answer (rejected, unauthenticated, invalid).
pub fn is_transient(status: &Status) -> bool {
    use tonic::Code::*;
    matches!(
        status.code(),
        Unavailable
            | Unknown
            | Cancelled
            | DeadlineExceeded
            | Aborted
            | ResourceExhausted
            | Internal
    )
}
