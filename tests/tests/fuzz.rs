//! Property tests of everything that crosses the wire or the disk (issue 17): the row-file
//! reader, the campaign TOML parser and validator, the address file, and the upload stream
//! handler. Each property runs a few hundred cases from a fixed seed (proptest's deterministic
//! ChaCha runner), so a failure reproduces exactly; nothing here may panic, and nothing invalid
//! may be returned or stored.
//!
//! More cases: `FUZZ_CASES=20000 cargo test --release -p shearfarm-tests --test fuzz`.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use shearfarm::ShapeRow;
use shearfarm_coordinator::campaign::limits;
use shearfarm_coordinator::rowfile::{self, RowFileWriter};
use shearfarm_coordinator::{Campaign, Coordinator, ServeConfig, StoreKind};
use shearfarm_proto::convert::rows::rows_to_batch;
use shearfarm_proto::digest::digest_rows;
use shearfarm_proto::pb::upload_message::Msg;
use shearfarm_proto::pb::worker_server::Worker as _;
use shearfarm_proto::testing::sample_row;
use shearfarm_proto::{JobKey, pb};

fn cases(default: u32) -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A seeded runner: the same cases on every run.
fn runner(n: u32) -> TestRunner {
    let cfg = Config {
        cases: cases(n),
        failure_persistence: None,
        ..Config::default()
    };
    TestRunner::new_with_rng(cfg, TestRng::deterministic_rng(RngAlgorithm::ChaCha))
}

// ------------------------------------------------------------------------------------------
// Row files
// ------------------------------------------------------------------------------------------

fn valid_file(dir: &std::path::Path, n: u32) -> (std::path::PathBuf, Vec<ShapeRow>) {
    let key = JobKey {
        region: 77,
        realisation: 1,
    };
    let rows: Vec<ShapeRow> = (0..n).map(|o| sample_row(77, 1, o, 0)).collect();
    let mut w = RowFileWriter::create(dir, key, 1, 3, 5).unwrap();
    for r in &rows {
        w.push(r).unwrap();
    }
    let (_, p) = w.finish().unwrap();
    (p, rows)
}

#[derive(Clone, Debug)]
enum Damage {
    Truncate(usize),
    Flip(usize, u8),
    Append(Vec<u8>),
}

/// A damaged row file is always reported, never read back as rows (a single flipped byte or
/// a truncation anywhere; CRC-32 detects every burst up to 32 bits).
#[test]
fn row_file_reader_rejects_every_damaged_file() {
    let d = tempfile::tempdir().unwrap();
    let damage = prop_oneof![
        any::<usize>().prop_map(Damage::Truncate),
        (any::<usize>(), 1u8..=255).prop_map(|(i, x)| Damage::Flip(i, x)),
        proptest::collection::vec(any::<u8>(), 1..700).prop_map(Damage::Append),
    ];
    runner(300)
        .run(&(0u32..5, damage), |(n, dmg)| {
            let (p, rows) = valid_file(d.path(), n);
            let good = std::fs::read(&p).unwrap();
            assert_eq!(rowfile::read_all(&p).unwrap().1, rows);
            let bad = match &dmg {
                Damage::Truncate(at) => good[..at % good.len()].to_vec(),
                Damage::Flip(at, x) => {
                    let mut b = good.clone();
                    b[at % good.len()] ^= x;
                    b
                }
                Damage::Append(extra) => [good.clone(), extra.clone()].concat(),
            };
            std::fs::write(&p, &bad).unwrap();
            prop_assert!(rowfile::read_all(&p).is_err(), "{dmg:?} accepted");
            prop_assert!(rowfile::verify(&p).is_err());
            let mut seen = 0;
            // for_each_row may hand out rows before it finds the damage, but must report it.
            prop_assert!(rowfile::for_each_row(&p, |_| seen += 1).is_err());
            prop_assert!(seen <= n);
            Ok(())
        })
        .unwrap();
}

/// Arbitrary bytes (sometimes behind a valid magic) never panic the reader; anything it
/// accepts is self-consistent.
#[test]
fn row_file_reader_survives_arbitrary_bytes() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("job-0000001-0.rows");
    let bytes = (
        any::<bool>(),
        proptest::collection::vec(any::<u8>(), 0..2000),
    )
        .prop_map(|(magic, mut b)| {
            if magic && b.len() >= 8 {
                b[..8].copy_from_slice(rowfile::MAGIC);
            }
            b
        });
    runner(300)
        .run(&bytes, |b| {
            std::fs::write(&p, &b).unwrap();
            if let Ok((h, rows)) = rowfile::read_all(&p) {
                prop_assert_eq!(h.count as usize, rows.len());
                prop_assert_eq!(h.digest, digest_rows(&rows));
            }
            let _ = rowfile::read_header(&p);
            Ok(())
        })
        .unwrap();
}

// ------------------------------------------------------------------------------------------
// Campaign files
// ------------------------------------------------------------------------------------------

fn toml_f64(x: f64) -> String {
    if x.is_nan() {
        "nan".into()
    } else if x.is_infinite() {
        if x > 0.0 { "inf".into() } else { "-inf".into() }
    } else {
        format!("{x:?}")
    }
}

fn wild_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        -10.0f64..1e6,
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(1e300),
        Just(0.0),
    ]
}

fn wild_int() -> impl Strategy<Value = i64> {
    prop_oneof![any::<i64>(), 0i64..300, Just(u32::MAX as i64), Just(-1)]
}

/// Campaign files with wild values: parse + validate never panics, and whatever is accepted
/// is within the limits (finite lease times that cannot overflow a deadline, bounded job
/// sizes and stamps).
#[test]
fn campaign_validation_accepts_only_bounded_campaigns() {
    let fields = (
        (wild_int(), wild_int(), wild_f64(), wild_f64(), wild_f64()),
        (
            wild_int(),
            wild_int(),
            proptest::collection::vec(wild_int(), 0..4),
        ),
        (wild_f64(), wild_f64(), wild_int(), wild_int()),
    );
    runner(400)
        .run(&fields, |((objs, real, ttl, hb, grace), (att, stamp, px), (stall, maxjob, lost, boot))| {
            let px: Vec<String> = px.iter().map(|p| p.to_string()).collect();
            let text = format!(
                "name = \"f\"\npreset = \"basic-0.02\"\nobjects_per_region = {objs}\nrealisations = {real}\n\
                 [regions]\npixels = [{}]\n[sim]\nstamp_override = {stamp}\n\
                 [lease]\nttl_s = {}\nheartbeat_s = {}\nrestart_grace_s = {}\nmax_attempts = {att}\n\
                 max_worker_lost = {lost}\nstall_s = {}\nmax_job_s = {}\n[output]\nbootstrap_replicates = {boot}\n",
                px.join(", "),
                toml_f64(ttl),
                toml_f64(hb),
                toml_f64(grace),
                toml_f64(stall),
                toml_f64(maxjob),
            );
            let Ok(c) = Campaign::from_toml(&text) else {
                return Ok(());
            };
            if let Ok(rc) = c.resolve() {
                let l = &rc.campaign.lease;
                for v in [l.ttl_s, l.heartbeat_s, l.restart_grace_s, l.stall_s, l.max_job_s] {
                    prop_assert!(v.is_finite() && (0.0..=limits::MAX_DURATION_S).contains(&v));
                }
                let now_ms = i64::MAX / 4;
                prop_assert!(now_ms.checked_add((l.ttl_s * 1000.0) as i64).is_some());
                prop_assert!(rc.campaign.objects_per_region <= limits::MAX_OBJECTS_PER_REGION);
                prop_assert!(rc.rows_per_job() <= limits::MAX_ROWS_PER_JOB);
                prop_assert!(!rc.regions.is_empty());
                for v in &rc.variants {
                    prop_assert!(v.sim.stamp_override.is_none_or(|s| s <= limits::MAX_STAMP));
                }
            }
            Ok(())
        })
        .unwrap();
}

/// Arbitrary text as a campaign file: an error, never a panic.
#[test]
fn campaign_parser_survives_arbitrary_text() {
    runner(300)
        .run(&any::<String>(), |s| {
            if let Ok(c) = Campaign::from_toml(&s) {
                let _ = c.resolve();
            }
            Ok(())
        })
        .unwrap();
}

// ------------------------------------------------------------------------------------------
// Address file
// ------------------------------------------------------------------------------------------

/// The worker's address-file parser: arbitrary text never panics and only http(s) URLs are
/// accepted; what the coordinator writes always parses back to the same URL and epoch.
#[test]
fn address_file_parser_round_trips_and_survives_garbage() {
    use shearfarm_coordinator::address::{AddressRecord, write_address_file};
    use shearfarm_worker::discovery::{parse_address, read_address};
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("coordinator.json");
    let garbage = prop_oneof![
        any::<String>(),
        "\\{[ -~]{0,80}\\}",
        ("[ -~]{0,20}", any::<u64>())
            .prop_map(|(u, e)| format!("{{\"url\": \"{u}\", \"epoch\": {e}}}")),
    ];
    runner(300)
        .run(&garbage, |s| {
            if let Ok(a) = parse_address(&s) {
                prop_assert!(a.url.starts_with("http://") || a.url.starts_with("https://"));
            }
            Ok(())
        })
        .unwrap();
    let rec = (
        "[a-z0-9.-]{1,30}",
        any::<u16>(),
        any::<u64>(),
        any::<bool>(),
    );
    runner(200)
        .run(&rec, |(host, port, epoch, tls)| {
            let scheme = if tls { "https" } else { "http" };
            let r = AddressRecord {
                url: format!("{scheme}://{host}:{port}"),
                epoch,
                pid: 7,
                started: "2026-01-01T00:00:00Z".into(),
            };
            write_address_file(&path, &r).unwrap();
            let back = read_address(&path).unwrap();
            prop_assert_eq!(back.url, r.url);
            prop_assert_eq!(back.epoch, epoch);
            Ok(())
        })
        .unwrap();
}

// ------------------------------------------------------------------------------------------
// Upload streams
// ------------------------------------------------------------------------------------------

const N_OBJ: u32 = 4;

/// What is wrong with an otherwise valid upload.
#[derive(Clone, Debug)]
enum Bad {
    Nothing,
    NonFinite(usize, u8),
    ObjectOutOfRange(usize, u32),
    VariantOutOfRange(usize, u16),
    OtherJob(usize),
    Duplicate(usize),
    Missing(usize),
    ShortColumn(usize),
    HeaderRows(u64),
    TrailerCount(u64),
    TrailerDigest(u32),
    NoTrailer,
    SecondHeader,
    EmptyMessage,
    StaleEpoch(u64),
    Junk(Vec<(u8, u64)>),
}

fn bad() -> impl Strategy<Value = Bad> {
    let i = 0usize..N_OBJ as usize;
    prop_oneof![
        Just(Bad::Nothing),
        (i.clone(), 0u8..13).prop_map(|(i, f)| Bad::NonFinite(i, f)),
        (i.clone(), N_OBJ..u32::MAX).prop_map(|(i, o)| Bad::ObjectOutOfRange(i, o)),
        (i.clone(), 1u16..).prop_map(|(i, v)| Bad::VariantOutOfRange(i, v)),
        i.clone().prop_map(Bad::OtherJob),
        i.clone().prop_map(Bad::Duplicate),
        i.clone().prop_map(Bad::Missing),
        (0usize..6).prop_map(Bad::ShortColumn),
        prop_oneof![Just(u64::MAX), 0u64..100].prop_map(Bad::HeaderRows),
        (0u64..100).prop_map(Bad::TrailerCount),
        any::<u32>().prop_map(Bad::TrailerDigest),
        Just(Bad::NoTrailer),
        Just(Bad::SecondHeader),
        Just(Bad::EmptyMessage),
        (2u64..1_000_000).prop_map(Bad::StaleEpoch),
        proptest::collection::vec((0u8..4, any::<u64>()), 0..6).prop_map(Bad::Junk),
    ]
}

fn set_field(r: &mut ShapeRow, f: u8, x: f64) {
    let m = &mut r.mcal[0];
    m.flags = 0;
    match f {
        0 => m.g[0] = x,
        1 => m.g[1] = x,
        2 => m.g_cov[0] = x,
        3 => m.g_cov[1] = x,
        4 => m.g_cov[2] = x,
        5 => m.t = x,
        6 => m.t_err = x,
        7 => m.flux = x,
        8 => m.flux_err = x,
        9 => m.s2n = x,
        10 => m.psf_g[0] = x,
        11 => m.psf_g[1] = x,
        _ => m.psf_t = x,
    }
}

/// Builds the message stream for a grant with one defect; `true` if it should commit.
fn stream(w: &str, g: &pb::JobGrant, bad: &Bad) -> (Vec<pb::UploadMessage>, bool) {
    let k = JobKey::try_from(g.key.unwrap()).unwrap();
    let mut rows: Vec<ShapeRow> = (0..N_OBJ)
        .map(|o| sample_row(k.region, k.realisation, o, 0))
        .collect();
    let mut epoch = g.epoch;
    let mut n_rows = N_OBJ as u64;
    match bad {
        Bad::NonFinite(i, f) => set_field(&mut rows[*i], *f, f64::NAN),
        Bad::ObjectOutOfRange(i, o) => rows[*i].object = *o,
        Bad::VariantOutOfRange(i, v) => rows[*i].variant = *v,
        Bad::OtherJob(i) => rows[*i].region += 1,
        Bad::Duplicate(i) => rows.push(rows[*i]),
        Bad::Missing(i) => {
            rows.remove(*i);
        }
        Bad::HeaderRows(n) if *n != N_OBJ as u64 => n_rows = *n,
        Bad::StaleEpoch(e) => epoch = g.epoch + e,
        _ => {}
    }
    let digest = digest_rows(&rows);
    let mut batch = rows_to_batch(&rows);
    if let Bad::ShortColumn(c) = bad {
        match c {
            0 => {
                batch.object.pop();
            }
            1 => {
                batch.variant.pop();
            }
            2 => {
                batch.stamp.pop();
            }
            3 => batch.noshear.as_mut().unwrap().g1.truncate(1),
            4 => batch.truth = None,
            _ => batch.p2.as_mut().unwrap().flags.push(0),
        }
    }
    let m = |msg| pb::UploadMessage { msg: Some(msg) };
    let header = m(Msg::Header(pb::UploadHeader {
        key: g.key,
        epoch,
        worker_id: w.into(),
        n_rows,
    }));
    let mut count = rows.len() as u64;
    let mut dig = digest;
    match bad {
        Bad::TrailerCount(c) if *c != count => count = *c,
        Bad::TrailerDigest(d) if *d != digest => dig = *d,
        _ => {}
    }
    let mut out = vec![header.clone(), m(Msg::Batch(batch))];
    match bad {
        Bad::SecondHeader => out.push(header),
        Bad::EmptyMessage => out.push(pb::UploadMessage { msg: None }),
        Bad::Junk(items) => {
            out.truncate(1);
            for (kind, x) in items {
                out.push(match kind {
                    0 => m(Msg::Trailer(pb::UploadTrailer {
                        count: *x,
                        digest: *x as u32,
                    })),
                    1 => m(Msg::Batch(pb::RowBatch {
                        region: vec![*x; (*x % 5) as usize],
                        ..Default::default()
                    })),
                    2 => pb::UploadMessage { msg: None },
                    _ => header.clone(),
                });
            }
            return (out, false);
        }
        _ => {}
    }
    if !matches!(bad, Bad::NoTrailer) {
        out.push(m(Msg::Trailer(pb::UploadTrailer { count, digest: dig })));
    }
    let ok = matches!(bad, Bad::Nothing)
        || matches!(bad, Bad::HeaderRows(n) if *n == N_OBJ as u64)
        || matches!(bad, Bad::TrailerCount(c) if *c == N_OBJ as u64)
        || matches!(bad, Bad::TrailerDigest(d) if *d == digest);
    (out, ok)
}

/// Malformed uploads (bad rows, NaN in an unflagged field, out-of-range indices, rows of
/// another job, mismatched columns, huge or wrong counts, junk message sequences, stale
/// epochs): each is refused and stores nothing; the valid upload commits a file that reads
/// back exactly.
#[test]
fn upload_handler_stores_only_valid_uploads() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let toml = format!(
        "name = \"u\"\npreset = \"basic-0.02\"\nobjects_per_region = {N_OBJ}\nrealisations = 1\n[regions]\npixels = [3]\n[lease]\nttl_s = 60\nheartbeat_s = 10\n[output]\nlive_replicates = 0\n"
    );
    runner(250)
        .run(&bad(), |b| {
            let d = tempfile::tempdir().unwrap();
            let c = Campaign::from_toml(&toml).unwrap();
            let mut cfg = ServeConfig::new(c, toml.clone(), d.path().join("state"));
            cfg.store = StoreKind::Memory;
            cfg.out_dir = Some(d.path().join("out"));
            let co = Coordinator::open(&cfg).unwrap();
            let (committed, should) = rt.block_on(async {
                let w = co
                    .register(tonic::Request::new(pb::RegisterRequest {
                        protocol_version: shearfarm_proto::PROTOCOL_VERSION,
                        spec_schema: shearfarm_proto::build_info::SPEC_SCHEMA,
                        ..Default::default()
                    }))
                    .await
                    .unwrap()
                    .into_inner()
                    .worker_id;
                let g = co
                    .lease_job(tonic::Request::new(pb::LeaseJobRequest {
                        worker_id: w.clone(),
                        wait_ms: 0,
                    }))
                    .await
                    .unwrap()
                    .into_inner()
                    .grant
                    .unwrap();
                let (msgs, should) = stream(&w, &g, &b);
                let s = tokio_stream::iter(msgs.into_iter().map(Ok));
                let r = co.upload_stream(tonic::Request::new(s)).await;
                (r.is_ok(), should)
            });
            prop_assert_eq!(committed, should, "{:?}", b);
            let results = co.shared.store.results().unwrap();
            let files = rowfile::list(&co.shared.rows_dir).unwrap();
            let leftovers = std::fs::read_dir(&co.shared.rows_dir)
                .map(|d| {
                    d.flatten()
                        .filter(|e| e.file_name() != rowfile::COMMIT_LOG)
                        .count()
                })
                .unwrap_or(0);
            if should {
                prop_assert_eq!(results.len(), 1);
                let (h, rows) = rowfile::read_all(&files[0]).unwrap();
                prop_assert_eq!(h.count, N_OBJ as u64);
                for (o, r) in rows.iter().enumerate() {
                    prop_assert_eq!(r, &sample_row(3, 0, o as u32, 0));
                }
            } else {
                prop_assert!(results.is_empty());
                prop_assert_eq!(leftovers, 0, "files left after {:?}", b);
                prop_assert_eq!(co.counts().done, 0);
            }
            Ok(())
        })
        .unwrap();
}
