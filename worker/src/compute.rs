//! Measuring a job's objects: the only file of the worker that calls the science core.
//!
//! A job is the list of `(variant, object)` pairs of its [`JobSpec`], enumerated by a row index
//! `i` in `0..spec.n_rows()` (object-major: every variant of object 0, then object 1, ...), so the
//! list itself is never materialised. The pairs are measured in parallel on a dedicated rayon
//! pool — never on the tokio runtime's threads — and every row is pushed into a bounded channel
//! with `blocking_send`: when the uploader falls behind, the compute threads block, so the rows
//! in memory are bounded by the pool size plus the channel capacity, not by the region size.

use shearfarm::ShapeRow;
use shearfarm::job::JobSpec;
use shearfarm::job_meds::MedsJobReader;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};

/// Shared, lock-free state of one running job: rows produced so far and a cancel flag.
#[derive(Debug, Default)]
pub struct JobProgress {
    rows_done: AtomicU64,
    cancelled: AtomicBool,
}

impl JobProgress {
    /// Rows measured so far (not necessarily uploaded yet).
    pub fn rows_done(&self) -> u64 {
        self.rows_done.load(Ordering::Relaxed)
    }

    /// Asks the compute threads to stop at the next object.
    pub fn cancel(&self) {
        self.cancelled.store(true, Ordering::Relaxed);
    }

    /// Whether [`cancel`](Self::cancel) was called.
    pub fn is_cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }
}

/// Why a job's computation did not produce all its rows.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ComputeError {
    /// The measurement of one object panicked or failed: a job error, reported with `Fail`.
    #[error("measuring variant {variant} object {object} failed: {message}")]
    Measurement {
        /// Variant index within the campaign.
        variant: usize,
        /// Object index within the region.
        object: u32,
        /// The panic or error message.
        message: String,
    },
    /// The job was cancelled (lease lost, shutdown) or the row receiver went away.
    #[error("cancelled")]
    Cancelled,
    /// Something local to this worker failed before measuring (a job input file cannot be
    /// opened): reported with the "local" failure class, not charged to the job.
    #[error("{message}")]
    Local {
        /// What failed, naming the file.
        message: String,
    },
}

/// Test and demo knobs. Not for production use.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultInjection {
    /// Sleep this long after measuring each object (makes jobs slow enough to kill mid-way).
    pub delay_per_row: Duration,
    /// Panic instead of measuring this `(variant, object)` in every job.
    pub panic_at: Option<(usize, u32)>,
    /// Announce this job-spec schema at Register instead of the build's own: plays a worker
    /// of another build (the chaos harness; the coordinator must refuse it at Register).
    pub spec_schema: Option<u32>,
}

/// The `(variant, object)` pair of row index `i` of a job with `n_objects` objects and
/// `n_variants` variants (object-major order).
///
/// # Panics
/// If `n_variants` is zero.
pub fn row_item(i: u64, n_variants: usize) -> (usize, u32) {
    let nv = n_variants as u64;
    ((i % nv) as usize, (i / nv) as u32)
}

/// Measures one object, turning a panic in the science code into a [`ComputeError`].
///
/// The row is sent as the science core made it: a failed (flagged) measurement may carry NaN,
/// which the coordinator accepts; unflagged measurements must be finite.
pub fn measure_one(
    spec: &JobSpec,
    variant: usize,
    object: u32,
    faults: &FaultInjection,
) -> Result<ShapeRow, ComputeError> {
    measure_one_from(spec, None, variant, object, faults)
}

/// Opens the MEDS files of a job (`None` for a simulated job).
///
/// # Errors
/// A file that cannot be opened or indexed: a local error naming the file
/// ([`ComputeError::Local`]: this worker cannot read it; another may).
pub fn open_meds(spec: &JobSpec) -> Result<Option<MedsJobReader>, ComputeError> {
    match &spec.meds {
        None => Ok(None),
        Some(m) => MedsJobReader::open(m)
            .map(Some)
            .map_err(|e| ComputeError::Local {
                message: format!("opening the job's MEDS files: {e}"),
            }),
    }
}

/// [`measure_one`] for a job whose MEDS files (if any) are already open in `meds`: dispatches
/// to `shearfarm::job_meds` when `spec.meds` is set, else to the simulation.
pub fn measure_one_from(
    spec: &JobSpec,
    meds: Option<&MedsJobReader>,
    variant: usize,
    object: u32,
    faults: &FaultInjection,
) -> Result<ShapeRow, ComputeError> {
    let result = catch_unwind(AssertUnwindSafe(|| {
        if faults.panic_at == Some((variant, object)) {
            panic!("injected fault at variant {variant} object {object}");
        }
        match meds {
            Some(m) => m.measure(spec, variant, object),
            None => shearfarm::job::measure_object(spec, variant, object),
        }
    }));
    if !faults.delay_per_row.is_zero() {
        std::thread::sleep(faults.delay_per_row);
    }
    result.map_err(|payload| ComputeError::Measurement {
        variant,
        object,
        message: panic_message(&*payload),
    })
}

/// Every variant's row of one object, in variant order. A simulated object is measured with
/// `shearfarm::job::measure_object_all` (renders and metacal shared between variants, the
/// same rows bit for bit); a MEDS object variant by variant. A panic is located by measuring
/// the variants one by one, so the error names the variant that panicked.
pub fn measure_object_from(
    spec: &JobSpec,
    meds: Option<&MedsJobReader>,
    object: u32,
    faults: &FaultInjection,
) -> Result<Vec<ShapeRow>, ComputeError> {
    let nv = spec.variants.len();
    // MEDS objects, and an object with an injected fault (which `measure_one_from` raises),
    // go variant by variant.
    let injected = faults.panic_at.is_some_and(|(v, o)| o == object && v < nv);
    if meds.is_some() || injected {
        return (0..nv)
            .map(|v| measure_one_from(spec, meds, v, object, faults))
            .collect();
    }
    match catch_unwind(AssertUnwindSafe(|| {
        shearfarm::job::measure_object_all(spec, object)
    })) {
        Ok(rows) => {
            if !faults.delay_per_row.is_zero() {
                std::thread::sleep(faults.delay_per_row * nv as u32);
            }
            Ok(rows)
        }
        Err(payload) => {
            // Name the variant: the first one that fails on its own.
            for v in 0..nv {
                measure_one_from(spec, None, v, object, faults)?;
            }
            Err(ComputeError::Measurement {
                variant: 0,
                object,
                message: panic_message(&*payload),
            })
        }
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        format!("panic: {s}")
    } else if let Some(s) = payload.downcast_ref::<String>() {
        format!("panic: {s}")
    } else {
        "panic with a non-string payload".to_string()
    }
}

/// Measures every row of `spec` on `pool`, sending each row into `rows` as soon as it is
/// ready (in completion order). Returns at once; the receiver gets `Ok(())` once every row
/// was sent, or the first error (after which no more rows are sent and `rows` is dropped).
///
/// The rows sender is dropped when the computation ends, so the consumer sees the channel
/// close; it must then read the result to tell success from failure.
pub fn spawn_job(
    pool: &rayon::ThreadPool,
    spec: Arc<JobSpec>,
    rows: mpsc::Sender<ShapeRow>,
    progress: Arc<JobProgress>,
    faults: FaultInjection,
) -> oneshot::Receiver<Result<(), ComputeError>> {
    let (done_tx, done_rx) = oneshot::channel();
    let span = tracing::Span::current();
    pool.spawn(move || {
        let _entered = span.enter();
        let result = measure_all(&spec, &rows, &progress, &faults);
        drop(rows);
        let _ = done_tx.send(result);
    });
    done_rx
}

/// Measures every row of `spec` in parallel on the current rayon pool, sending rows into
/// `rows`. Blocks the calling thread; call it from a rayon pool thread, never from the tokio
/// runtime.
pub fn measure_all(
    spec: &JobSpec,
    rows: &mpsc::Sender<ShapeRow>,
    progress: &JobProgress,
    faults: &FaultInjection,
) -> Result<(), ComputeError> {
    use rayon::prelude::*;
    let nv = spec.variants.len();
    if nv == 0 || spec.n_objects == 0 {
        return Ok(());
    }
    let meds = open_meds(spec)?;
    // The first measurement error wins over the `Cancelled` of the threads it stopped.
    let first_error = std::sync::Mutex::new(None);
    // One object at a time, all its variants together: renders and metacal are shared
    // between variants that agree on them (`shearfarm::job::measure_object_all`).
    let result = (0..spec.n_objects).into_par_iter().try_for_each(|object| {
        if progress.is_cancelled() {
            return Err(ComputeError::Cancelled);
        }
        let rows_of_object = match measure_object_from(spec, meds.as_ref(), object, faults) {
            Ok(r) => r,
            Err(e) => {
                // Stop the other threads quickly: the job has failed.
                first_error
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .get_or_insert(e.clone());
                progress.cancel();
                return Err(e);
            }
        };
        for row in rows_of_object {
            rows.blocking_send(row)
                .map_err(|_| ComputeError::Cancelled)?;
            progress.rows_done.fetch_add(1, Ordering::Relaxed);
        }
        Ok(())
    });
    match first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        Some(e) => Err(e),
        None => result,
    }
}

/// Measures every row of `spec` sequentially into a vector, in row-index order (reference
/// runner for tests and benchmarks). MEDS files that cannot be opened give rows flagged
/// `BAD_INPUT`.
pub fn measure_all_vec(spec: &JobSpec) -> Vec<ShapeRow> {
    let nv = spec.variants.len();
    if nv == 0 {
        return Vec::new();
    }
    let meds = open_meds(spec);
    (0..spec.n_rows())
        .map(|i| {
            let (v, o) = row_item(i, nv);
            match &meds {
                Ok(Some(m)) => m.measure(spec, v, o),
                Ok(None) => shearfarm::job::measure_object(spec, v, o),
                Err(_) => shearfarm::job_meds::measure_read_object(
                    Err(shearfarm::row::flags::BAD_INPUT),
                    &spec.variants[v].measure,
                    spec.campaign_seed,
                    spec.region,
                    spec.realisation,
                    o,
                    v,
                ),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use shearfarm::job::VariantSpec;
    use shearfarm::measure::MeasureConfig;

    fn spec(n_objects: u32, n_variants: usize) -> JobSpec {
        // Small stamps keep the real measurement cheap (these tests are about the pipeline).
        let mut sim = shearfarm::sim::preset("basic-0.02").unwrap();
        sim.stamp_override = Some(32);
        let variant = |i: usize| VariantSpec {
            name: format!("v{i}"),
            sim: sim.clone(),
            measure: MeasureConfig::default(),
        };
        JobSpec {
            campaign_seed: 7,
            region: 42,
            realisation: 1,
            n_objects,
            variants: (0..n_variants).map(variant).collect(),
            meds: None,
        }
    }

    #[test]
    fn meds_part_travels_over_the_wire_and_a_missing_file_is_a_local_error() {
        let mut s = spec(3, 1);
        s.meds = Some(shearfarm::job_meds::MedsJob {
            files: vec!["/nonexistent/g1002/f_12.fits".into()],
            psf: shearfarm::job_meds::MedsPsf::Roman,
            use_coadd: true,
        });
        let wire = shearfarm_proto::pb::JobSpec::from(&s);
        assert!(wire.meds_json.contains("g1002"));
        let back = JobSpec::try_from(wire).unwrap();
        assert_eq!(back, s);
        assert!(
            shearfarm_proto::pb::JobSpec::from(&spec(1, 1))
                .meds_json
                .is_empty()
        );
        let (tx, _rx) = mpsc::channel(4);
        let e =
            measure_all(&s, &tx, &JobProgress::default(), &FaultInjection::default()).unwrap_err();
        assert!(
            e.to_string().contains("/nonexistent/g1002/f_12.fits"),
            "{e}"
        );
        assert!(matches!(e, ComputeError::Local { .. }), "{e:?}");
        // The reference runner flags every row instead.
        let rows = measure_all_vec(&s);
        assert_eq!(rows.len(), 3);
        assert!(
            rows.iter()
                .all(|r| r.flags() == shearfarm::row::flags::BAD_INPUT)
        );
    }

    fn pool(n: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    }

    #[test]
    fn row_items_cover_every_pair_once() {
        let mut seen = std::collections::HashSet::new();
        for i in 0..(7 * 3) {
            assert!(seen.insert(row_item(i, 3)));
        }
        assert_eq!(seen.len(), 21);
        assert!(seen.iter().all(|&(v, o)| v < 3 && o < 7));
        assert_eq!(row_item(4, 3), (1, 1));
    }

    #[test]
    fn parallel_rows_equal_sequential_rows() {
        let spec = Arc::new(spec(6, 2));
        let (tx, mut rx) = mpsc::channel(4);
        let progress = Arc::new(JobProgress::default());
        let done = spawn_job(
            &pool(3),
            spec.clone(),
            tx,
            progress.clone(),
            FaultInjection::default(),
        );
        let mut got = Vec::new();
        while let Some(r) = rx.blocking_recv() {
            got.push(r);
        }
        assert_eq!(done.blocking_recv().unwrap(), Ok(()));
        assert_eq!(progress.rows_done(), 12);
        got.sort_by_key(|r| (r.object, r.variant));
        // Bit-for-bit through the canonical encoding (a failed fit's NaN is unequal to itself).
        let digest = shearfarm_proto::digest::digest_rows;
        assert_eq!(digest(&got), digest(&measure_all_vec(&spec)));
    }

    #[test]
    fn bounded_channel_blocks_the_producers() {
        // With nobody reading, at most capacity rows are produced (+ one blocked send per thread).
        let spec = Arc::new(spec(1000, 1));
        let (tx, rx) = mpsc::channel(5);
        let progress = Arc::new(JobProgress::default());
        let done = spawn_job(
            &pool(2),
            spec,
            tx,
            progress.clone(),
            FaultInjection::default(),
        );
        std::thread::sleep(Duration::from_millis(200));
        assert!(
            progress.rows_done() <= 5,
            "rows_done = {}",
            progress.rows_done()
        );
        drop(rx);
        assert_eq!(done.blocking_recv().unwrap(), Err(ComputeError::Cancelled));
    }

    #[test]
    fn a_panic_becomes_a_measurement_error() {
        let spec = Arc::new(spec(8, 2));
        let (tx, mut rx) = mpsc::channel(1000);
        let faults = FaultInjection {
            panic_at: Some((1, 3)),
            ..Default::default()
        };
        let done = spawn_job(&pool(2), spec, tx, Arc::new(JobProgress::default()), faults);
        while rx.blocking_recv().is_some() {}
        match done.blocking_recv().unwrap() {
            Err(ComputeError::Measurement {
                variant,
                object,
                message,
            }) => {
                assert_eq!((variant, object), (1, 3));
                assert!(message.contains("injected fault"), "{message}");
            }
            other => panic!("expected a measurement error, got {other:?}"),
        }
    }

    #[test]
    fn cancel_stops_the_job() {
        let spec = Arc::new(spec(100_000, 1));
        let (tx, mut rx) = mpsc::channel(16);
        let progress = Arc::new(JobProgress::default());
        let faults = FaultInjection {
            delay_per_row: Duration::from_micros(100),
            ..Default::default()
        };
        let done = spawn_job(&pool(2), spec, tx, progress.clone(), faults);
        for _ in 0..10 {
            rx.blocking_recv().unwrap();
        }
        progress.cancel();
        while rx.blocking_recv().is_some() {}
        assert_eq!(done.blocking_recv().unwrap(), Err(ComputeError::Cancelled));
        assert!(progress.rows_done() < 1000);
    }
}
