//! Memory of the per-object path, counted by a global allocator that wraps the system's: the
//! number of allocations per object, the peak of live heap bytes while an object is measured,
//! and whether anything stays behind (live bytes after many objects against after the first).
//!
//! Measured on `basic-0.02` objects at 64×64 and 128×128, one thread, with the defaults:
//!
//! * what a worker runs per object (`measure_object_all`: render, metacal with noise
//!   symmetrisation, the converged fits, the rows). The work buffers and the images of the
//!   path come from per-thread pools (`shared/src/scratch.rs`; metacal's grids are the
//!   operator's own) and go back to them when the object is done, so once the thread is warm
//!   the object allocates only its returned rows, the variant bookkeeping of
//!   `measure_variants` (four small vectors), the rendered stamp's observation list (two)
//!   and the galaxy profile's box: 7–8 allocations, against 332–339 before the pools;
//! * metacal and the fits alone (`measure_object` on a rendered object): none.
//!
//! A change that adds allocations or keeps memory per object fails here; the figures print
//! with `cargo test -p shearfarm --test alloc -- --nocapture`.
//!
//! The counters are global, so this file holds one test (its own process, one test thread).

use shearfarm::job::{JobSpec, VariantSpec, measure_object_all, render_object};
use shearfarm::measure::{MeasureConfig, measure_object};
use shearfarm::{MultiBandObsList, Observation, Purpose, SfRng, sim};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);
static LIVE: AtomicU64 = AtomicU64::new(0);
static PEAK: AtomicU64 = AtomicU64::new(0);

fn grow(n: u64) {
    let live = LIVE.fetch_add(n, Relaxed) + n;
    PEAK.fetch_max(live, Relaxed);
}

// SAFETY: every call is forwarded to the system allocator unchanged; the counters only observe.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Relaxed);
        grow(l.size() as u64);
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Relaxed);
        grow(l.size() as u64);
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size() as u64, Relaxed);
        // SAFETY: `p` was allocated by `System` with layout `l`.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Relaxed);
        LIVE.fetch_sub(l.size() as u64, Relaxed);
        grow(new as u64);
        // SAFETY: `p` was allocated by `System` with layout `l`.
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// What one stamp size measured: allocations per object, the peak of live heap bytes above
/// the warm state while objects are measured, live bytes after `n` objects above the level
/// after `n / 2` (buffers grown once do not count there, memory kept per object does), and
/// the warm state itself (what the first object leaves per thread: FFT plans, the metacal
/// reconvolver, the buffer pools).
struct Figures {
    allocs: f64,
    peak: u64,
    left: i64,
    warm: u64,
}

/// The job of `n + 1` basic-0.02 objects of stamp `stamp` (`None`: the preset's own stamp
/// rule, the sizes a campaign draws), one variant with the defaults.
fn job(stamp: Option<usize>, n: u32) -> JobSpec {
    let mut spec = sim::preset("basic-0.02").expect("preset");
    spec.stamp_override = stamp;
    JobSpec {
        campaign_seed: 3,
        region: 1000,
        realisation: 0,
        n_objects: n + 1,
        variants: vec![VariantSpec {
            name: "basic-0.02".into(),
            sim: spec,
            measure: MeasureConfig::default(),
        }],
        meds: None,
    }
}

/// [`Figures`] of `one(i)` for objects `1..=n`, after object 0 as the warm-up.
fn figures(n: u32, mut one: impl FnMut(u32)) -> Figures {
    let start = LIVE.load(Relaxed);
    // Warm-up: FFT plans, the metacal reconvolver cache and the per-thread buffers.
    one(0);
    let live0 = LIVE.load(Relaxed);
    PEAK.store(live0, Relaxed);
    let a0 = ALLOCS.load(Relaxed);
    for i in 1..=n / 2 {
        one(i);
    }
    let live1 = LIVE.load(Relaxed);
    for i in n / 2 + 1..=n {
        one(i);
    }
    Figures {
        allocs: (ALLOCS.load(Relaxed) - a0) as f64 / n as f64,
        peak: PEAK.load(Relaxed) - live0,
        left: LIVE.load(Relaxed) as i64 - live1 as i64,
        warm: live0.saturating_sub(start),
    }
}

/// What a worker runs per object: render, metacal, the fits and the rows
/// (`measure_object_all`).
fn per_object(stamp: Option<usize>, n: u32) -> Figures {
    let job = job(stamp, n);
    figures(n, |i| {
        std::hint::black_box(measure_object_all(&job, i));
    })
}

/// The allocations of metacal and the fits alone (`measure_object` on a rendered object,
/// which is then given back to the pool as a worker does): only the measurement is counted.
fn measurement_allocs(stamp: Option<usize>, n: u32) -> f64 {
    let job = job(stamp, n);
    let v = &job.variants[0];
    let mut counted = 0u64;
    figures(n, |i| {
        let (obs, _) = render_object(&v.sim, 3, 1000, 0, i).expect("render");
        let obs = MultiBandObsList::single(obs);
        let mut rng = SfRng::for_key(3, Purpose::MetacalNoise, &[i as u64]);
        let a = ALLOCS.load(Relaxed);
        std::hint::black_box(measure_object(&obs, &v.measure, &mut rng));
        if i > 0 {
            counted += ALLOCS.load(Relaxed) - a;
        }
        for band in obs.bands {
            band.into_iter().for_each(Observation::recycle);
        }
    });
    counted as f64 / n as f64
}

#[test]
fn the_per_object_path_keeps_no_memory_and_allocates_only_its_output() {
    let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
    for stamp in [64, 128] {
        let f = per_object(Some(stamp), 24);
        eprintln!(
            "{stamp}x{stamp}: {:.1} allocations per object, peak {:.2} MiB above the warm \
             state ({:.1} MiB left by the warm-up object), {} bytes more live after 24 objects \
             than after 12",
            f.allocs,
            mib(f.peak),
            mib(f.warm),
            f.left
        );
        // Nothing accumulates from object to object (memory per thread is bounded).
        assert!(f.left.abs() < 4096, "{stamp}: {} bytes kept", f.left);
        // This commit: 8 (64) and 7 (128), from 332 and 339 before the buffer pools: the
        // returned rows, the variant bookkeeping of `measure_variants` (four small vectors),
        // the observation list of the rendered stamp (two) and the galaxy profile's box.
        assert!(
            f.allocs <= 10.0,
            "{stamp}: {} allocations per object",
            f.allocs
        );
        assert!(
            f.peak < 1 << 20,
            "{stamp}: peak {} bytes per object",
            f.peak
        );
        // metacal and the fits allocate nothing once the thread is warm
        let m = measurement_allocs(Some(stamp), 24);
        eprintln!("{stamp}x{stamp}: metacal + fits: {m:.2} allocations per object");
        assert_eq!(m, 0.0, "{stamp}: the measurement allocates");
    }
    // The stamps a campaign draws (mostly 96 pixels, some 64 to 256): the live heap grows
    // until every size has been seen (most likely each new size's reconvolver, from a cache
    // of 8 geometries per thread, and the operator's grids growing), so only the figures are
    // printed. This commit: 27.5 allocations per object (4.4 in
    // metacal + fits), 69.6 MiB more live after 96 objects than after 48; the code before the
    // pools: 354.8 and 62.7 MiB.
    let f = per_object(None, 96);
    let m = measurement_allocs(None, 96);
    eprintln!(
        "stamp mix: {:.1} allocations per object ({m:.2} in metacal + fits), peak {:.2} MiB \
         above the warm state, {:.2} MiB more live after 96 objects than after 48",
        f.allocs,
        mib(f.peak),
        f.left as f64 / (1u64 << 20) as f64
    );
}
