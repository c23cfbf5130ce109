//! Prometheus metrics: counters updated by the gRPC handlers ([`Metrics`], lock-free atomics
//! in the shared state), the text exposition ([`render`], format 0.0.4) and a tiny HTTP/1.1
//! responder ([`serve_http`]) for `serve --metrics-listen ADDR` (`GET /metrics`).
//!
//! Counters (`_total`) count events since this coordinator process started, except
//! `shearfarm_rows_committed_total`, which includes the rows restored from the state directory
//! (it never decreases within a process). Gauges are read from the job book, the worker table
//! and the live estimators at scrape time.

use crate::grpc::{Coordinator, lock};
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Why an upload was refused (label `reason` of `shearfarm_uploads_rejected_total`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RejectReason {
    /// Too many uploads in flight (`--max-concurrent-uploads`); the worker retries later.
    Busy,
    /// The lease is not held: stale epoch, another holder, job not leased.
    Lease,
    /// Malformed or inconsistent upload: header, counts, digest, rows out of range, non-finite.
    Invalid,
    /// The stream broke before the trailer.
    Stream,
    /// Storage or internal failure while writing or committing.
    Internal,
}

impl RejectReason {
    /// All reasons, in exposition order.
    pub const ALL: [RejectReason; 5] = [
        RejectReason::Busy,
        RejectReason::Lease,
        RejectReason::Invalid,
        RejectReason::Stream,
        RejectReason::Internal,
    ];

    /// The label value.
    pub fn name(self) -> &'static str {
        match self {
            RejectReason::Busy => "busy",
            RejectReason::Lease => "lease",
            RejectReason::Invalid => "invalid",
            RejectReason::Stream => "stream",
            RejectReason::Internal => "internal",
        }
    }

    /// Classifies a handler error.
    pub fn of(e: &crate::CoordinatorError) -> RejectReason {
        use crate::CoordinatorError as E;
        match e {
            E::Book(_) => RejectReason::Lease,
            E::Invalid { reason, .. } if reason.starts_with("stream ") => RejectReason::Stream,
            E::Invalid { .. } | E::Proto(_) | E::ProtocolVersion { .. } | E::SpecSchema { .. } => {
                RejectReason::Invalid
            }
            _ => RejectReason::Internal,
        }
    }
}

/// Event counters of one coordinator process (all `Relaxed`: independent monotone counts).
#[derive(Debug)]
pub struct Metrics {
    /// LeaseJob calls answered with a grant.
    pub lease_granted: AtomicU64,
    /// LeaseJob calls answered without a grant (wait elapsed, finished, shutting down).
    pub lease_empty: AtomicU64,
    /// Leases that expired (reaper).
    pub lease_expired: AtomicU64,
    /// Heartbeats received.
    pub heartbeats: AtomicU64,
    /// Jobs given back with Abandon.
    pub abandoned: AtomicU64,
    /// Fail reports.
    pub failed_reports: AtomicU64,
    /// Uploads that committed a job.
    pub uploads_committed: AtomicU64,
    /// Uploads acknowledged as duplicates.
    pub uploads_duplicate: AtomicU64,
    rejected: [AtomicU64; 5],
    /// Uploads currently streaming.
    pub uploads_in_flight: AtomicUsize,
    /// Most uploads allowed at once (0: unlimited).
    pub upload_limit: AtomicUsize,
    /// Run epoch of this coordinator start (0 when no address file is written).
    pub run_epoch: AtomicU64,
    /// Storage faults started (a failed write of a row file or of the state database).
    pub storage_faults: AtomicU64,
    /// Process start, Unix seconds.
    pub start_unix_s: f64,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics {
            lease_granted: AtomicU64::new(0),
            lease_empty: AtomicU64::new(0),
            lease_expired: AtomicU64::new(0),
            heartbeats: AtomicU64::new(0),
            abandoned: AtomicU64::new(0),
            failed_reports: AtomicU64::new(0),
            uploads_committed: AtomicU64::new(0),
            uploads_duplicate: AtomicU64::new(0),
            rejected: Default::default(),
            uploads_in_flight: AtomicUsize::new(0),
            upload_limit: AtomicUsize::new(0),
            run_epoch: AtomicU64::new(0),
            storage_faults: AtomicU64::new(0),
            start_unix_s: crate::grpc::now_ms() as f64 / 1000.0,
        }
    }
}

/// One upload slot; released on drop.
#[derive(Debug)]
pub struct UploadSlot<'a>(&'a AtomicUsize);

impl Drop for UploadSlot<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Metrics {
    /// Counts one rejected upload.
    pub fn reject(&self, r: RejectReason) {
        self.rejected[r as usize].fetch_add(1, Ordering::Relaxed);
    }

    /// Rejected uploads with this reason so far.
    pub fn rejected(&self, r: RejectReason) -> u64 {
        self.rejected[r as usize].load(Ordering::Relaxed)
    }

    /// Takes an upload slot, or `None` when `upload_limit` uploads are already in flight.
    pub fn try_upload_slot(&self) -> Option<UploadSlot<'_>> {
        let limit = self.upload_limit.load(Ordering::Relaxed);
        let mut cur = self.uploads_in_flight.load(Ordering::Acquire);
        loop {
            if limit > 0 && cur >= limit {
                return None;
            }
            match self.uploads_in_flight.compare_exchange_weak(
                cur,
                cur + 1,
                Ordering::AcqRel,
                Ordering::Acquire,
            ) {
                Ok(_) => return Some(UploadSlot(&self.uploads_in_flight)),
                Err(now) => cur = now,
            }
        }
    }
}

/// Escapes a label value (backslash, double quote, newline).
fn esc(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// A sample value in exposition syntax (`NaN`, `+Inf`, `-Inf` for the specials).
fn num(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 {
            "+Inf".into()
        } else {
            "-Inf".into()
        }
    } else {
        format!("{v}")
    }
}

struct Out(String);

impl Out {
    fn head(&mut self, name: &str, kind: &str, help: &str) {
        let _ = writeln!(self.0, "# HELP {name} {help}");
        let _ = writeln!(self.0, "# TYPE {name} {kind}");
    }
    fn sample(&mut self, name: &str, labels: &[(&str, &str)], v: f64) {
        self.0.push_str(name);
        if !labels.is_empty() {
            self.0.push('{');
            for (i, (k, val)) in labels.iter().enumerate() {
                if i > 0 {
                    self.0.push(',');
                }
                let _ = write!(self.0, "{k}=\"{}\"", esc(val));
            }
            self.0.push('}');
        }
        let _ = writeln!(self.0, " {}", num(v));
    }
    fn one(&mut self, name: &str, kind: &str, help: &str, v: f64) {
        self.head(name, kind, help);
        self.sample(name, &[], v);
    }
}

/// The metrics of `coord` in the Prometheus text format (version 0.0.4).
pub fn render(coord: &Coordinator) -> String {
    let s = &coord.shared;
    let m = &s.metrics;
    let p = coord.progress();
    let ld = |a: &AtomicU64| a.load(Ordering::Relaxed) as f64;
    let mut o = Out(String::with_capacity(4096));
    o.one(
        "process_start_time_seconds",
        "gauge",
        "Start time of the process since the Unix epoch, seconds.",
        m.start_unix_s.floor(),
    );
    o.one(
        "shearfarm_run_epoch",
        "gauge",
        "Run epoch of this coordinator start on its state directory (0: no address file).",
        ld(&m.run_epoch),
    );
    o.one(
        "shearfarm_storage_fault",
        "gauge",
        "1 while a write of the row files or the state database fails (leasing stopped).",
        if p.storage_fault.is_empty() { 0.0 } else { 1.0 },
    );
    o.one(
        "shearfarm_storage_faults_total",
        "counter",
        "Storage faults started (failed writes of row files or of the state database).",
        ld(&m.storage_faults),
    );
    o.head(
        "shearfarm_jobs",
        "gauge",
        "Jobs (region x shear realisation) by state.",
    );
    for (state, n) in [
        ("pending", p.jobs_pending),
        ("leased", p.jobs_leased),
        ("done", p.jobs_done),
        ("failed", p.jobs_failed),
        ("cancelled", p.jobs_cancelled),
    ] {
        o.sample("shearfarm_jobs", &[("state", state)], n as f64);
    }
    o.one(
        "shearfarm_campaign_jobs",
        "gauge",
        "Jobs in the campaign.",
        p.jobs_total as f64,
    );
    o.one(
        "shearfarm_rows_committed_total",
        "counter",
        "Shape rows committed, including those restored from the state directory.",
        p.rows_committed as f64,
    );
    o.one(
        "shearfarm_campaign_rows",
        "gauge",
        "Shape rows the whole campaign will commit.",
        p.rows_total as f64,
    );
    o.one(
        "shearfarm_rows_per_second",
        "gauge",
        "Commit rate over the last minute, rows per second.",
        p.rows_per_second,
    );
    o.head(
        "shearfarm_lease_calls_total",
        "counter",
        "LeaseJob round trips by outcome.",
    );
    o.sample(
        "shearfarm_lease_calls_total",
        &[("outcome", "granted")],
        ld(&m.lease_granted),
    );
    o.sample(
        "shearfarm_lease_calls_total",
        &[("outcome", "empty")],
        ld(&m.lease_empty),
    );
    o.one(
        "shearfarm_lease_expiries_total",
        "counter",
        "Leases that expired without a heartbeat (job requeued).",
        ld(&m.lease_expired),
    );
    o.one(
        "shearfarm_heartbeats_total",
        "counter",
        "Heartbeats received.",
        ld(&m.heartbeats),
    );
    o.one(
        "shearfarm_abandons_total",
        "counter",
        "Jobs given back by workers (shutdown, preemption, deadline).",
        ld(&m.abandoned),
    );
    o.one(
        "shearfarm_fail_reports_total",
        "counter",
        "Job failures reported by workers.",
        ld(&m.failed_reports),
    );
    o.head(
        "shearfarm_uploads_total",
        "counter",
        "Uploads accepted, by outcome.",
    );
    o.sample(
        "shearfarm_uploads_total",
        &[("outcome", "committed")],
        ld(&m.uploads_committed),
    );
    o.sample(
        "shearfarm_uploads_total",
        &[("outcome", "duplicate")],
        ld(&m.uploads_duplicate),
    );
    o.head(
        "shearfarm_uploads_rejected_total",
        "counter",
        "Uploads refused, by reason (busy: concurrency limit; lease: lease not held; invalid; stream; internal).",
    );
    for r in RejectReason::ALL {
        o.sample(
            "shearfarm_uploads_rejected_total",
            &[("reason", r.name())],
            m.rejected(r) as f64,
        );
    }
    o.one(
        "shearfarm_uploads_in_flight",
        "gauge",
        "Uploads currently streaming.",
        m.uploads_in_flight.load(Ordering::Relaxed) as f64,
    );
    o.one(
        "shearfarm_uploads_limit",
        "gauge",
        "Most concurrent uploads accepted (0: unlimited).",
        m.upload_limit.load(Ordering::Relaxed) as f64,
    );
    let ttl = s.campaign.campaign.lease.ttl_s;
    let live_window = (2.0 * ttl).max(30.0);
    let live = p
        .workers
        .iter()
        .filter(|w| w.last_seen_age_s <= live_window)
        .count();
    o.one(
        "shearfarm_workers_live",
        "gauge",
        &format!(
            "Workers heard from within the last {} s (twice the lease TTL, at least 30 s).",
            num(live_window)
        ),
        live as f64,
    );
    o.one(
        "shearfarm_workers_known",
        "gauge",
        "Workers registered with (or heard by) this coordinator process.",
        p.workers.len() as f64,
    );
    o.one(
        "shearfarm_campaign_finished",
        "gauge",
        "1 once every job is settled and the final summary is written, else 0.",
        if *s.finished.borrow() { 1.0 } else { 0.0 },
    );
    // Live estimates (Poisson bootstrap on the jobs folded so far); absent before the first.
    let est: Vec<&shearfarm_proto::pb::VariantProgress> =
        p.variants.iter().filter(|v| v.has_estimate).collect();
    o.head(
        "shearfarm_objects_measured",
        "gauge",
        "Objects folded into the live estimate, per variant.",
    );
    for v in &est {
        o.sample(
            "shearfarm_objects_measured",
            &[("variant", &v.name)],
            v.n_objects as f64,
        );
    }
    type Pick = fn(&shearfarm_proto::pb::VariantProgress) -> f64;
    let coeffs: [(&str, &str, Pick); 8] = [
        ("m1", "Multiplicative bias m1 (live estimate).", |v| v.m1),
        ("m1_error", "Bootstrap error of m1 (live).", |v| v.m1_err),
        ("m2", "Multiplicative bias m2 (live estimate).", |v| v.m2),
        ("m2_error", "Bootstrap error of m2 (live).", |v| v.m2_err),
        ("c1", "Additive bias c1 (live estimate).", |v| v.c1),
        ("c1_error", "Bootstrap error of c1 (live).", |v| v.c1_err),
        ("c2", "Additive bias c2 (live estimate).", |v| v.c2),
        ("c2_error", "Bootstrap error of c2 (live).", |v| v.c2_err),
    ];
    for (suffix, help, pick) in coeffs {
        let name = format!("shearfarm_bias_{suffix}");
        o.head(&name, "gauge", help);
        for v in &est {
            o.sample(&name, &[("variant", &v.name)], pick(v));
        }
    }
    // Keep the summary lock out of the hot path: only read whether it exists.
    let final_summary = lock(&s.summary).is_some();
    o.one(
        "shearfarm_summary_written",
        "gauge",
        "1 once summary.json / summary.md are written.",
        if final_summary { 1.0 } else { 0.0 },
    );
    o.0
}

/// Serves `GET /metrics` (and `HEAD`) on `listener` until the coordinator shuts down.
/// One request per connection (`Connection: close`); request heads over 8 KiB or slower than
/// 5 s are dropped.
pub async fn serve_http(coord: Coordinator, listener: tokio::net::TcpListener) {
    let mut stop = coord.shared.shutting_down.subscribe();
    loop {
        let accepted = tokio::select! {
            r = listener.accept() => r,
            _ = stop.wait_for(|s| *s) => return,
        };
        let sock = match accepted {
            Ok((sock, _)) => sock,
            Err(e) => {
                tracing::warn!(cause = %e, "metrics: accept failed");
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                continue;
            }
        };
        let c = coord.clone();
        tokio::spawn(async move {
            let _ = tokio::time::timeout(std::time::Duration::from_secs(10), answer(c, sock)).await;
        });
    }
}

async fn answer(coord: Coordinator, mut sock: tokio::net::TcpStream) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    let head_end = loop {
        let n = tokio::time::timeout(std::time::Duration::from_secs(5), sock.read(&mut chunk))
            .await
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, "slow request"))??;
        if n == 0 {
            return Ok(());
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Some(p) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break p;
        }
        if buf.len() > 8192 {
            return respond(&mut sock, "431 Request Header Fields Too Large", "", false).await;
        }
    };
    let head = String::from_utf8_lossy(&buf[..head_end]);
    let mut parts = head.lines().next().unwrap_or("").split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let path = target.split('?').next().unwrap_or("");
    let head_only = method == "HEAD";
    match (method, path) {
        ("GET" | "HEAD", "/metrics") => {
            let c = coord.clone();
            let body = tokio::task::spawn_blocking(move || render(&c))
                .await
                .unwrap_or_default();
            respond(&mut sock, "200 OK", &body, head_only).await
        }
        ("GET" | "HEAD", "/") => {
            respond(
                &mut sock,
                "200 OK",
                "shearfarm coordinator: metrics at /metrics\n",
                head_only,
            )
            .await
        }
        ("GET" | "HEAD", _) => respond(&mut sock, "404 Not Found", "not found\n", head_only).await,
        _ => respond(&mut sock, "405 Method Not Allowed", "GET only\n", false).await,
    }
}

async fn respond(
    sock: &mut tokio::net::TcpStream,
    status: &str,
    body: &str,
    head_only: bool,
) -> std::io::Result<()> {
    let ctype = if status.starts_with("200") && body.starts_with('#') {
        "text/plain; version=0.0.4; charset=utf-8"
    } else {
        "text/plain; charset=utf-8"
    };
    let mut msg = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    if !head_only {
        msg.push_str(body);
    }
    sock.write_all(msg.as_bytes()).await?;
    sock.shutdown().await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_numbers() {
        assert_eq!(esc("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
        assert_eq!(num(f64::NAN), "NaN");
        assert_eq!(num(f64::INFINITY), "+Inf");
        assert_eq!(num(f64::NEG_INFINITY), "-Inf");
        assert_eq!(num(-0.00125), "-0.00125");
        assert_eq!(num(1e-20).parse::<f64>().unwrap(), 1e-20);
    }

    #[test]
    fn upload_slots_respect_the_limit() {
        let m = Metrics::default();
        m.upload_limit.store(2, Ordering::Relaxed);
        let a = m.try_upload_slot().expect("first");
        let b = m.try_upload_slot().expect("second");
        assert!(m.try_upload_slot().is_none());
        drop(a);
        let c = m.try_upload_slot().expect("freed slot");
        assert_eq!(m.uploads_in_flight.load(Ordering::Relaxed), 2);
        drop((b, c));
        assert_eq!(m.uploads_in_flight.load(Ordering::Relaxed), 0);
        m.upload_limit.store(0, Ordering::Relaxed);
        let many: Vec<_> = (0..100).map(|_| m.try_upload_slot().unwrap()).collect();
        assert_eq!(many.len(), 100);
    }
}
