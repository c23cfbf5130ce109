//! The address file (`serve --address-file PATH`): how workers on a shared file system find a
//! coordinator whose host and port are only known once its batch job starts.
//!
//! After binding, the coordinator writes, atomically (temporary file in the same directory,
//! fsync, rename, fsync of the directory),
//! `{"url": "http://HOST:PORT", "epoch": N, "pid": P, "started": "RFC3339"}`.
//! `epoch` is the run epoch: it increases by one each time a coordinator starts on the same
//! state directory (kept in `<state>/run-epoch`), so a worker that re-reads the file can tell a
//! resubmitted coordinator from a stale file.

use crate::error::{CoordinatorError, Result};
use std::io::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// Name of the run-epoch counter file inside the state directory.
pub const RUN_EPOCH_FILE: &str = "run-epoch";

/// What the address file says.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct AddressRecord {
    /// URL workers and clients connect to.
    pub url: String,
    /// Run epoch (increases with every start on the same state directory).
    pub epoch: u64,
    /// Coordinator process id.
    pub pid: u32,
    /// Start time, RFC 3339 UTC.
    pub started: String,
}

fn io(what: String) -> impl FnOnce(std::io::Error) -> CoordinatorError {
    move |source| CoordinatorError::Io { what, source }
}

/// Writes `bytes` to `path` atomically: temporary sibling, fsync, rename, directory fsync.
///
/// # Errors
/// Any I/O failure (the temporary file is removed).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(io(format!("creating {}", dir.display())))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "address".into());
    let tmp = dir.join(format!(".{name}.tmp.{}", std::process::id()));
    let res = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)?;
        // The rename is durable once the directory is synced (best effort: not all file
        // systems allow opening a directory).
        if let Ok(d) = std::fs::File::open(&dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    res.map_err(io(format!("writing {}", path.display())))
}

/// Increments and returns the run epoch of `state_dir` (1 on the first start).
///
/// # Errors
/// The counter file is unreadable, not a number, or cannot be written.
pub fn next_run_epoch(state_dir: &Path) -> Result<u64> {
    let p = state_dir.join(RUN_EPOCH_FILE);
    let prev = match std::fs::read_to_string(&p) {
        Ok(s) => s
            .trim()
            .parse::<u64>()
            .map_err(|_| CoordinatorError::State {
                dir: state_dir.to_path_buf(),
                reason: format!(
                    "{} does not hold a number ({:?}); delete it to restart the count",
                    p.display(),
                    s.trim()
                ),
            })?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(e) => return Err(io(format!("reading {}", p.display()))(e)),
    };
    let next = prev + 1;
    write_atomic(&p, format!("{next}\n").as_bytes())?;
    Ok(next)
}

/// This machine's host name (`/proc/sys/kernel/hostname`, `/etc/hostname`, `$HOSTNAME`,
/// else `localhost`).
pub fn hostname() -> String {
    ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .map(|s| s.trim().to_string())
        .find(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|h| !h.is_empty()))
        .unwrap_or_else(|| "localhost".into())
}

/// The URL to advertise for a server bound to `bound`.
///
/// `advertise` is `HOST` or `HOST:PORT` (`[v6]:PORT` for IPv6); without it the host is the
/// bound address when it is a specific one (e.g. `127.0.0.1`), else (`0.0.0.0`, `::`) this
/// machine's [`hostname`]. The port is the bound port unless `advertise` names one.
pub fn advertised_url(bound: SocketAddr, advertise: Option<&str>, tls: bool) -> String {
    let scheme = if tls { "https" } else { "http" };
    let fmt_ip = |ip: std::net::IpAddr| match ip {
        std::net::IpAddr::V6(v6) => format!("[{v6}]"),
        v4 => v4.to_string(),
    };
    let (host, port) = match advertise.map(str::trim).filter(|a| !a.is_empty()) {
        Some(a) => {
            if let Ok(sa) = a.parse::<SocketAddr>() {
                (fmt_ip(sa.ip()), sa.port())
            } else if a.starts_with('[') {
                (a.to_string(), bound.port())
            } else if let Some((h, p)) = a.rsplit_once(':')
                && let Ok(p) = p.parse::<u16>()
                && !h.contains(':')
            {
                (h.to_string(), p)
            } else {
                (a.to_string(), bound.port())
            }
        }
        None if bound.ip().is_unspecified() => (hostname(), bound.port()),
        None => (fmt_ip(bound.ip()), bound.port()),
    };
    format!("{scheme}://{host}:{port}")
}

/// Formats Unix milliseconds as RFC 3339 UTC with millisecond precision
/// (`2026-12-12T13:32:36.123Z`).
pub fn rfc3339_utc(unix_ms: i64) -> String {
    let secs = unix_ms.div_euclid(1000);
    let ms = unix_ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let tod = secs.rem_euclid(86_400);
    // Civil date from days since 1970-01-01 (proleptic Gregorian; H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        tod / 3600,
        tod % 3600 / 60,
        tod % 60
    )
}

/// Writes the address file for this start (see the module documentation).
///
/// # Errors
/// See [`write_atomic`].
pub fn write_address_file(path: &Path, record: &AddressRecord) -> Result<()> {
    let mut text = serde_json::to_string(record).map_err(|e| CoordinatorError::Invalid {
        what: "address file",
        reason: e.to_string(),
    })?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_known_dates() {
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00.000Z");
        // 2000-02-29T12:34:56.789Z = 951827696789 ms (leap day; `date -u -d @951827696`).
        assert_eq!(rfc3339_utc(951_827_696_789), "2000-02-29T12:34:56.789Z");
        // 2026-12-12T13:32:36Z = 1797082356 s.
        assert_eq!(rfc3339_utc(1_797_082_356_000), "2026-12-12T13:32:36.000Z");
        assert_eq!(rfc3339_utc(-1), "1969-12-31T23:59:59.999Z");
    }

    #[test]
    fn advertised_urls() {
        let lo: SocketAddr = "127.0.0.1:5000".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:5000".parse().unwrap();
        assert_eq!(advertised_url(lo, None, false), "http://127.0.0.1:5000");
        assert_eq!(
            advertised_url(any, None, true),
            format!("https://{}:5000", hostname())
        );
        assert_eq!(
            advertised_url(any, Some("ib0-n12"), false),
            "http://ib0-n12:5000"
        );
        assert_eq!(
            advertised_url(any, Some("n12:6000"), false),
            "http://n12:6000"
        );
        assert_eq!(
            advertised_url(any, Some("[::1]:7"), false),
            "http://[::1]:7"
        );
        let v6: SocketAddr = "[::1]:9".parse().unwrap();
        assert_eq!(advertised_url(v6, None, false), "http://[::1]:9");
    }

    #[test]
    fn epochs_increase_and_file_is_replaced() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(next_run_epoch(d.path()).unwrap(), 1);
        assert_eq!(next_run_epoch(d.path()).unwrap(), 2);
        std::fs::write(d.path().join(RUN_EPOCH_FILE), "garbage").unwrap();
        assert!(next_run_epoch(d.path()).is_err());
        let f = d.path().join("sub/coordinator.addr");
        let rec = AddressRecord {
            url: "http://h:1".into(),
            epoch: 3,
            pid: 42,
            started: rfc3339_utc(0),
        };
        write_address_file(&f, &rec).unwrap();
        let back: AddressRecord =
            serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
        assert_eq!(back, rec);
        // No temporary left behind.
        let names: Vec<_> = std::fs::read_dir(d.path().join("sub"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("coordinator.addr")]);
    }
}
