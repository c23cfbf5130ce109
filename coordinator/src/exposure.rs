//! Safe network defaults for `serve` (issue 17, defect 9): a coordinator reachable from other
//! machines must require a bearer token, unless the operator says `--insecure` explicitly
//! (a private cluster network, TLS-terminating proxy in front, a test).

use std::net::{SocketAddr, ToSocketAddrs};

/// The default listen address of `serve`: loopback only.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:50051";

/// Whether every address `listen` resolves to is a loopback address.
///
/// # Errors
/// When `listen` does not resolve.
pub fn is_loopback_only(listen: &str) -> Result<bool, String> {
    let addrs: Vec<SocketAddr> = listen
        .to_socket_addrs()
        .map_err(|e| format!("listen address {listen:?}: {e}"))?
        .collect();
    if addrs.is_empty() {
        return Err(format!("listen address {listen:?} resolves to nothing"));
    }
    Ok(addrs.iter().all(|a| a.ip().is_loopback()))
}

/// Refuses to serve on a non-loopback address without a token, unless `insecure`; with
/// `insecure` it only warns.
///
/// # Errors
/// The reason and what to do, naming the address.
pub fn check_listen(listen: &str, has_token: bool, insecure: bool) -> Result<(), String> {
    if has_token || is_loopback_only(listen)? {
        return Ok(());
    }
    if insecure {
        tracing::warn!(
            listen,
            "serving on a non-loopback address WITHOUT authentication (--insecure): anyone who can reach it can lease jobs, upload rows and cancel the campaign"
        );
        return Ok(());
    }
    Err(format!(
        "refusing to listen on {listen} without a token: anyone who can reach that address could lease jobs, upload rows or cancel the campaign. Give --token-file (or SHEARFARM_TOKEN), listen on 127.0.0.1, or pass --insecure to accept the risk"
    ))
}

/// Binds `listen` (issue 17, defect 10: a batch job's fixed port may be taken on the node it
/// lands on). With `fallback`, a port already in use is replaced by one the system picks on the
/// same host, with a warning; the caller publishes the bound address (the address file), so
/// workers find it. Returns the listener and, when it fell back, the port first asked for.
///
/// # Errors
/// The address and the cause; for a port in use without `fallback`, what to do.
pub async fn bind(
    listen: &str,
    fallback: bool,
) -> Result<(tokio::net::TcpListener, Option<u16>), String> {
    match tokio::net::TcpListener::bind(listen).await {
        Ok(l) => Ok((l, None)),
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse && fallback => {
            let wanted: SocketAddr = listen
                .to_socket_addrs()
                .ok()
                .and_then(|mut a| a.next())
                .ok_or_else(|| format!("binding {listen}: {e}"))?;
            let mut any = wanted;
            any.set_port(0);
            let l = tokio::net::TcpListener::bind(any).await.map_err(|e2| {
                format!(
                    "binding {listen}: {e}; then a free port on {}: {e2}",
                    any.ip()
                )
            })?;
            let got = l.local_addr().map(|a| a.port()).unwrap_or(0);
            tracing::warn!(
                listen,
                bound_port = got,
                "port {} is in use: bound port {got} instead (published in the address file)",
                wanted.port()
            );
            Ok((l, Some(wanted.port())))
        }
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => Err(format!(
            "binding {listen}: the port is in use by another program; choose another port, or pass --port-fallback (with --address-file) to take a free one"
        )),
        Err(e) => Err(format!("binding {listen}: {e}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A port in use: refused with a clear error without fallback; with it, another port on
    /// the same host (before the fix a Slurm coordinator landing on a busy port just exited).
    #[tokio::test]
    async fn a_port_in_use_falls_back_to_a_free_one_when_allowed() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = taken.local_addr().unwrap().port();
        let listen = format!("127.0.0.1:{port}");
        let e = bind(&listen, false).await.unwrap_err();
        assert!(e.contains("in use") && e.contains("--port-fallback"), "{e}");
        let (l, wanted) = bind(&listen, true).await.unwrap();
        let got = l.local_addr().unwrap();
        assert_eq!(wanted, Some(port));
        assert_ne!(got.port(), port);
        assert!(got.ip().is_loopback());
        // A free port is bound as asked, no fallback reported.
        drop(l);
        let (l2, wanted2) = bind("127.0.0.1:0", true).await.unwrap();
        assert_eq!(wanted2, None);
        drop(l2);
        assert!(bind("not an address", true).await.is_err());
    }

    #[test]
    fn non_loopback_needs_a_token_or_insecure() {
        assert!(is_loopback_only(DEFAULT_LISTEN).unwrap());
        assert!(is_loopback_only("[::1]:5").unwrap());
        assert!(!is_loopback_only("0.0.0.0:5").unwrap());
        assert!(check_listen("127.0.0.1:0", false, false).is_ok());
        let e = check_listen("0.0.0.0:50051", false, false).unwrap_err();
        assert!(
            e.contains("0.0.0.0:50051") && e.contains("--insecure"),
            "{e}"
        );
        assert!(check_listen("0.0.0.0:50051", true, false).is_ok());
        assert!(check_listen("0.0.0.0:50051", false, true).is_ok());
        assert!(check_listen("not an address", false, false).is_err());
    }
}
