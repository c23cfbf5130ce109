//! Regression guard on the per-object cost, in instructions rather than seconds (wall and CPU
//! times on the shared development machines are noise; instruction counts under Valgrind's
//! callgrind are exact for a given binary).
//!
//! `per_object_instruction_counts_stay_within_the_baseline` re-runs this test binary under
//! `valgrind --tool=callgrind`, executing only the ignored `instruction_workload` test, which
//! renders and measures `basic-0.02` objects (5 metacal types with noise symmetrisation, the
//! default converged fits) at 64×64 and 128×128. Counting is switched on only inside the
//! three workload functions (`--toggle-collect`) and each one's count is dumped on its own
//! (`--dump-after`), after one untimed warm-up object (FFT plans, the metacal reconvolver
//! cache, thread-local buffers), so the counts are per object and per part:
//! render, metacal, and the full measurement (fits = measurement − metacal).
//!
//! The counts must stay within ±[`TOLERANCE`] of `shared/tests/data/instructions/baseline.json`,
//! which holds the counts of the test profile (`cargo test`, the README command; its
//! opt-level 2 executes about 3× the instructions of the release build's metacal, so the
//! figures are for comparison with each other, not with the benchmarks). A change
//! that moves them on purpose updates the baseline in the same commit:
//!
//! ```text
//! SHEARFARM_INSTRUCTIONS_UPDATE=1 cargo test -p shearfarm --test instructions -- --nocapture
//! ```
//!
//! Without Valgrind on the machine, without AVX2 (the SIMD paths counted), or in another
//! profile (`--release`), the guard says so and passes without measuring: it cannot run there,
//! and a baseline of one profile or code path says nothing about another.

use shearfarm::job::render_object;
use shearfarm::measure::{MeasureConfig, measure_object};
use shearfarm::metacal::metacal;
use shearfarm::{MultiBandObsList, Observation, Purpose, SfRng, sim};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Allowed relative change of any count against the baseline.
const TOLERANCE: f64 = 0.03;
/// Objects per stamp size counted (after the warm-up object).
const OBJECTS: u32 = 2;
const STAMPS: [usize; 2] = [64, 128];
const SEED: u64 = 7;

fn spec(stamp: usize) -> sim::SimSpec {
    let mut s = sim::preset("basic-0.02").expect("preset");
    s.stamp_override = Some(stamp);
    s
}

#[inline(never)]
fn instr_part_render(s: &sim::SimSpec, objects: std::ops::Range<u32>) -> Vec<Observation> {
    // A plain loop: a closure's symbol would match the part's name and toggle counting off.
    let mut out = Vec::new();
    for i in objects {
        out.push(render_object(s, SEED, 1000, 0, i).expect("render").0);
    }
    out
}

#[inline(never)]
fn instr_part_metacal(obs: &[Observation], first: u32, cfg: &MeasureConfig) {
    for (k, o) in obs.iter().enumerate() {
        let mut rng = SfRng::for_key(SEED, Purpose::MetacalNoise, &[first as u64 + k as u64]);
        black_box(metacal(o, &cfg.metacal, &mut rng).expect("metacal"));
    }
}

#[inline(never)]
fn instr_part_measure(obs: &[Observation], first: u32, cfg: &MeasureConfig) {
    for (k, o) in obs.iter().enumerate() {
        let mut rng = SfRng::for_key(SEED, Purpose::MetacalNoise, &[first as u64 + k as u64]);
        let mb = MultiBandObsList::single(o.clone());
        black_box(measure_object(&mb, cfg, &mut rng));
    }
}

/// The measured workload (run only under callgrind by the guard below; harmless alone).
#[test]
#[ignore = "run under callgrind by per_object_instruction_counts_stay_within_the_baseline"]
fn instruction_workload() {
    let cfg = MeasureConfig::default();
    for stamp in STAMPS {
        let s = spec(stamp);
        // Warm-up object 0, not counted.
        let warm = render_object(&s, SEED, 1000, 0, 0).expect("render").0;
        instr_warm(&warm, &cfg);
        let obs = instr_part_render(&s, 1..1 + OBJECTS);
        instr_part_metacal(&obs, 1, &cfg);
        instr_part_measure(&obs, 1, &cfg);
    }
}

#[inline(never)]
fn instr_warm(o: &Observation, cfg: &MeasureConfig) {
    let mut rng = SfRng::for_key(SEED, Purpose::MetacalNoise, &[0]);
    black_box(measure_object(
        &MultiBandObsList::single(o.clone()),
        cfg,
        &mut rng,
    ));
}

fn baseline_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/instructions/baseline.json")
}

/// `totals:` (or `summary:`) of one callgrind dump: instructions executed.
fn dump_total(path: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .find_map(|l| {
            l.strip_prefix("totals:")
                .or_else(|| l.strip_prefix("summary:"))
        })
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

#[test]
fn per_object_instruction_counts_stay_within_the_baseline() {
    if !cfg!(debug_assertions) {
        eprintln!("instruction guard: the baseline is of the test profile; not run in this one");
        return;
    }
    #[cfg(target_arch = "x86_64")]
    let avx2 = std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    let avx2 = false;
    if !avx2 {
        eprintln!("instruction guard: the baseline counts the x86-64 AVX2 paths; not run here");
        return;
    }
    if Command::new("valgrind").arg("--version").output().is_err() {
        eprintln!("instruction guard: valgrind is not installed here; not run");
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("cg.out");
    let exe = std::env::current_exe().expect("test binary");
    let mut cmd = Command::new("valgrind");
    cmd.arg("--tool=callgrind")
        .arg(format!("--callgrind-out-file={}", out.display()))
        .arg("--collect-atstart=no");
    // One toggle pattern for the three parts (Valgrind 3.19 keeps only one --toggle-collect);
    // the parts hold no closures, whose symbols would match it too and toggle counting off.
    cmd.arg("--toggle-collect=instructions::instr_part_*");
    for part in ["render", "metacal", "measure"] {
        cmd.arg(format!("--dump-after=instructions::instr_part_{part}"));
    }
    let run = cmd
        .arg(&exe)
        .args([
            "--exact",
            "instruction_workload",
            "--ignored",
            "--test-threads",
            "1",
        ])
        .output()
        .expect("valgrind runs");
    assert!(
        run.status.success(),
        "callgrind run failed: {}\n{}",
        run.status,
        String::from_utf8_lossy(&run.stderr)
    );
    // One dump per part call, in call order (cg.out.1, cg.out.2, ...): per stamp, render,
    // metacal, measure.
    let mut dumps: Vec<(u32, PathBuf)> = std::fs::read_dir(dir.path())
        .expect("dumps")
        .filter_map(|e| {
            let p = e.ok()?.path();
            let n = p
                .file_name()?
                .to_str()?
                .strip_prefix("cg.out.")?
                .parse()
                .ok()?;
            Some((n, p))
        })
        .collect();
    dumps.sort();
    let counts: Vec<u64> = dumps.iter().filter_map(|(_, p)| dump_total(p)).collect();
    assert_eq!(
        counts.len(),
        3 * STAMPS.len(),
        "expected a dump per part and stamp, got {dumps:?}"
    );
    let mut got = BTreeMap::new();
    for (k, stamp) in STAMPS.iter().enumerate() {
        let per = |i: usize| counts[3 * k + i] / OBJECTS as u64;
        let (render, metacal, measure) = (per(0), per(1), per(2));
        got.insert(format!("render_{stamp}"), render);
        got.insert(format!("metacal_{stamp}"), metacal);
        got.insert(format!("fits_{stamp}"), measure.saturating_sub(metacal));
        got.insert(format!("object_{stamp}"), render + measure);
    }
    for (k, v) in &got {
        eprintln!("instructions per object: {k:12} {v:>14}");
    }
    let path = baseline_path();
    if std::env::var_os("SHEARFARM_INSTRUCTIONS_UPDATE").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let doc = serde_json::json!({
            "what": "instructions per basic-0.02 object-realisation (callgrind, test profile); tests/instructions.rs",
            "counts": got,
        });
        std::fs::write(&path, serde_json::to_string_pretty(&doc).unwrap() + "\n").unwrap();
        eprintln!("instruction guard: baseline written to {}", path.display());
        return;
    }
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e}; write it with SHEARFARM_INSTRUCTIONS_UPDATE=1",
            path.display()
        )
    });
    let doc: serde_json::Value = serde_json::from_str(&text).expect("baseline JSON");
    let mut bad = Vec::new();
    for (k, &v) in &got {
        let b = doc["counts"][k].as_u64().unwrap_or_else(|| {
            panic!("{}: no count {k}", path.display());
        });
        let rel = v as f64 / b as f64 - 1.0;
        eprintln!("  {k:12} {v:>14} baseline {b:>14} ({:+.2} %)", 100.0 * rel);
        if rel.abs() > TOLERANCE {
            bad.push(format!("{k}: {v} against {b} ({:+.2} %)", 100.0 * rel));
        }
    }
    assert!(
        bad.is_empty(),
        "per-object instruction counts moved by more than ±{} % (an intended change updates \
         shared/tests/data/instructions/baseline.json: SHEARFARM_INSTRUCTIONS_UPDATE=1 cargo test -p \
         shearfarm --test instructions -- --nocapture):\n{}",
        100.0 * TOLERANCE,
        bad.join("\n")
    );
}
