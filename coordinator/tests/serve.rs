//! The coordinator over a real socket on 127.0.0.1:0, in-process: health, authentication,
//! and a whole small campaign through to `summary.json` (synthetic uploader, no worker crate).

use shearfarm::job::{JobSpec, measure_object};
use shearfarm_coordinator::{Campaign, ServeConfig, StoreKind, auth::AttachToken};
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::{
    self, campaign_client::CampaignClient, upload_message::Msg, worker_client::WorkerClient,
};
use std::time::Duration;
use tonic::Code;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

const TOKEN: &str = "test-token-123";

fn config(dir: &std::path::Path, regions: u32, objects: u32) -> ServeConfig {
    let toml = format!(
        "name = \"serve-test\"\npreset = \"basic-0.02\"\nseed = 7\nobjects_per_region = {objects}\n[regions]\ncount = {regions}\n[output]\nbootstrap_replicates = 20\nlive_replicates = 20\n"
    );
    let mut cfg = ServeConfig::new(Campaign::from_toml(&toml).unwrap(), toml, dir.join("state"));
    cfg.store = StoreKind::Memory;
    cfg.out_dir = Some(dir.join("out"));
    cfg.token = Some(TOKEN.into());
    cfg.linger = Duration::from_millis(100);
    cfg
}

async fn start(
    cfg: ServeConfig,
) -> (
    Channel,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<shearfarm_coordinator::ServeOutcome>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let h = tokio::spawn(async move {
        shearfarm_coordinator::serve(cfg, listener, async move {
            let _ = rx.await;
        })
        .await
        .unwrap()
    });
    let ch = Channel::from_shared(addr).unwrap().connect_lazy();
    (ch, tx, h)
}

#[tokio::test]
async fn health_is_open_and_services_require_the_token() {
    let d = tempfile::tempdir().unwrap();
    let (ch, stop, h) = start(config(d.path(), 2, 3)).await;
    let mut health = tonic_health::pb::health_client::HealthClient::new(ch.clone());
    let mut ok = false;
    for _ in 0..50 {
        match health
            .check(tonic_health::pb::HealthCheckRequest {
                service: "shearfarm.v1.Worker".into(),
            })
            .await
        {
            Ok(r) => {
                ok = r.into_inner().status
                    == tonic_health::pb::health_check_response::ServingStatus::Serving as i32;
                break;
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
    assert!(ok, "health reports SERVING for shearfarm.v1.Worker");

    // Reflection (open, like health) lists both services, so grpcurl works without .proto files.
    {
        use tonic_reflection::pb::v1::{
            ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
            server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
        };
        let mut refl = ServerReflectionClient::new(ch.clone());
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut resp = refl
            .server_reflection_info(tokio_stream::iter(vec![req]))
            .await
            .unwrap()
            .into_inner();
        let msg = resp.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = msg.message_response else {
            panic!("unexpected reflection response {msg:?}")
        };
        let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        for want in [
            "shearfarm.v1.Worker",
            "shearfarm.v1.Campaign",
            "grpc.health.v1.Health",
        ] {
            assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
        }
    }

    let mut anon = CampaignClient::new(ch.clone());
    let e = anon
        .get_progress(pb::GetProgressRequest {})
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let mut anon_w = WorkerClient::new(ch.clone());
    let e = anon_w
        .register(pb::RegisterRequest {
            protocol_version: 1,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let mut wrong =
        CampaignClient::with_interceptor(ch.clone(), AttachToken::new(Some("nope")).unwrap());
    assert_eq!(
        wrong
            .get_progress(pb::GetProgressRequest {})
            .await
            .unwrap_err()
            .code(),
        Code::Unauthenticated
    );

    let mut c =
        CampaignClient::with_interceptor(ch.clone(), AttachToken::new(Some(TOKEN)).unwrap());
    let p = c
        .get_progress(pb::GetProgressRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!((p.jobs_total, p.jobs_pending), (8, 8));
    let info = c
        .get_campaign(pb::GetCampaignRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        (info.name.as_str(), info.n_regions, info.objects_per_region),
        ("serve-test", 2, 3)
    );
    let _ = stop.send(());
    let out = tokio::time::timeout(Duration::from_secs(10), h)
        .await
        .unwrap()
        .unwrap();
    assert!(!out.finished);
}

type AuthedWorker = WorkerClient<InterceptedService<Channel, AttachToken>>;

async fn run_jobs(mut w: AuthedWorker) -> u64 {
    let id = w
        .register(pb::RegisterRequest {
            protocol_version: shearfarm_proto::PROTOCOL_VERSION,
            hostname: "t".into(),
            threads: 1,
            software_version: "t".into(),
            build: shearfarm_proto::build_info::BUILD.into(),
            spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
        })
        .await
        .unwrap()
        .into_inner()
        .worker_id;
    let mut n = 0;
    loop {
        let r = w
            .lease_job(pb::LeaseJobRequest {
                worker_id: id.clone(),
                wait_ms: 2000,
            })
            .await
            .unwrap()
            .into_inner();
        let Some(g) = r.grant else {
            if r.campaign_finished {
                return n;
            }
            continue;
        };
        let spec = JobSpec::try_from(g.spec.clone().unwrap()).unwrap();
        let rows: Vec<_> = (0..spec.variants.len())
            .flat_map(|v| (0..spec.n_objects).map(move |o| (v, o)))
            .map(|(v, o)| measure_object(&spec, v, o))
            .collect();
        let msgs = vec![
            pb::UploadMessage {
                msg: Some(Msg::Header(pb::UploadHeader {
                    key: g.key,
                    epoch: g.epoch,
                    worker_id: id.clone(),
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
        ];
        let r = w
            .upload(tokio_stream::iter(msgs))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.outcome, pb::UploadOutcome::Committed as i32);
        n += 1;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_small_campaign_runs_to_its_summary() {
    let d = tempfile::tempdir().unwrap();
    let mut cfg = config(d.path(), 2, 6);
    cfg.exit_when_finished = true;
    let (ch, _stop, h) = start(cfg).await;
    let w = || WorkerClient::with_interceptor(ch.clone(), AttachToken::new(Some(TOKEN)).unwrap());
    let (a, b) = tokio::join!(run_jobs(w()), run_jobs(w()));
    assert_eq!(a + b, 8);
    let out = tokio::time::timeout(Duration::from_secs(30), h)
        .await
        .expect("serve exits when finished")
        .unwrap();
    assert!(out.finished);
    let s = out.summary.unwrap();
    assert!(s.is_final);
    assert_eq!(s.variants.len(), 1);
    let v = &s.variants[0];
    assert_eq!((v.jobs_total, v.jobs_done, v.jobs_failed), (8, 8, 0));
    assert!(
        v.has_estimate && v.m1.is_finite() && v.m1_err.is_finite() && v.c2.is_finite(),
        "{v:?}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.path().join("out/summary.json")).unwrap()).unwrap();
    assert_eq!(json["variants"][0]["jobs_done"], 8);
    let md = std::fs::read_to_string(d.path().join("out/summary.md")).unwrap();
    assert!(md.contains("| basic-0.02 |"), "{md}");
    assert_eq!(
        shearfarm_coordinator::rowfile::list(&d.path().join("out/rows"))
            .unwrap()
            .len(),
        8
    );
}
