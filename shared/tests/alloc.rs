//! Memory of the per-object path, counted by a global allocator that wraps the system's: the
//! number of allocations per object, the peak of live heap bytes while an object is measured,
//! and whether anything stays behind (live bytes after many objects against after the first).
//!
//! Measured on `basic-0.02` objects at 64×64 and 128×128 (render + metacal with noise
//! symmetrisation + the default converged fits), one thread. The work buffers of the path
//! (metacal's grids, column transforms, line and FFT scratch; the LM run's vectors, the
//! covariance inverse) are kept per thread (`shared/src/scratch.rs` and the operator's own
//! buffers), so no allocation grows with the LM steps or the interpolated lines. What is
//! still allocated per object are the structures the path hands on: the rendered observation,
//! the five metacal observations (images, weights, PSF images), the pixel geometry of the
//! object (built once, shared by its five fits), and per fit the model's epoch list, its
//! component list and best point, the PSF mixtures, the guesses and the result's parameter,
//! covariance and flux vectors (about 14 per type). This test bounds that, so that a change
//! which adds allocations or keeps memory per object fails here, and prints the figures
//! (`cargo test -p shearfarm --test alloc -- --nocapture`).
//!
//! The counters are global, so this file holds one test (its own process, one test thread).

use shearfarm::job::{JobSpec, VariantSpec, measure_object_all};
use shearfarm::measure::MeasureConfig;
use shearfarm::sim;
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

/// (allocations per object, peak live bytes above the starting level, live bytes after `n`
/// objects above the level after `n / 2`) for `n` objects of stamp `stamp`. The second half is
/// compared with the first so that buffers grown once (a larger fit buffer for one object:
/// 0.4 MB that stays from the fifth object on at 64×64) do not count, and memory kept per object
/// does.
fn per_object(stamp: usize, n: u32) -> (f64, u64, i64) {
    let mut spec = sim::preset("basic-0.02").expect("preset");
    spec.stamp_override = Some(stamp);
    // what a worker runs per object: render, metacal, the fits, the row
    let job = JobSpec {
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
    };
    let one = |i: u32| {
        std::hint::black_box(measure_object_all(&job, i));
    };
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
    let allocs = (ALLOCS.load(Relaxed) - a0) as f64 / n as f64;
    let peak = PEAK.load(Relaxed) - live0;
    let left = LIVE.load(Relaxed) as i64 - live1 as i64;
    (allocs, peak, left)
}

#[test]
fn the_per_object_path_keeps_no_memory_and_bounded_allocations() {
    // Bounds at about 1.5× what this commit measured (64 and 128: 147 allocations, 1.05 and
    // 2.30 MiB; 332 and 339 allocations before the scratch pools): a guard against
    // regressions, not a target.
    for (stamp, max_allocs, max_peak) in [(64, 220.0, 2u64 << 20), (128, 220.0, 4u64 << 20)] {
        let (allocs, peak, left) = per_object(stamp, 24);
        eprintln!(
            "{stamp}x{stamp}: {allocs:.0} allocations per object, peak {:.2} MiB above the \
             warm state, {left} bytes more live after 24 objects than after 12",
            peak as f64 / (1u64 << 20) as f64
        );
        // Nothing accumulates from object to object (memory per thread is bounded).
        assert!(left.abs() < 4096, "{stamp}: {left} bytes kept");
        assert!(
            allocs < max_allocs,
            "{stamp}: {allocs} allocations per object"
        );
        assert!(peak < max_peak, "{stamp}: peak {peak} bytes per object");
    }
}
