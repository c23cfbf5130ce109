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

#[cfg(test)]
mod tests {
    use super::*;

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
