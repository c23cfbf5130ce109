//! Mixed builds (issue 17, defect 2): the spec schema is checked at Register, a build
//! difference is only logged and remembered, and "local" failures are not charged to the job.

use super::*;
use crate::{Campaign, ServeConfig, StoreKind};
use pb::worker_server::Worker as _;
use shearfarm_proto::build_info::{BUILD, SPEC_SCHEMA};
use tonic::{Code, Request};

fn coordinator(dir: &std::path::Path) -> Coordinator {
    let toml = "name = \"b\"\npreset = \"basic-0.02\"\nobjects_per_region = 2\n[regions]\npixels = [10, 11]\n[lease]\nttl_s = 60\nheartbeat_s = 10\nmax_attempts = 1\n[output]\nlive_replicates = 0\n";
    let c = Campaign::from_toml(toml).unwrap();
    let mut cfg = ServeConfig::new(c, toml.into(), dir.join("state"));
    cfg.store = StoreKind::Memory;
    cfg.out_dir = Some(dir.join("out"));
    Coordinator::open(&cfg).unwrap()
}

fn req(schema: u32, build: &str) -> Request<pb::RegisterRequest> {
    Request::new(pb::RegisterRequest {
        protocol_version: shearfarm_proto::PROTOCOL_VERSION,
        hostname: "h".into(),
        threads: 1,
        software_version: "t".into(),
        build: build.into(),
        spec_schema: schema,
    })
}

#[tokio::test]
async fn a_spec_schema_mismatch_is_refused_at_register_naming_both_versions() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    for (schema, build) in [(SPEC_SCHEMA + 1, "9.9.9+gfuture"), (0, "")] {
        let e = c.register(req(schema, build)).await.unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition, "{e}");
        let m = e.message();
        assert!(
            m.contains(&format!("worker {schema}"))
                && m.contains(&format!("coordinator {SPEC_SCHEMA}"))
                && m.contains(BUILD),
            "{m}"
        );
        if !build.is_empty() {
            assert!(m.contains(build), "{m}");
        }
    }
    assert!(lock(&c.shared.workers).is_empty());
}

#[tokio::test]
async fn another_build_with_the_same_schema_is_accepted_and_remembered() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let id = c
        .register(req(SPEC_SCHEMA, "0.0.1+gdeadbeef"))
        .await
        .unwrap()
        .into_inner()
        .worker_id;
    assert_eq!(c.worker_build(&id), "0.0.1+gdeadbeef");
    assert_eq!(c.worker_build("nobody"), "");
}

#[tokio::test]
async fn local_failures_are_not_charged_and_a_spinning_worker_is_cut_off() {
    let d = tempfile::tempdir().unwrap();
    let c = coordinator(d.path());
    let w = c
        .register(req(SPEC_SCHEMA, BUILD))
        .await
        .unwrap()
        .into_inner()
        .worker_id;
    for i in 0..MAX_LOCAL_FAILURES {
        let g = c
            .lease_job(Request::new(pb::LeaseJobRequest {
                worker_id: w.clone(),
                wait_ms: 0,
            }))
            .await
            .unwrap()
            .into_inner()
            .grant
            .unwrap();
        let st = c
            .fail(Request::new(pb::FailRequest {
                worker_id: w.clone(),
                key: g.key,
                epoch: g.epoch,
                class: pb::FailureClass::Local as i32,
                message: format!("cannot open /scratch/f{i}.fits"),
            }))
            .await
            .unwrap()
            .into_inner()
            .state;
        // max_attempts = 1: a charged failure would have failed the job.
        assert_eq!(st, pb::JobState::Pending as i32);
        let k = JobKey::try_from(g.key.unwrap()).unwrap();
        let r = lock(&c.shared.book).get(k).unwrap().clone();
        assert_eq!((r.failures, r.state), (0, crate::book::JobState::Pending));
        assert!(r.last_error.unwrap().contains("local failure"));
    }
    assert_eq!(c.counts().failed, 0);
    let e = c
        .lease_job(Request::new(pb::LeaseJobRequest {
            worker_id: w.clone(),
            wait_ms: 0,
        }))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e}");
    assert!(e.message().contains("local failures"), "{e}");
    // Another worker still gets the jobs.
    let w2 = c
        .register(req(SPEC_SCHEMA, BUILD))
        .await
        .unwrap()
        .into_inner()
        .worker_id;
    let g = c
        .lease_job(Request::new(pb::LeaseJobRequest {
            worker_id: w2,
            wait_ms: 0,
        }))
        .await
        .unwrap()
        .into_inner();
    assert!(g.grant.is_some());
}
