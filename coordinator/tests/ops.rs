//! Operations interfaces over real sockets, in-process: the Prometheus `/metrics` endpoint
//! (scraped over TCP and parsed line by line), the address file with its run epoch, the
//! `health` probe functions, and the upload concurrency limit (RESOURCE_EXHAUSTED with a
//! retry hint).

use shearfarm::job::{JobSpec, measure_object};
use shearfarm_coordinator::{Campaign, ServeConfig, StoreKind, health};
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::{self, upload_message::Msg, worker_client::WorkerClient};
use std::collections::HashMap;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tonic::transport::Channel;

fn config(dir: &std::path::Path, regions: u32, objects: u32) -> ServeConfig {
    let toml = format!(
        "name = \"ops-test\"\npreset = \"basic-0.02\"\nseed = 11\nobjects_per_region = {objects}\n[regions]\ncount = {regions}\n[output]\nbootstrap_replicates = 20\nlive_replicates = 20\n"
    );
    let mut cfg = ServeConfig::new(Campaign::from_toml(&toml).unwrap(), toml, dir.join("state"));
    cfg.store = StoreKind::Memory;
    cfg.out_dir = Some(dir.join("out"));
    cfg.linger = Duration::from_millis(100);
    cfg
}

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

struct Running {
    url: String,
    ch: Channel,
    stop: tokio::sync::oneshot::Sender<()>,
    handle: tokio::task::JoinHandle<shearfarm_coordinator::ServeOutcome>,
}

async fn start(cfg: ServeConfig) -> Running {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let handle = tokio::spawn(async move {
        shearfarm_coordinator::serve(cfg, listener, async move {
            let _ = rx.await;
        })
        .await
        .unwrap()
    });
    let ch = Channel::from_shared(url.clone()).unwrap().connect_lazy();
    let ep = health::endpoint(&url, None, None).unwrap();
    let p = health::wait_serving(&ep, "", None, Duration::from_secs(10)).await;
    assert_eq!(p, health::Probe::Serving);
    Running {
        url,
        ch,
        stop,
        handle,
    }
}

async fn register(w: &mut WorkerClient<Channel>) -> String {
    w.register(pb::RegisterRequest {
        protocol_version: shearfarm_proto::PROTOCOL_VERSION,
        hostname: "ops".into(),
        threads: 1,
        software_version: "t".into(),
        build: shearfarm_proto::build_info::BUILD.into(),
        spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
    })
    .await
    .unwrap()
    .into_inner()
    .worker_id
}

/// The three messages of a complete, valid upload of `g`.
fn upload_messages(g: &pb::JobGrant, worker: &str) -> Vec<pb::UploadMessage> {
    let spec = JobSpec::try_from(g.spec.clone().unwrap()).unwrap();
    let rows: Vec<_> = (0..spec.variants.len())
        .flat_map(|v| (0..spec.n_objects).map(move |o| (v, o)))
        .map(|(v, o)| measure_object(&spec, v, o))
        .collect();
    vec![
        pb::UploadMessage {
            msg: Some(Msg::Header(pb::UploadHeader {
                key: g.key,
                epoch: g.epoch,
                worker_id: worker.into(),
                n_rows: rows.len() as u64,
            })),
        },
        pb::UploadMessage {
            msg: Some(Msg::Batch(rows_to_batch(&rows))),
        },
        pb::UploadMessage {
            msg: Some(Msg::Trailer(pb::UploadTrailer {
                count: rows.len() as u64,
                digest: digest_rows(&rows),
            })),
        },
    ]
}

async fn lease(w: &mut WorkerClient<Channel>, id: &str) -> pb::JobGrant {
    w.lease_job(pb::LeaseJobRequest {
        worker_id: id.into(),
        wait_ms: 2000,
    })
    .await
    .unwrap()
    .into_inner()
    .grant
    .expect("a job")
}

/// `GET path` over a raw TCP connection; returns (status line, headers, body).
async fn http_get(addr: &str, path: &str) -> (String, String, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let text = String::from_utf8(buf).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    let (status, headers) = head.split_once("\r\n").unwrap_or((head, ""));
    let len: usize = headers
        .lines()
        .find_map(|l| l.strip_prefix("Content-Length: "))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(len, body.len(), "Content-Length matches the body");
    (status.into(), headers.into(), body.into())
}

/// Parses the text exposition format strictly enough to catch malformed output: every line is
/// a `# HELP`, a `# TYPE` (before the family's samples, once) or a sample
/// `name{k="v",...} value` of a declared family with a float value. Returns the samples keyed
/// by `name{labels}` as printed, and the declared types.
fn parse_exposition(text: &str) -> (HashMap<String, f64>, HashMap<String, String>) {
    let valid_name = |n: &str| {
        !n.is_empty()
            && n.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':')
            && !n.starts_with(|c: char| c.is_ascii_digit())
    };
    let mut samples = HashMap::new();
    let mut types: HashMap<String, String> = HashMap::new();
    let mut helps: HashMap<String, String> = HashMap::new();
    assert!(text.ends_with('\n'), "exposition ends with a newline");
    for line in text.lines() {
        assert!(!line.is_empty(), "empty line in exposition");
        if let Some(rest) = line.strip_prefix("# HELP ") {
            let (name, help) = rest.split_once(' ').expect("HELP has text");
            assert!(valid_name(name) && !help.is_empty(), "{line}");
            assert!(
                helps.insert(name.into(), help.into()).is_none(),
                "HELP twice: {line}"
            );
        } else if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').expect("TYPE has a kind");
            assert!(valid_name(name), "{line}");
            assert!(
                ["counter", "gauge", "histogram", "summary", "untyped"].contains(&kind),
                "{line}"
            );
            assert!(
                !samples
                    .keys()
                    .any(|k: &String| k.split('{').next() == Some(name)),
                "TYPE after samples: {line}"
            );
            assert!(
                types.insert(name.into(), kind.into()).is_none(),
                "TYPE twice: {line}"
            );
        } else {
            assert!(!line.starts_with('#'), "unknown comment {line}");
            let (series, value) = line.rsplit_once(' ').expect("sample has a value");
            let name = series.split('{').next().unwrap();
            assert!(valid_name(name), "{line}");
            assert!(
                types.contains_key(name),
                "sample of an undeclared family: {line}"
            );
            if let Some(labels) = series.strip_prefix(name).filter(|l| !l.is_empty()) {
                let inner = labels
                    .strip_prefix('{')
                    .and_then(|l| l.strip_suffix('}'))
                    .expect("labels in braces");
                for pair in inner.split("\",") {
                    let (k, v) = pair.split_once("=\"").expect("label k=\"v\"");
                    assert!(valid_name(k), "{line}");
                    assert!(!v.trim_end_matches('"').contains('"'), "{line}");
                }
            }
            let v: f64 = match value {
                "+Inf" => f64::INFINITY,
                "-Inf" => f64::NEG_INFINITY,
                "NaN" => f64::NAN,
                v => v.parse().unwrap_or_else(|_| panic!("bad value in {line}")),
            };
            if types[name] == "counter" {
                assert!(name.ends_with("_total"), "counter without _total: {line}");
                assert!(v >= 0.0, "{line}");
            }
            assert!(
                samples.insert(series.to_string(), v).is_none(),
                "duplicate {line}"
            );
        }
    }
    for name in types.keys() {
        assert!(helps.contains_key(name), "no HELP for {name}");
    }
    (samples, types)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_a_lease_and_a_commit() {
    let d = tempfile::tempdir().unwrap();
    let mut cfg = config(d.path(), 2, 3);
    let maddr = format!("127.0.0.1:{}", free_port());
    cfg.metrics_listen = Some(maddr.clone());
    let run = start(cfg).await;

    // Before any work.
    let (status, headers, body) = http_get(&maddr, "/metrics").await;
    assert_eq!(status, "HTTP/1.1 200 OK");
    assert!(headers.contains("text/plain; version=0.0.4"), "{headers}");
    let (s, types) = parse_exposition(&body);
    assert_eq!(s["shearfarm_jobs{state=\"pending\"}"], 8.0);
    assert_eq!(s["shearfarm_campaign_jobs"], 8.0);
    assert!(!s.contains_key("shearfarm_bias_m1{variant=\"basic-0.02\"}"));
    assert_eq!(s["shearfarm_rows_committed_total"], 0.0);
    assert_eq!(types["shearfarm_jobs"], "gauge");
    assert_eq!(types["shearfarm_lease_expiries_total"], "counter");
    let start = s["process_start_time_seconds"];
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    assert!(start <= now && start > now - 600.0, "{start} vs {now}");

    // Four leases and commits: the four shear realisations of the first region (jobs are
    // granted in key order), enough for a live m and c.
    let mut w = WorkerClient::new(run.ch.clone());
    let id = register(&mut w).await;
    let mut g = None;
    for r in 0..4 {
        let grant = lease(&mut w, &id).await;
        let key = grant.key.unwrap();
        assert_eq!(key.realisation, r, "{key:?}");
        let msgs = upload_messages(&grant, &id);
        let resp = w
            .upload(tokio_stream::iter(msgs))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(resp.outcome, pb::UploadOutcome::Committed as i32);
        g = Some(grant);
    }
    let g = g.unwrap();
    // A second upload of the same job is a duplicate; one with a wrong epoch is refused.
    let r = w
        .upload(tokio_stream::iter(upload_messages(&g, &id)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.outcome, pb::UploadOutcome::Duplicate as i32);
    let g2 = lease(&mut w, &id).await;
    let mut stale = g2.clone();
    stale.epoch += 100;
    let e = w
        .upload(tokio_stream::iter(upload_messages(&stale, &id)))
        .await
        .unwrap_err();
    assert_ne!(e.code(), tonic::Code::Ok);

    // The live estimate is folded in the background: poll until it shows.
    let mut s = HashMap::new();
    for _ in 0..100 {
        let (_, _, body) = http_get(&maddr, "/metrics").await;
        s = parse_exposition(&body).0;
        if s.contains_key("shearfarm_bias_m1{variant=\"basic-0.02\"}") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(s["shearfarm_jobs{state=\"done\"}"], 4.0);
    assert_eq!(s["shearfarm_jobs{state=\"leased\"}"], 1.0);
    assert_eq!(s["shearfarm_jobs{state=\"pending\"}"], 3.0);
    assert_eq!(
        s["shearfarm_rows_committed_total"], 12.0,
        "4 jobs x 3 objects x 1 variant"
    );
    assert_eq!(s["shearfarm_lease_calls_total{outcome=\"granted\"}"], 5.0);
    assert_eq!(s["shearfarm_lease_expiries_total"], 0.0);
    assert_eq!(s["shearfarm_uploads_total{outcome=\"committed\"}"], 4.0);
    assert_eq!(s["shearfarm_uploads_total{outcome=\"duplicate\"}"], 1.0);
    assert_eq!(s["shearfarm_uploads_rejected_total{reason=\"lease\"}"], 1.0);
    assert_eq!(s["shearfarm_uploads_rejected_total{reason=\"busy\"}"], 0.0);
    assert_eq!(s["shearfarm_uploads_in_flight"], 0.0);
    assert_eq!(s["shearfarm_workers_live"], 1.0);
    assert_eq!(s["shearfarm_campaign_finished"], 0.0);
    assert!(s["shearfarm_objects_measured{variant=\"basic-0.02\"}"] > 0.0);
    let m1 = s["shearfarm_bias_m1{variant=\"basic-0.02\"}"];
    let m1e = s["shearfarm_bias_m1_error{variant=\"basic-0.02\"}"];
    assert!(
        m1.is_finite() && m1e.is_finite() && m1e >= 0.0,
        "{m1} ± {m1e}"
    );

    let (status, _, _) = http_get(&maddr, "/nope").await;
    assert_eq!(status, "HTTP/1.1 404 Not Found");
    let _ = run.stop.send(());
    tokio::time::timeout(Duration::from_secs(10), run.handle)
        .await
        .unwrap()
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn address_file_carries_url_and_an_increasing_epoch() {
    let d = tempfile::tempdir().unwrap();
    let file = d.path().join("shared/coordinator.addr");
    let mut epochs = Vec::new();
    for _ in 0..2 {
        let mut cfg = config(d.path(), 1, 2);
        cfg.address_file = Some(file.clone());
        let run = start(cfg).await;
        let rec: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
        assert_eq!(
            rec["url"],
            run.url.as_str(),
            "bound to 127.0.0.1: advertised as is"
        );
        assert_eq!(rec["pid"], std::process::id());
        let started = rec["started"].as_str().unwrap();
        assert!(started.len() == 24 && started.ends_with('Z'), "{started}");
        epochs.push(rec["epoch"].as_u64().unwrap());
        let _ = run.stop.send(());
        run.handle.await.unwrap();
    }
    assert_eq!(epochs, vec![1, 2]);
    // --advertise replaces the host (and port).
    let mut cfg = config(d.path(), 1, 2);
    cfg.address_file = Some(file.clone());
    cfg.advertise = Some("node-ib0:7777".into());
    let run = start(cfg).await;
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(rec["url"], "http://node-ib0:7777");
    assert_eq!(rec["epoch"], 3);
    let _ = run.stop.send(());
    run.handle.await.unwrap();
    // After shutdown, the probe reports the coordinator unreachable.
    let ep = health::endpoint(&run.url, None, None).unwrap();
    let p = health::check_once(&ep, "", None, Duration::from_secs(2)).await;
    assert!(matches!(p, health::Probe::Unreachable(_)), "{p:?}");
    // An unknown service name is not SERVING.
    let run = start(config(d.path(), 1, 2)).await;
    let ep = health::endpoint(&run.url, None, None).unwrap();
    let p = health::check_once(&ep, "no.such.Service", None, Duration::from_secs(2)).await;
    assert!(!matches!(p, health::Probe::Serving), "{p:?}");
    let p = health::check_once(&ep, "shearfarm.v1.Worker", None, Duration::from_secs(2)).await;
    assert_eq!(p, health::Probe::Serving);
    let _ = run.stop.send(());
    run.handle.await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn uploads_beyond_the_limit_get_resource_exhausted_with_a_hint() {
    let d = tempfile::tempdir().unwrap();
    let mut cfg = config(d.path(), 1, 2);
    cfg.max_concurrent_uploads = 1;
    let maddr = format!("127.0.0.1:{}", free_port());
    cfg.metrics_listen = Some(maddr.clone());
    let run = start(cfg).await;
    let mut w = WorkerClient::new(run.ch.clone());
    let id = register(&mut w).await;
    let g1 = lease(&mut w, &id).await;
    let g2 = lease(&mut w, &id).await;

    // Upload 1: the header goes out, the rest is held back, so it occupies the only slot.
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::UploadMessage>(4);
    let mut m1 = upload_messages(&g1, &id).into_iter();
    tx.send(m1.next().unwrap()).await.unwrap();
    let mut w1 = w.clone();
    let first = tokio::spawn(async move {
        w1.upload(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
    });
    // Wait until the coordinator counts it in flight.
    let mut in_flight = 0.0;
    for _ in 0..100 {
        let (_, _, body) = http_get(&maddr, "/metrics").await;
        in_flight = parse_exposition(&body).0["shearfarm_uploads_in_flight"];
        if in_flight == 1.0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(in_flight, 1.0);

    // Upload 2 is refused at once with the hint, and stores nothing.
    let e = w
        .upload(tokio_stream::iter(upload_messages(&g2, &id)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
    let hint: u64 = e
        .metadata()
        .get("retry-after-ms")
        .expect("retry hint")
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((10..=60_000).contains(&hint), "{hint}");

    // Upload 1 completes; then upload 2 succeeds on retry.
    for m in m1 {
        tx.send(m).await.unwrap();
    }
    drop(tx);
    let r = first.await.unwrap().unwrap().into_inner();
    assert_eq!(r.outcome, pb::UploadOutcome::Committed as i32);
    let r = w
        .upload(tokio_stream::iter(upload_messages(&g2, &id)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.outcome, pb::UploadOutcome::Committed as i32);
    let (_, _, body) = http_get(&maddr, "/metrics").await;
    let s = parse_exposition(&body).0;
    assert_eq!(s["shearfarm_uploads_rejected_total{reason=\"busy\"}"], 1.0);
    assert_eq!(s["shearfarm_uploads_total{outcome=\"committed\"}"], 2.0);
    assert_eq!(s["shearfarm_uploads_limit"], 1.0);
    assert_eq!(s["shearfarm_uploads_in_flight"], 0.0);
    let _ = run.stop.send(());
    run.handle.await.unwrap();
}

#[test]
fn the_exposition_parser_rejects_malformed_text() {
    let ok = "# HELP a_total x\n# TYPE a_total counter\na_total{k=\"v\"} 1\n";
    assert_eq!(parse_exposition(ok).0["a_total{k=\"v\"}"], 1.0);
    for bad in [
        "a 1\n",                                  // undeclared family
        "# HELP a x\n# TYPE a gauge\na one\n",    // bad value
        "# HELP a x\n# TYPE a counter\na 1\n",    // counter without _total
        "# HELP a x\n# TYPE a gauge\na 1\na 2\n", // duplicate series
        "# HELP a x\n# TYPE a gauge\na{k=v} 1\n", // unquoted label
        "# TYPE a gauge\na 1\n",                  // no HELP
    ] {
        let r = std::panic::catch_unwind(|| parse_exposition(bad));
        assert!(r.is_err(), "{bad:?} accepted");
    }
}
