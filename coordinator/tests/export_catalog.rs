//! The exported catalog opens in Python `fitsio` and `astropy.io.fits` with the documented
//! columns and units (`scripts/check_catalog.py`), when both are importable; otherwise the test
//! prints a skip line and passes.

use shearfarm_coordinator::export::{ExportArgs, Format, export};
use shearfarm_coordinator::rowfile::RowFileWriter;
use shearfarm_proto::JobKey;
use shearfarm_proto::testing::sample_row;
use std::path::Path;
use std::process::Command;

fn python_has_fitsio_and_astropy() -> bool {
    Command::new("python3")
        .args(["-c", "import fitsio, astropy"])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn python_fitsio_and_astropy_read_the_documented_columns() {
    if !python_has_fitsio_and_astropy() {
        println!(
            "SKIP: python3 with fitsio and astropy not available; scripts/check_catalog.py not run"
        );
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let mut n = 0;
    for (region, r) in [(3u64, 0u8), (3, 2), (9, 3)] {
        let mut w = RowFileWriter::create(
            &d.path().join("rows"),
            JobKey {
                region,
                realisation: r,
            },
            1,
            1,
            77,
        )
        .unwrap();
        for o in 0..25 {
            let mut row = sample_row(region, r, o, 0);
            if o == 4 {
                row.mcal[2].flags = shearfarm::row::flags::GAL_FAILURE;
                row.mcal[2].g = [f64::NAN; 2];
            }
            w.push(&row).unwrap();
            n += 1;
        }
        w.finish().unwrap();
    }
    std::fs::write(
        d.path().join("campaign.toml"),
        "name = \"py\"\nseed = 77\npreset = \"basic-0.02\"\n",
    )
    .unwrap();
    let mut a = ExportArgs {
        out: d.path().to_owned(),
        format: Format::Fits,
        dest: None,
        per_job: None,
        variant: None,
        campaign: Some(d.path().join("campaign.toml")),
    };
    let fits = export(&a).unwrap().dest;
    a.format = Format::Csv;
    let csv = export(&a).unwrap().dest;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/check_catalog.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&fits)
        .args(["--rows", &n.to_string(), "--csv"])
        .arg(&csv)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "check_catalog.py failed:\n{text}");
    assert!(text.contains("catalog OK"));
}
