//! Tests of the campaign file: parsing, validation, resolution and the job list.

use super::*;

fn template_options(preset: &str, regions: u32, objects: u32, out: &str) -> TemplateOptions {
    TemplateOptions {
        preset: preset.into(),
        regions,
        objects_per_region: objects,
        out: out.into(),
    }
}

fn opts() -> TemplateOptions {
    template_options("basic-0.02", 8, 30, "out dir")
}

#[test]
fn template_parses_back_and_validates() {
    let text = template(&opts()).unwrap();
    let c = Campaign::from_toml(&text).unwrap();
    let r = c.resolve().unwrap();
    assert_eq!(r.regions.len(), 8);
    assert_eq!(c.objects_per_region, 30);
    assert_eq!(r.variants.len(), 1);
    assert_eq!(r.variants[0].name, "basic-0.02");
    assert_eq!(r.variants[0].sim, crate::sim::preset("basic-0.02").unwrap());
    assert_eq!(r.variants[0].measure, MeasureConfig::default());
    assert_eq!(c.output.dir, PathBuf::from("out dir"));
    assert_eq!(r.job_keys().len(), 32);
    assert_eq!(c.lease, LeaseSettings::default());
    // Every non-blank line that is not a table header or comment is preceded by a comment.
    let lines: Vec<&str> = text.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        if !l.trim().is_empty() && !l.starts_with('#') && !l.starts_with('[') {
            assert!(
                lines[i - 1].starts_with('#') || lines[i - 1].starts_with('['),
                "uncommented: {l}"
            );
        }
    }
}

fn paper_simple_opts() -> TemplateOptions {
    template_options("paper-simple", 480, 200, "paper-simple-out")
}

#[test]
fn paper_simple_template_runs_the_table3_rows_as_variants() {
    let text = template(&paper_simple_opts()).unwrap();
    let c = Campaign::from_toml(&text).unwrap();
    let r = c.resolve().unwrap();
    assert_eq!(c.name, "paper-simple");
    let known: Vec<&str> = PAPER_SIMPLE_VARIANTS
        .iter()
        .copied()
        .filter(|p| crate::sim::preset(p).is_some())
        .collect();
    // The four basic presets always; romanpsf-0.02 once the preset exists.
    assert!(known.len() >= 4);
    let names: Vec<&str> = r.variants.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, known);
    for v in &r.variants {
        assert_eq!(v.sim, crate::sim::preset(&v.name).unwrap(), "{}", v.name);
        assert_eq!(v.measure, MeasureConfig::default());
    }
    let shears: Vec<f64> = r.variants[..4].iter().map(|v| v.sim.shear).collect();
    assert_eq!(shears, [0.02, 0.05, 0.1, 0.02]);
    assert_eq!(
        r.variants[3].sim.sky_level,
        2.0 * r.variants[0].sim.sky_level
    );
    // A member this build does not know is left in, commented out, saying why.
    for m in PAPER_SIMPLE_VARIANTS.iter().filter(|p| !known.contains(p)) {
        assert!(text.contains(&format!("# name = \"{m}\"")), "{m}");
        assert!(text.contains("this build does not know"));
    }
    assert_eq!(r.job_keys().len(), 480 * 4);
    assert_eq!(r.rows_per_job(), 200 * known.len() as u64);
    // Comment rule of the template holds here too.
    let lines: Vec<&str> = text.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        if !l.trim().is_empty() && !l.starts_with('#') && !l.starts_with('[') {
            assert!(
                lines[i - 1].starts_with('#') || lines[i - 1].starts_with('['),
                "uncommented: {l}"
            );
        }
    }
}

#[test]
fn committed_paper_simple_campaign_is_the_template_output() {
    // campaigns/paper-simple.toml is `shearfarm-coordinator campaign --preset paper-simple
    // --out paper-simple-out`; regenerate it with that command when the template (or the
    // preset list, e.g. romanpsf-0.02 arriving) changes.
    let committed = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../campaigns/paper-simple.toml"
    ))
    .unwrap();
    assert_eq!(
        committed,
        template(&paper_simple_opts()).unwrap(),
        "campaigns/paper-simple.toml is stale: regenerate it"
    );
}

#[test]
fn unknown_preset_in_template() {
    let e = template(&TemplateOptions {
        preset: "nope".into(),
        ..opts()
    })
    .unwrap_err();
    assert!(e.to_string().contains("preset"), "{e}");
}

fn base() -> Campaign {
    Campaign::from_toml("name = \"t\"\npreset = \"basic-0.02\"\n[regions]\ncount = 4\n").unwrap()
}

fn field_of(c: &Campaign) -> String {
    match c.validate().unwrap_err() {
        CampaignError::Invalid { field, .. } => field,
        e => panic!("not a field error: {e}"),
    }
}

#[test]
fn minimal_file_defaults() {
    let r = base().resolve().unwrap();
    assert_eq!(r.variants.len(), 1);
    assert_eq!(r.variants[0].name, "basic-0.02");
    assert_eq!(r.campaign.realisations, 4);
    assert_eq!(r.job_keys().len(), 16);
    assert_eq!(r.rows_per_job(), 200);
    let k = r.job_keys()[5];
    assert_eq!(
        k,
        JobKey {
            region: r.regions[1],
            realisation: 1
        }
    );
    assert!(r.contains(k));
    assert!(!r.contains(JobKey {
        region: r.regions[0],
        realisation: 4
    }));
    let spec = r.job_spec(k);
    assert_eq!(
        (spec.region, spec.realisation, spec.n_objects),
        (k.region, 1, 200)
    );
}

#[test]
fn errors_name_the_field() {
    let mut c = base();
    c.lease.ttl_s = 0.0;
    assert_eq!(field_of(&c), "lease.ttl_s");
    let mut c = base();
    c.lease.heartbeat_s = 40.0;
    assert_eq!(field_of(&c), "lease.heartbeat_s");
    let mut c = base();
    c.realisations = 5;
    assert_eq!(field_of(&c), "realisations");
    let mut c = base();
    c.regions.pixels = Some(vec![1, 2, 1]);
    assert_eq!(field_of(&c), "regions.pixels[2]");
    let mut c = base();
    c.regions.pixels = Some(vec![N_PIXELS]);
    assert_eq!(field_of(&c), "regions.pixels[0]");
    let mut c = base();
    c.regions.centre = [10.0, 95.0];
    assert_eq!(field_of(&c), "regions.centre");
    let mut c = base();
    c.objects_per_region = 0;
    assert_eq!(field_of(&c), "objects_per_region");
    let mut c = base();
    c.density_per_arcmin2 = Some(-1.0);
    assert_eq!(field_of(&c), "density_per_arcmin2");
    // A density replaces the count: 40 per arcmin² on a 47.21 arcmin² pixel is 1888.
    let mut c = base();
    c.density_per_arcmin2 = Some(40.0);
    let r = c.resolve().unwrap();
    assert_eq!(r.campaign.objects_per_region, 1888);
    assert!((NSIDE512_PIXEL_AREA_ARCMIN2 - 47.2103).abs() < 1e-3);
    let mut c = base();
    c.preset = Some("basic-9".into());
    assert_eq!(field_of(&c), "preset");
    let mut c = base();
    c.preset = None;
    assert_eq!(field_of(&c), "variants");
    let mut c = base();
    c.variants = vec![
        VariantEntry {
            name: "a".into(),
            preset: None,
            sim: None,
            measure: Default::default(),
        },
        VariantEntry {
            name: "a".into(),
            preset: Some("basic-0.05".into()),
            sim: None,
            measure: Default::default(),
        },
    ];
    assert_eq!(field_of(&c), "variants[1].name");
    c.variants[1].name = "b".into();
    c.variants[1].preset = Some("x".into());
    assert_eq!(field_of(&c), "variants[1].preset");
    c.variants[1].preset = None;
    c.variants[1].measure.metacal.step = -1.0;
    assert_eq!(field_of(&c), "variants[1].measure.metacal.step");
    c.variants[1].measure.metacal.step = 0.01;
    c.variants[1].measure.metacal.target_scale = 0.8;
    assert_eq!(field_of(&c), "variants[1].measure.metacal.target_scale");
    c.variants[1].measure.metacal.target_scale = 1.0;
    let mut bad = crate::sim::preset("basic-0.05").unwrap();
    bad.pixel_scale = -1.0;
    c.variants[1].sim = Some((&bad).into());
    assert!(
        field_of(&c).starts_with("variants[1].sim."),
        "{}",
        field_of(&c)
    );
    c.variants[1].sim = None;
    let r = c.resolve().unwrap();
    assert_eq!(r.variants[0].sim.shear, 0.02);
    let mut c = base();
    c.output.bootstrap_replicates = 1;
    assert_eq!(field_of(&c), "output.bootstrap_replicates");
}

/// A `[variants.sim]` table changes the fields it names of the variant's preset, else of
/// the campaign's default simulation, else of basic-0.02; a misspelt field is named.
#[test]
fn variant_sim_tables_lay_their_fields_over_the_base_simulation() {
    let text = |extra: &str| {
        format!(
            "name = \"t\"\npreset = \"realsize-0.02\"\n[[variants]]\nname = \"a\"\n\
             [[variants]]\nname = \"b\"\n{extra}"
        )
    };
    let r = Campaign::from_toml(&text("[variants.sim]\npsf_oversample = 3\n"))
        .unwrap()
        .resolve()
        .unwrap();
    let mut want = crate::sim::preset("realsize-0.02").unwrap();
    assert_eq!(r.variants[0].sim, want);
    want.psf_oversample = 3;
    assert_eq!(
        r.variants[1].sim, want,
        "realsize-0.02's size distribution kept"
    );
    // Nested tables merge field by field; a variant's own preset is the base.
    let r = Campaign::from_toml(&text(
        "preset = \"romanpsf-0.02\"\n[variants.sim]\nnoise = false\n[variants.sim.psf]\nsca = 7\n",
    ))
    .unwrap()
    .resolve()
    .unwrap();
    let mut want = crate::sim::preset("romanpsf-0.02").unwrap();
    want.noise = false;
    match &mut want.psf {
        crate::sim::PsfModel::Roman { sca, .. } => *sca = 7,
        p => panic!("romanpsf-0.02 has a Roman PSF, not {p:?}"),
    }
    assert_eq!(r.variants[1].sim, want);
    // A top-level [sim] table is laid over the top-level preset.
    let r = Campaign::from_toml(
        "name = \"t\"\npreset = \"basic-0.05\"\n[sim]\nnoise = false\n[[variants]]\nname = \"a\"\n",
    )
    .unwrap()
    .resolve()
    .unwrap();
    let mut want = crate::sim::preset("basic-0.05").unwrap();
    want.noise = false;
    assert_eq!(r.variants[0].sim, want);
    // Errors name the variant and the field.
    let c = Campaign::from_toml(&text("[variants.sim]\npsf_oversampl = 3\n")).unwrap();
    assert_eq!(field_of(&c), "variants[1].sim.psf_oversampl");
    let c = Campaign::from_toml(&text("[variants.sim]\npsf_oversample = \"x\"\n")).unwrap();
    assert_eq!(field_of(&c), "variants[1].sim.psf_oversample");
    let c = Campaign::from_toml(&text("[variants.sim]\npixel_scale = -1.0\n")).unwrap();
    assert_eq!(field_of(&c), "variants[1].sim.pixel_scale");
}

#[test]
fn unknown_keys_are_parse_errors_naming_the_key() {
    let e = Campaign::from_toml("name = \"t\"\npreset = \"basic-0.02\"\n[lease]\nttl = 3\n")
        .unwrap_err();
    assert!(e.to_string().contains("ttl"), "{e}");
}

#[test]
fn explicit_pixels_keep_order() {
    let mut c = base();
    c.regions.pixels = Some(vec![900, 5, 77]);
    assert_eq!(c.resolve().unwrap().regions, vec![900, 5, 77]);
}
