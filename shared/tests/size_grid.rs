//! Issue 14, deliverable 2: metacal's m over galaxy size, profile, PSF and S/N, shearfarm
//! beside GalSim + converged ngmix on the same pixels.
//!
//! The cells are MEDS files written by `scripts/ngmix_grid.py` (its docstring describes the
//! grid: 0.11″ pixels; a round Gaussian PSF of FWHM 0.176″ or the Roman H158 PSF of SCA 1;
//! Gaussian, exponential and de Vaucouleurs galaxies of hlr 0.1″–1″; ring pairs, each object in
//! the four shear realisations (+g, 0), (−g, 0), (0, +g), (0, −g) on the same sub-pixel offset;
//! noiseless cells at g = 0.02 and 0.1, and exponential galaxies at S/N 10–100, g = 0.02, whose
//! four realisations share one noise field), each with the JSON of ngmix's measurement of every
//! object. Here every object is measured with shearfarm's `MeasureConfig::default()` through the
//! MEDS job reader, with noise symmetrisation off in the noiseless cells (ngmix ran
//! `fixnoise=False` there) and on, with the file's noise image, in the noisy ones (as ngmix).
//!
//! Per cell and code: m1, m2, c1, c2 of the estimator (`shearfarm::stats`: ĝ = ⟨e⟩/⟨R⟩ per
//! realisation, R = ⟨(e(1p) − e(1m))/(2·0.01)⟩ of the component, m = (ĝ(+g) − ĝ(−g))/(2g) − 1),
//! with the bootstrap over ring pairs (`BiasAccumulator::bootstrap`); the paired difference
//! Δm = m(shearfarm) − m(ngmix) with the joint bootstrap (`paired_bootstrap`: the same ring
//! pairs resampled for both codes); the mean over objects of ΔR11/R11 and ΔR22/R22 (shearfarm
//! against ngmix, R of each object's own fits) and the ratio of the mean responses (robust
//! where single noisy R are near 0); the median |Δg| over objects, types and components and
//! the number of objects whose fits found different minima (some |Δg| > 1e-3); and m − g²,
//! metacal's second-order response, for shearfarm. Objects flagged by either code are left out
//! of the pair. One markdown table row per cell. Asserted for every cell: |Δm1|, |Δm2| ≤
//! 3σ(Δ) + 1e-4.
//!
//! Commands (DIR outside the repository, e.g. `/tmp/size-grid`):
//!
//! ```text
//! nice -n 10 python3 scripts/ngmix_grid.py --out DIR > DIR/log.txt 2>&1
//! SIZE_GRID_DIR=DIR cargo test --release -p shearfarm --test size_grid -- --ignored --nocapture
//! ```
//!
//! `SIZE_GRID_ONLY=substring` restricts the cells, `SIZE_GRID_REPLICATES` sets the bootstrap
//! replicates (default 500), `SIZE_GRID_DUMP=DIR2` writes both codes' per-object g, T and flux
//! of every type to `DIR2/<cell>.objects.txt`. Runtime on the whole grid (88 cells, 11264
//! MEDS objects), one grid: 84 s wall, 63 s CPU, release build, `RAYON_NUM_THREADS=1`; the
//! Python script takes 44 minutes of one core. Figures and their reading:
//! `campaigns/results/size-snr-grid.md`.
//!
//! Output grids (`metacal.grid`): every cell is measured with `galsim` (the PSF stamp left out
//! of the grid, GalSim's size for these stamps), and that is what the table and the assertion
//! use; then, unless `SIZE_GRID_PARITY_ONLY` is set, also with `default` and `wide` (twice the
//! default), whose m are printed in a second table against the wide grid's.
//!
//! Measured (2026-12-21): all 88 cells pass on the `galsim` grid (the Roman hlr-1″ Gaussians to
//! 6e-8, the Roman hlr-0.1″ cells to ≤ 5e-6). On shearfarm's default grid two cells failed:
//! there the 64-pixel galaxy stamp is smaller than the 65-pixel PSF stamp, so the default grid
//! is 192 where GalSim's is 128, and m differs by ±2.5e-4 — the 128 grid's wrap-around: the
//! wide grid (384, and 512) gives m1, m2 = 5.14e-4, 4.68e-4, the default 4.57e-4, 5.22e-4,
//! GalSim's 2.00e-4, 7.56e-4. Runtime: 336 s for the three grids on a loaded machine
//! (`RAYON_NUM_THREADS=1`). de Vaucouleurs cells pass, but object by object the two codes' m
//! differ by 2–4e-4 (exponentials: 6e-7); the cause is not known.
//!
//! Oversampled PSF images (`scripts/ngmix_grid.py --psf-oversample 3|2`, 2026-12-21): 54 of
//! the 72 noiseless cells pass; the 18 that fail are every hlr-0.1″ cell and the Roman
//! de Vaucouleurs cells of 0.15″–0.2″ (Δm1 −4e-4 to −3.7e-3), where GalSim cuts the galaxy
//! interpolant at the Nyquist frequency and shearfarm does not (`--galaxy-full-k` removes the
//! cut: the Gaussian-PSF cells then agree to 6e-5); `campaigns/results/size-snr-grid.md`.

use serde_json::Value;
use shearfarm::job_meds::{MedsJob, MedsJobReader, MedsPsf};
use shearfarm::measure::MeasureConfig;
use shearfarm::metacal::OutputGrid;
use shearfarm::stats::{BiasAccumulator, BiasSummary, PairedSummary, paired_bootstrap};
use shearfarm::{ShapeMeasurement, ShapeRow, Truth};
use std::path::{Path, PathBuf};
use std::time::Instant;

const TYPES: [&str; 5] = ["noshear", "1p", "1m", "2p", "2m"];
const STEP: f64 = 0.01;
const SEED: u64 = 1414;

/// One cell's JSON (ngmix's measurement) and its MEDS file.
struct Cell {
    name: String,
    fits: PathBuf,
    json: Value,
}

impl Cell {
    fn setting(&self, key: &str) -> &Value {
        &self.json["settings"][key]
    }
    fn num(&self, key: &str) -> f64 {
        self.setting(key)
            .as_f64()
            .unwrap_or_else(|| panic!("{}: settings.{key} is not a number", self.name))
    }
    fn noiseless(&self) -> bool {
        self.setting("noiseless").as_bool() == Some(true)
    }
    /// Table order: noiseless first, then PSF, profile (gauss, exp, dev), hlr, g, S/N.
    fn key(&self) -> (bool, String, usize, u64, u64, u64) {
        let prof = self.setting("profile").as_str().unwrap_or("");
        let p = ["gauss", "exp", "dev"]
            .iter()
            .position(|x| *x == prof)
            .unwrap_or(3);
        let snr = self.setting("snr").as_f64().unwrap_or(0.0);
        (
            !self.noiseless(),
            self.setting("psf_kind").as_str().unwrap_or("").to_owned(),
            p,
            (self.num("hlr") * 1e4) as u64,
            (self.num("shear") * 1e4) as u64,
            snr as u64,
        )
    }
}

fn cells(dir: &Path, only: Option<&str>) -> Vec<Cell> {
    let mut out = Vec::new();
    let entries =
        std::fs::read_dir(dir).unwrap_or_else(|e| panic!("SIZE_GRID_DIR {}: {e}", dir.display()));
    for e in entries {
        let path = e.expect("directory entry").path();
        if path.extension().and_then(|x| x.to_str()) != Some("json") {
            continue;
        }
        let json: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let Some(name) = json["settings"]["cell"].as_str().map(String::from) else {
            continue; // not a cell of scripts/ngmix_grid.py
        };
        if only.is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let fits = path.with_extension("fits");
        assert!(fits.exists(), "{}: no MEDS file beside it", path.display());
        out.push(Cell { name, fits, json });
    }
    out.sort_by_key(Cell::key);
    out
}

/// What one cell gives.
struct Figures {
    objects: usize,
    flagged_sf: usize,
    flagged_ng: usize,
    sf: BiasSummary,
    ng: BiasSummary,
    d: PairedSummary,
    mean_dr11: f64,
    mean_dr22: f64,
    /// ⟨R(shearfarm)⟩/⟨R(ngmix)⟩ − 1 over the same objects (robust where single R ≈ 0).
    dr11_of_means: f64,
    dr22_of_means: f64,
    median_dg: f64,
    /// Objects (of `objects`) where some type's |Δg| > 1e-3: the fits found different minima.
    split: usize,
    seconds: f64,
}

/// Object index in the estimator (ring twins 2k, 2k+1), ring flag and realisation of MEDS id
/// `id = 8·base + 4·ring + realisation`.
fn layout(id: u64) -> (u32, bool, u8) {
    let (base, ring, s) = (id / 8, (id / 4) % 2, id % 4);
    ((2 * base + ring) as u32, ring == 1, s as u8)
}

fn ngmix_row(o: &Value, object: u32, ring_twin: bool, realisation: u8) -> ShapeRow {
    let mcal: [ShapeMeasurement; 5] = std::array::from_fn(|t| {
        let n = &o[TYPES[t]];
        let num = |v: &Value| v.as_f64().expect("number in the cell JSON");
        ShapeMeasurement {
            g: [num(&n["g"][0]), num(&n["g"][1])],
            t: num(&n["T"]),
            flux: num(&n["flux"]),
            s2n: num(&n["s2n"]),
            psf_t: num(&n["psf_T"]),
            flags: n["flags"].as_u64().expect("flags") as u32
                | n["psf_flags"].as_u64().expect("psf_flags") as u32,
            ..Default::default()
        }
    });
    ShapeRow {
        region: 0,
        realisation,
        object,
        variant: 0,
        ring_twin,
        stamp: 0,
        mcal,
        truth: Truth::default(),
    }
}

fn responses(r: &ShapeRow) -> (f64, f64) {
    (
        (r.mcal[1].g[0] - r.mcal[2].g[0]) / (2.0 * STEP),
        (r.mcal[3].g[1] - r.mcal[4].g[1]) / (2.0 * STEP),
    )
}

fn measure_cell(cell: &Cell, replicates: usize, grid: OutputGrid) -> Figures {
    let t0 = Instant::now();
    let mut cfg = MeasureConfig::default();
    cfg.metacal.fixnoise = !cell.noiseless();
    cfg.metacal.grid = grid;
    let g = cell.num("shear");
    let reader = MedsJobReader::open(&MedsJob {
        files: vec![cell.fits.clone()],
        psf: MedsPsf::FromFile,
        use_coadd: false,
    })
    .expect("open the MEDS file");
    let objs = cell.json["objects"].as_array().expect("objects");
    assert_eq!(reader.n_rows(), objs.len(), "{}: objects", cell.name);
    let mut sf = BiasAccumulator::with_step(g, STEP);
    let mut ng = BiasAccumulator::with_step(g, STEP);
    let (mut dr11, mut dr22) = (Vec::new(), Vec::new());
    let (mut r_sf, mut r_ng) = ([0.0f64; 2], [0.0f64; 2]);
    let (mut dg, mut split) = (Vec::new(), 0);
    let (mut flagged_sf, mut flagged_ng) = (0, 0);
    let mut dump = String::new();
    for (row, o) in objs.iter().enumerate() {
        let id = o["id"].as_u64().expect("id");
        assert_eq!(reader.id_of_row(row), id as i64);
        let (object, twin, s) = layout(id);
        let truth = &o["truth"];
        assert_eq!(truth["realisation"].as_u64(), Some(s as u64), "id {id}");
        assert_eq!(truth["ring"].as_u64() == Some(1), twin, "id {id}");
        let mut a = reader.measure_row(row, &cfg, SEED, 0, s, 0);
        (a.object, a.ring_twin, a.realisation) = (object, twin, s);
        let b = ngmix_row(o, object, twin, s);
        flagged_sf += usize::from(a.flags() != 0);
        flagged_ng += usize::from(b.flags() != 0);
        if a.flags() == 0 && b.flags() == 0 {
            let ((a11, a22), (b11, b22)) = (responses(&a), responses(&b));
            dr11.push(a11 / b11 - 1.0);
            dr22.push(a22 / b22 - 1.0);
            (r_sf[0], r_sf[1], r_ng[0], r_ng[1]) =
                (r_sf[0] + a11, r_sf[1] + a22, r_ng[0] + b11, r_ng[1] + b22);
            let d: Vec<f64> = (0..5)
                .flat_map(|t| (0..2).map(move |k| (t, k)))
                .map(|(t, k)| (a.mcal[t].g[k] - b.mcal[t].g[k]).abs())
                .collect();
            split += usize::from(d.iter().any(|x| *x > 1e-3));
            dg.extend(d);
        }
        for t in 0..5 {
            let (x, y) = (&a.mcal[t], &b.mcal[t]);
            dump += &format!(
                "{id} {t} {} {} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e}\n",
                x.flags, y.flags, x.g[0], x.g[1], y.g[0], y.g[1], x.t, y.t, x.flux, y.flux
            );
        }
        sf.add(&a);
        ng.add(&b);
    }
    if let Some(d) = std::env::var_os("SIZE_GRID_DUMP") {
        let path = Path::new(&d).join(format!("{}.objects.txt", cell.name));
        let head =
            "# id type flags_sf flags_ng g1_sf g2_sf g1_ng g2_ng T_sf T_ng flux_sf flux_ng\n";
        std::fs::write(&path, head.to_owned() + &dump).expect("write the dump");
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let boot = |acc: &BiasAccumulator, who: &str| {
        acc.bootstrap(replicates, SEED)
            .unwrap_or_else(|| panic!("{}: no {who} estimate", cell.name))
    };
    Figures {
        objects: objs.len(),
        flagged_sf,
        flagged_ng,
        sf: boot(&sf, "shearfarm"),
        ng: boot(&ng, "ngmix"),
        d: paired_bootstrap(&ng, &sf, replicates, SEED)
            .expect("same shear")
            .unwrap_or_else(|| panic!("{}: no object usable in both codes", cell.name)),
        mean_dr11: mean(&dr11),
        mean_dr22: mean(&dr22),
        dr11_of_means: r_sf[0] / r_ng[0] - 1.0,
        dr22_of_means: r_sf[1] / r_ng[1] - 1.0,
        median_dg: median(&mut dg),
        split,
        seconds: t0.elapsed().as_secs_f64(),
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

fn pm(v: f64, e: f64) -> String {
    format!("{v:+.2e} ± {e:.1e}")
}

const HEADER: &str = "| PSF | profile | hlr (″) | g | S/N | m1 shearfarm | m2 shearfarm | m1 ngmix | m2 ngmix | Δm1 | Δm2 | m1 − g² | m2 − g² | c1, c2 shearfarm | ⟨ΔR11/R11⟩ | ⟨ΔR22/R22⟩ | ⟨ΔR11⟩/⟨R11⟩ | ⟨ΔR22⟩/⟨R22⟩ | median \\|Δg\\| | objects with \\|Δg\\| > 1e-3 | objects (flagged sf/ng) | s |";

fn table_row(cell: &Cell, f: &Figures) -> String {
    let g = cell.num("shear");
    let snr = cell
        .setting("snr")
        .as_f64()
        .map_or("∞".to_owned(), |s| format!("{s}"));
    let (sf, ng, d) = (&f.sf, &f.ng, &f.d);
    format!(
        "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:+.2e} | {:+.2e} | {:+.1e}, {:+.1e} | {:+.1e} | {:+.1e} | {:+.1e} | {:+.1e} | {:.1e} | {} | {} ({}/{}) | {:.1} |",
        cell.setting("psf_kind").as_str().unwrap_or("?"),
        cell.setting("profile").as_str().unwrap_or("?"),
        cell.num("hlr"),
        g,
        snr,
        pm(sf.m1, sf.m1_err),
        pm(sf.m2, sf.m2_err),
        pm(ng.m1, ng.m1_err),
        pm(ng.m2, ng.m2_err),
        pm(d.dm1, d.dm1_err),
        pm(d.dm2, d.dm2_err),
        sf.m1 - g * g,
        sf.m2 - g * g,
        sf.c1,
        sf.c2,
        f.mean_dr11,
        f.mean_dr22,
        f.dr11_of_means,
        f.dr22_of_means,
        f.median_dg,
        f.split,
        f.objects,
        f.flagged_sf,
        f.flagged_ng,
        f.seconds,
    )
}

#[test]
#[ignore]
fn size_and_snr_grid_against_ngmix() {
    let dir = std::env::var_os("SIZE_GRID_DIR").expect(
        "SIZE_GRID_DIR must name the output directory of scripts/ngmix_grid.py (see the doc comment)",
    );
    let only = std::env::var("SIZE_GRID_ONLY").ok();
    let replicates = std::env::var("SIZE_GRID_REPLICATES")
        .ok()
        .map_or(500, |v| v.parse().expect("SIZE_GRID_REPLICATES"));
    let cells = cells(Path::new(&dir), only.as_deref());
    assert!(
        !cells.is_empty(),
        "no cells in {}",
        Path::new(&dir).display()
    );
    let t0 = Instant::now();
    println!("{HEADER}");
    println!("|{}", "---|".repeat(HEADER.matches(" |").count()));
    let mut failures = Vec::new();
    let mut grids = Vec::new();
    for cell in &cells {
        let f = measure_cell(cell, replicates, OutputGrid::Galsim);
        println!("{}", table_row(cell, &f));
        if std::env::var_os("SIZE_GRID_PARITY_ONLY").is_none() {
            let d = measure_cell(cell, replicates, OutputGrid::Default);
            let w = measure_cell(cell, replicates, OutputGrid::Wide);
            grids.push(format!(
                "| {} | {:+.2e}, {:+.2e} | {:+.2e}, {:+.2e} | {:+.2e}, {:+.2e} | {:+.2e}, {:+.2e} | {:+.2e}, {:+.2e} |",
                cell.name,
                f.sf.m1,
                f.sf.m2,
                d.sf.m1,
                d.sf.m2,
                w.sf.m1,
                w.sf.m2,
                f.sf.m1 - w.sf.m1,
                f.sf.m2 - w.sf.m2,
                d.sf.m1 - w.sf.m1,
                d.sf.m2 - w.sf.m2,
            ));
        }
        for (k, (dm, e)) in [(f.d.dm1, f.d.dm1_err), (f.d.dm2, f.d.dm2_err)]
            .into_iter()
            .enumerate()
        {
            if dm.abs() > 3.0 * e + 1e-4 || !dm.is_finite() {
                failures.push(format!("{}: Δm{} = {dm:+.3e} ± {e:.1e}", cell.name, k + 1));
            }
        }
    }
    if !grids.is_empty() {
        println!(
            "\nshearfarm's m1, m2 on three output grids (metacal.grid; the same objects, so \
             noiseless differences are exact):\n"
        );
        println!(
            "| cell | galsim (the table above) | default | wide | galsim − wide | default − wide |"
        );
        println!("|---|---|---|---|---|---|");
        for g in &grids {
            println!("{g}");
        }
    }
    println!(
        "SIZE-GRID {} cells, {replicates} bootstrap replicates, {:.1} s",
        cells.len(),
        t0.elapsed().as_secs_f64()
    );
    assert!(
        failures.is_empty(),
        "|Δm| > 3σ + 1e-4 in {} cells:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
