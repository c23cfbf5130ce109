//! The shearfarm coordinator: splits a campaign into jobs (regions × shear realisations),
//! leases them to workers over gRPC, commits each job's rows exactly once, aggregates m and c as
//! jobs finish, and answers progress queries.
//!
//! # Layout
//! - [`campaign`]: the campaign file (TOML), validation, the commented template.
//! - [`book`]: the job state machine (pure, synchronous, time injected).
//! - [`store`]: persistent state behind the [`store::JobStore`] trait (sled, memory).
//! - [`rowfile`]: the binary row files, one per committed job.
//! - [`grpc`]: the service handlers ([`grpc::Coordinator`]) and background tasks.
//! - [`aggregate`], [`outputs`]: running estimators; `summary.json` / `summary.md` /
//!   `campaign.json`.
//! - [`report`]: the `report` (paper tables and figures) and `inspect` commands.
//! - [`auth`]: bearer tokens. [`error`]: [`CoordinatorError`] and its one mapping to `Status`.
//! - [`client`], [`local`]: the `status`/`summary`/`jobs` commands and the one-command local
//!   campaign. [`health`]: the `health` probe command.
//! - [`batch`]: batch-native mode (`plan`, `finalize`, `status --out`, `serve --adopt`): a
//!   campaign run by a job array with no service, from its row files alone.
//! - [`metrics`]: Prometheus `/metrics`; [`address`]: the address file and run epoch.
//!
//! [`serve`] runs a coordinator on a listener until a shutdown future resolves (or, with
//! [`ServeConfig::exit_when_finished`], until the campaign is finished and summarised).
#![warn(missing_docs)]

pub mod address;
pub mod aggregate;
pub mod auth;
pub mod batch;
pub mod book;
/// The campaign file model (in the science core so batch-mode workers resolve it the same way).
pub use shearfarm::campaign;
pub mod client;
pub mod error;
pub mod export;
pub mod exposure;
pub mod grpc;
pub mod health;
pub mod local;
pub mod metrics;
pub mod outputs;
pub mod report;
pub mod rowfile;
mod startup;
pub mod store;

pub use campaign::{Campaign, ResolvedCampaign};
pub use error::{CoordinatorError, Result};
pub use grpc::Coordinator;
pub use outputs::Summary;

use shearfarm_proto::{MAX_MESSAGE_BYTES, pb};
use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

/// Where the coordinator keeps its state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StoreKind {
    /// sled in `<state_dir>/sled` with this page-cache size, bytes.
    Sled {
        /// Page cache, bytes.
        cache_bytes: u64,
    },
    /// In memory (nothing survives the process; tests and throwaway runs).
    Memory,
}

/// PEM-encoded TLS identity of the server.
#[derive(Clone, Debug)]
pub struct TlsIdentity {
    /// Certificate chain (PEM).
    pub cert_pem: Vec<u8>,
    /// Private key (PEM).
    pub key_pem: Vec<u8>,
}

/// Everything [`serve`] needs.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    /// The campaign.
    pub campaign: Campaign,
    /// The campaign file's text (stored with the state, shown by GetCampaign).
    pub campaign_toml: String,
    /// State directory.
    pub state_dir: PathBuf,
    /// State backend.
    pub store: StoreKind,
    /// Output directory override (default: the campaign's `output.dir`).
    pub out_dir: Option<PathBuf>,
    /// Reconstruct the job table from the campaign file and the committed row files.
    pub rebuild_state: bool,
    /// Count the verified row files already in the output directory as done (`serve
    /// --adopt DIR`: finish a campaign a job array started; see [`batch::adopt`]).
    pub adopt: bool,
    /// Bearer token required on every Worker/Campaign RPC (None: open).
    pub token: Option<String>,
    /// Serve TLS with this identity.
    pub tls: Option<TlsIdentity>,
    /// Return once the campaign is finished and its summary written (after `linger`).
    pub exit_when_finished: bool,
    /// How long to keep serving after finishing, so workers hear "campaign finished".
    pub linger: Duration,
    /// After the shutdown signal, how long in-flight calls get before `serve` returns anyway.
    pub shutdown_grace: Duration,
    /// Serve Prometheus metrics at `http://ADDR/metrics` (e.g. `0.0.0.0:9464`).
    pub metrics_listen: Option<String>,
    /// Write the address file here after binding (see [`address`]).
    pub address_file: Option<PathBuf>,
    /// `HOST` or `HOST:PORT` to put in the address file instead of the bound address.
    pub advertise: Option<String>,
    /// Most uploads streaming at once; beyond it uploads get RESOURCE_EXHAUSTED with a retry
    /// hint (0: unlimited). Every running job holds one upload stream.
    pub max_concurrent_uploads: usize,
    /// Fault injection (tests): the store's writes fail with `ENOSPC` while this switch is on
    /// (see [`store::faulty`]). `None` in every real run.
    pub store_faults: Option<store::FaultSwitch>,
    /// A metrics port in use is replaced by a free one (`serve --port-fallback`; see
    /// [`exposure::bind`]).
    pub port_fallback: bool,
}

/// Default of [`ServeConfig::max_concurrent_uploads`].
pub const DEFAULT_MAX_CONCURRENT_UPLOADS: usize = 256;

impl ServeConfig {
    /// A configuration with sled state in `state_dir` and defaults elsewhere.
    pub fn new(campaign: Campaign, campaign_toml: String, state_dir: PathBuf) -> Self {
        ServeConfig {
            campaign,
            campaign_toml,
            state_dir,
            store: StoreKind::Sled {
                cache_bytes: store::SledStore::DEFAULT_CACHE,
            },
            out_dir: None,
            rebuild_state: false,
            adopt: false,
            token: None,
            tls: None,
            exit_when_finished: false,
            linger: Duration::from_secs(2),
            shutdown_grace: Duration::from_secs(5),
            metrics_listen: None,
            address_file: None,
            advertise: None,
            max_concurrent_uploads: DEFAULT_MAX_CONCURRENT_UPLOADS,
            store_faults: None,
            port_fallback: false,
        }
    }
}

/// What [`serve`] ended with.
#[derive(Clone, Debug)]
pub struct ServeOutcome {
    /// Whether the campaign was finished (and summarised) when serving stopped.
    pub finished: bool,
    /// The final summary, if written.
    pub summary: Option<Summary>,
}

impl Coordinator {
    /// Validates the campaign, opens (or rebuilds) the state and restores the job table.
    /// Background tasks start with [`Coordinator::spawn_background`] (done by [`serve`]).
    pub fn open(cfg: &ServeConfig) -> Result<Coordinator> {
        let rc = cfg.campaign.resolve()?;
        let out_dir = cfg
            .out_dir
            .clone()
            .unwrap_or_else(|| rc.campaign.output.dir.clone());
        let (store, book) = startup::open_state(cfg, &rc, &cfg.campaign_toml, &out_dir)?;
        Ok(Coordinator::new(
            rc,
            cfg.campaign_toml.clone(),
            out_dir,
            store,
            book,
        ))
    }
}

/// Runs a coordinator on `listener` until `shutdown` resolves (or the campaign finishes, with
/// `exit_when_finished`). Serves the Worker and Campaign services (bearer token when
/// configured), grpc.health.v1 and reflection.
///
/// # Errors
/// Invalid campaign, unusable state directory, TLS or transport failure.
pub async fn serve(
    config: ServeConfig,
    listener: tokio::net::TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<ServeOutcome> {
    let coord = Coordinator::open(&config)?;
    serve_coordinator(coord, &config, listener, shutdown).await
}

/// [`serve`] for an already opened coordinator (tests inspect `coord.shared` meanwhile).
pub async fn serve_coordinator(
    coord: Coordinator,
    config: &ServeConfig,
    listener: tokio::net::TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<ServeOutcome> {
    use pb::campaign_server::CampaignServer;
    use pb::worker_server::WorkerServer;
    use tonic::service::interceptor::InterceptedService;

    coord.spawn_background();
    let addr = listener.local_addr().ok();
    let m = &coord.shared.metrics;
    m.upload_limit.store(
        config.max_concurrent_uploads,
        std::sync::atomic::Ordering::Relaxed,
    );
    if let Some(ml) = &config.metrics_listen {
        let (l, _) = exposure::bind(ml, config.port_fallback)
            .await
            .map_err(|reason| CoordinatorError::Invalid {
                what: "metrics address",
                reason,
            })?;
        tracing::info!(addr = ?l.local_addr().ok(), "metrics at http://ADDR/metrics");
        tokio::spawn(metrics::serve_http(coord.clone(), l));
    }
    if let Some(path) = &config.address_file {
        let epoch = address::next_run_epoch(&config.state_dir)?;
        m.run_epoch
            .store(epoch, std::sync::atomic::Ordering::Relaxed);
        let bound = addr.ok_or_else(|| CoordinatorError::Invalid {
            what: "listener",
            reason: "no local address".into(),
        })?;
        let rec = address::AddressRecord {
            url: address::advertised_url(bound, config.advertise.as_deref(), config.tls.is_some()),
            epoch,
            pid: std::process::id(),
            started: address::rfc3339_utc(grpc::now_ms()),
        };
        address::write_address_file(path, &rec)?;
        tracing::info!(file = %path.display(), url = %rec.url, epoch, "wrote the address file");
    }
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter.set_serving::<WorkerServer<Coordinator>>().await;
    reporter.set_serving::<CampaignServer<Coordinator>>().await;
    // A storage fault (see grpc::storage) makes "" and the Worker service NOT_SERVING until it
    // clears; the Campaign service (status, jobs) keeps serving.
    {
        let reporter = reporter.clone();
        let mut faults = coord.shared.storage_fault.subscribe();
        let stopping = coord.shared.shutting_down.subscribe();
        tokio::spawn(async move {
            while faults.changed().await.is_ok() {
                if *stopping.borrow() {
                    return;
                }
                let status = if faults.borrow_and_update().is_some() {
                    tonic_health::ServingStatus::NotServing
                } else {
                    tonic_health::ServingStatus::Serving
                };
                reporter.set_service_status("", status).await;
                reporter
                    .set_service_status(
                        <WorkerServer<Coordinator> as tonic::server::NamedService>::NAME,
                        status,
                    )
                    .await;
            }
        });
    }
    // v1 and v1alpha (older grpcurl releases only speak v1alpha).
    let reflection_builder = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(shearfarm_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_err =
        |e: tonic_reflection::server::Error| CoordinatorError::Task(format!("reflection: {e}"));
    let reflection = reflection_builder().build_v1().map_err(reflection_err)?;
    let reflection_alpha = reflection_builder()
        .build_v1alpha()
        .map_err(reflection_err)?;
    let auth = auth::RequireToken::new(config.token.clone());
    let worker = WorkerServer::new(coord.clone())
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let campaign = CampaignServer::new(coord.clone())
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let mut builder = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(Duration::from_secs(30)))
        .http2_keepalive_timeout(Some(Duration::from_secs(20)));
    if let Some(tls) = &config.tls {
        let id = tonic::transport::Identity::from_pem(&tls.cert_pem, &tls.key_pem);
        builder = builder.tls_config(tonic::transport::ServerTlsConfig::new().identity(id))?;
    }
    let router = builder
        .add_service(health)
        .add_service(reflection)
        .add_service(reflection_alpha)
        .add_service(InterceptedService::new(worker, auth.clone()))
        .add_service(InterceptedService::new(campaign, auth));

    // Stop on the caller's signal, or once finished (+ linger) when asked to.
    let shared = coord.shared.clone();
    let exit_when_finished = config.exit_when_finished;
    let linger = config.linger;
    let (started_tx, started_rx) = tokio::sync::oneshot::channel::<()>();
    let signal = async move {
        let mut fin = shared.finished.subscribe();
        let finished = async {
            if exit_when_finished {
                let _ = fin.wait_for(|f| *f).await;
                tokio::time::sleep(linger).await;
            } else {
                std::future::pending::<()>().await;
            }
        };
        tokio::select! {
            _ = shutdown => tracing::info!("shutdown requested"),
            _ = finished => tracing::info!("campaign finished"),
        }
        reporter
            .set_service_status("", tonic_health::ServingStatus::NotServing)
            .await;
        shared.shutting_down.send_replace(true);
        let _ = started_tx.send(());
    };
    tracing::info!(addr = ?addr, campaign = %coord.shared.campaign.campaign.name, jobs = coord.counts().total(), tls = config.tls.is_some(), auth = config.token.is_some(), "coordinator serving");
    // The socket options go on the accepted connections here: the builder's `tcp_nodelay` and
    // `tcp_keepalive` apply only to listeners tonic binds itself, not to `serve_with_incoming`.
    // Without TCP_NODELAY every response of more than one segment (a lease with its job spec,
    // a page of jobs) waited for the client's delayed ACK: 40 ms per call (load benchmark).
    let incoming = tonic::transport::server::TcpIncoming::from(listener)
        .with_nodelay(Some(true))
        .with_keepalive(Some(Duration::from_secs(60)));
    let serve = router.serve_with_incoming_shutdown(incoming, signal);
    let grace = config.shutdown_grace;
    // tonic waits for in-flight calls after the signal; bound that wait.
    let bounded_after_signal = async move {
        if started_rx.await.is_ok() {
            tokio::time::sleep(grace).await;
        } else {
            std::future::pending::<()>().await;
        }
    };
    tokio::select! {
        r = serve => r?,
        _ = bounded_after_signal => tracing::warn!("in-flight calls did not finish within the shutdown grace; stopping anyway"),
    }
    coord.shared.shutting_down.send_replace(true);
    if let Err(e) = coord.shared.store.flush() {
        tracing::error!(cause = %e, "final flush of the state failed");
    }
    let summary = grpc::lock(&coord.shared.summary).clone();
    Ok(ServeOutcome {
        finished: *coord.shared.finished.borrow(),
        summary,
    })
}
