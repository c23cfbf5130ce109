//! TLS end to end: a CA and a server certificate (SAN 127.0.0.1 and localhost) are made at
//! test time with the `openssl` command; the coordinator serves TLS, a worker with the CA
//! finishes a tiny campaign over `https://`, the health probe passes with the CA, and plaintext
//! or CA-less clients are refused. Skips, saying so, when `openssl` is not installed.

use super::harness::*;
use shearfarm_coordinator::{TlsIdentity, health};
use shearfarm_proto::pb;
use shearfarm_worker::conn::TlsSettings;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// Writes `ca.pem`, `server.pem`, `server.key` into `dir`; `false` if `openssl` is missing.
fn make_certs(dir: &Path) -> bool {
    let run = |args: &[&str]| {
        let out = Command::new("openssl").args(args).current_dir(dir).output();
        match out {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => panic!("running openssl: {e}"),
            Ok(o) => {
                assert!(
                    o.status.success(),
                    "openssl {args:?}: {}",
                    String::from_utf8_lossy(&o.stderr)
                );
                Some(())
            }
        }
    };
    std::fs::write(
        dir.join("ext.cnf"),
        "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\nsubjectAltName=IP:127.0.0.1,DNS:localhost\n",
    )
    .unwrap();
    let steps: [&[&str]; 4] = [
        &[
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "ca.key",
            "-out",
            "ca.pem",
            "-days",
            "2",
            "-subj",
            "/CN=shearfarm test CA",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
        ],
        &[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "server.key",
            "-out",
            "server.csr",
            "-subj",
            "/CN=localhost",
        ],
        &[
            "x509",
            "-req",
            "-in",
            "server.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            "server.pem",
            "-days",
            "2",
            "-extfile",
            "ext.cnf",
        ],
        &["version"],
    ];
    for s in steps {
        if run(s).is_none() {
            return false;
        }
    }
    true
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_finishes_a_campaign_over_tls_and_plaintext_is_refused() {
    let dir = temp_dir();
    let certs = dir.path().join("certs");
    std::fs::create_dir_all(&certs).unwrap();
    if !make_certs(&certs) {
        eprintln!("SKIPPED: the `openssl` command is not installed; the TLS test needs it");
        return;
    }
    let shape = Shape::new(1, 3);
    let mut cfg = serve_config(&shape, dir.path());
    cfg.tls = Some(TlsIdentity {
        cert_pem: std::fs::read(certs.join("server.pem")).unwrap(),
        key_pem: std::fs::read(certs.join("server.key")).unwrap(),
    });
    let co = InProc::start(cfg).await;
    let https = format!("https://{}", co.addr);

    // The probe: SERVING with the CA; without it (plaintext to a TLS port) not.
    let ep = health::endpoint(&https, Some(&certs.join("ca.pem")), None).unwrap();
    let p = health::wait_serving(&ep, "", None, Duration::from_secs(10)).await;
    assert_eq!(p, health::Probe::Serving);
    let plain = health::endpoint(&co.url, None, None).unwrap();
    let p = health::check_once(&plain, "", None, Duration::from_secs(3)).await;
    assert!(
        !matches!(p, health::Probe::Serving),
        "plaintext probe: {p:?}"
    );

    // A plaintext worker call is refused (the TLS server does not speak h2c).
    let ch = tonic::transport::Channel::from_shared(co.url.clone())
        .unwrap()
        .connect_lazy();
    let mut w = pb::worker_client::WorkerClient::new(ch);
    let r = tokio::time::timeout(
        Duration::from_secs(5),
        w.register(pb::RegisterRequest {
            protocol_version: shearfarm_proto::PROTOCOL_VERSION,
            ..Default::default()
        }),
    )
    .await;
    assert!(
        !matches!(r, Ok(Ok(_))),
        "plaintext register answered: {r:?}"
    );

    // A worker that does not trust the CA cannot register: it gives up.
    let mut wc = worker_config(&https, 1);
    wc.tls = Some(TlsSettings {
        ca_pem: std::fs::read(certs.join("server.pem")).unwrap(), // not a CA
        domain: None,
    });
    wc.give_up_after = Some(Duration::from_secs(1));
    let r = within(
        Duration::from_secs(20),
        "untrusting worker",
        spawn_worker(wc),
    )
    .await
    .unwrap();
    assert!(r.is_err(), "worker without the CA succeeded: {r:?}");

    // The worker with the CA finishes the campaign over TLS.
    let mut wc = worker_config(&https, 1);
    wc.tls = Some(TlsSettings {
        ca_pem: std::fs::read(certs.join("ca.pem")).unwrap(),
        domain: None,
    });
    let stats = within(Duration::from_secs(60), "TLS worker", spawn_worker(wc))
        .await
        .unwrap()
        .expect("worker over TLS");
    assert_eq!(stats.jobs_committed, 4, "{stats:?}");
    co.wait_finished(Duration::from_secs(30)).await;
    let out = co.stop().await;
    assert!(out.finished);
    assert_summary_finite(&out.summary.unwrap());
}
