//! `shearfarm-coordinator health`: a `grpc.health.v1.Health/Check` probe for deploy files
//! (Slurm scripts wait on it, compose health checks and Kubernetes exec probes run it).
//!
//! The coordinator reports the overall service `""` and `shearfarm.v1.Worker` /
//! `shearfarm.v1.Campaign` as SERVING while it serves, and `""` as NOT_SERVING once it starts
//! shutting down. The probe asks for `--service` (default `""`), retries until `--wait` has
//! elapsed, prints one line and exits 0 when SERVING, 1 otherwise.

use anyhow::Context;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// Arguments of `shearfarm-coordinator health`.
#[derive(Clone, Debug, clap::Args)]
pub struct HealthArgs {
    /// Coordinator URL, e.g. http://127.0.0.1:50051 (https:// needs --tls-ca).
    #[arg(long)]
    pub addr: String,
    /// Keep trying this long for SERVING (e.g. 120s, 2m, 1h, 90; 0: one check).
    #[arg(long, default_value = "0", value_parser = parse_duration)]
    pub wait: Duration,
    /// Service name to check ("" is the whole coordinator).
    #[arg(long, default_value = "")]
    pub service: String,
    /// File holding a bearer token to send (health itself needs none).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// PEM file of the CA of the coordinator's TLS certificate.
    #[arg(long)]
    pub tls_ca: Option<PathBuf>,
    /// Server name to verify in the coordinator's certificate [default: the URL's host].
    #[arg(long)]
    pub tls_domain: Option<String>,
}

/// Parses `120s`, `2m`, `1h`, `500ms` or a plain number of seconds (`90`, `1.5`).
///
/// # Errors
/// An empty, negative or unparsable value, or an unknown unit.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .parse()
        .map_err(|_| format!("{s:?} is not a duration (e.g. 120s, 2m, 1h, 500ms, 90)"))?;
    let scale = match unit.trim() {
        "" | "s" => 1.0,
        "ms" => 1e-3,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        u => return Err(format!("unknown unit {u:?} in {s:?} (use ms, s, m or h)")),
    };
    let secs = v * scale;
    if !secs.is_finite() || secs < 0.0 {
        return Err(format!("{s:?} is not a non-negative duration"));
    }
    Ok(Duration::from_secs_f64(secs))
}

/// The result of one probe.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Probe {
    /// The service answered SERVING.
    Serving,
    /// The service answered, but not SERVING (the status name).
    NotServing(String),
    /// No answer (the reason).
    Unreachable(String),
}

/// One `Health/Check` call, bounded by `timeout` (connect + call).
pub async fn check_once(
    endpoint: &Endpoint,
    service: &str,
    token: Option<&str>,
    timeout: Duration,
) -> Probe {
    let call = async {
        let channel = endpoint.connect().await.map_err(|e| {
            let mut msg = e.to_string();
            let mut src = std::error::Error::source(&e);
            while let Some(s) = src {
                msg = format!("{msg}: {s}");
                src = s.source();
            }
            msg
        })?;
        let mut client = HealthClient::new(channel);
        let mut req = tonic::Request::new(tonic_health::pb::HealthCheckRequest {
            service: service.to_string(),
        });
        if let Some(t) = token
            && let Ok(v) = format!("Bearer {t}").parse()
        {
            req.metadata_mut().insert("authorization", v);
        }
        client
            .check(req)
            .await
            .map(|r| r.into_inner().status)
            .map_err(|s| format!("{:?}: {}", s.code(), s.message()))
    };
    match tokio::time::timeout(timeout, call).await {
        Err(_) => Probe::Unreachable(format!("no answer within {timeout:?}")),
        Ok(Err(e)) => Probe::Unreachable(e),
        Ok(Ok(s)) if s == ServingStatus::Serving as i32 => Probe::Serving,
        Ok(Ok(s)) => Probe::NotServing(
            ServingStatus::try_from(s)
                .map(|s| s.as_str_name().to_string())
                .unwrap_or_else(|_| format!("status {s}")),
        ),
    }
}

/// Builds the endpoint of `addr` (optionally TLS with a CA file).
///
/// # Errors
/// Invalid URL, unreadable CA file, bad TLS settings.
pub fn endpoint(
    addr: &str,
    tls_ca: Option<&std::path::Path>,
    tls_domain: Option<&str>,
) -> anyhow::Result<Endpoint> {
    let mut ep = Endpoint::from_shared(addr.to_string())
        .with_context(|| format!("invalid coordinator URL {addr:?}"))?
        .connect_timeout(Duration::from_secs(3));
    if let Some(ca) = tls_ca {
        let pem = std::fs::read(ca).with_context(|| format!("reading {}", ca.display()))?;
        let mut cfg = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem));
        if let Some(d) = tls_domain {
            cfg = cfg.domain_name(d.to_string());
        }
        ep = ep.tls_config(cfg).context("TLS configuration")?;
    }
    Ok(ep)
}

/// Probes until SERVING or `wait` has elapsed (at least one check). Returns the last probe.
pub async fn wait_serving(
    endpoint: &Endpoint,
    service: &str,
    token: Option<&str>,
    wait: Duration,
) -> Probe {
    let start = Instant::now();
    loop {
        let left = wait.saturating_sub(start.elapsed());
        let p = check_once(
            endpoint,
            service,
            token,
            left.clamp(Duration::from_secs(1), Duration::from_secs(5)),
        )
        .await;
        if p == Probe::Serving || start.elapsed() + Duration::from_millis(500) > wait {
            return p;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// `health`: prints one line; `Ok(true)` when SERVING (exit 0), `Ok(false)` otherwise (exit 1).
///
/// # Errors
/// Invalid arguments (URL, CA file, token file).
pub async fn health(args: HealthArgs) -> anyhow::Result<bool> {
    let token = crate::auth::load_token(args.token_file.as_deref())?;
    let ep = endpoint(
        &args.addr,
        args.tls_ca.as_deref(),
        args.tls_domain.as_deref(),
    )?;
    let start = Instant::now();
    let p = wait_serving(&ep, &args.service, token.as_deref(), args.wait).await;
    let what = if args.service.is_empty() {
        "coordinator".to_string()
    } else {
        format!("service {:?}", args.service)
    };
    let waited = start.elapsed().as_secs_f64();
    match &p {
        Probe::Serving => println!("{} at {}: SERVING", what, args.addr),
        Probe::NotServing(s) => {
            println!("{} at {}: {s} (after {waited:.1} s)", what, args.addr)
        }
        Probe::Unreachable(e) => {
            println!(
                "{} at {}: unreachable after {waited:.1} s: {e}",
                what, args.addr
            )
        }
    }
    Ok(p == Probe::Serving)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse() {
        assert_eq!(parse_duration("120s").unwrap(), Duration::from_secs(120));
        assert_eq!(parse_duration("2m").unwrap(), Duration::from_secs(120));
        assert_eq!(parse_duration("1h").unwrap(), Duration::from_secs(3600));
        assert_eq!(parse_duration("90").unwrap(), Duration::from_secs(90));
        assert_eq!(parse_duration("0").unwrap(), Duration::ZERO);
        assert_eq!(parse_duration("250ms").unwrap(), Duration::from_millis(250));
        assert_eq!(parse_duration("1.5s").unwrap(), Duration::from_millis(1500));
        for bad in ["", "s", "-1", "3d", "abc", "1.2.3s"] {
            assert!(parse_duration(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[tokio::test]
    async fn unreachable_address_is_not_serving() {
        // A port that was just free: the connection is refused at once.
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        drop(listener);
        let ep = endpoint(&format!("http://127.0.0.1:{port}"), None, None).unwrap();
        let t = Instant::now();
        let p = wait_serving(&ep, "", None, Duration::from_millis(1200)).await;
        assert!(matches!(p, Probe::Unreachable(_)), "{p:?}");
        assert!(t.elapsed() < Duration::from_secs(6));
    }
}
