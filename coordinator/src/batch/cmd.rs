//! The `plan`, `finalize` and `status --out` commands (argument structs and printing).

use super::{BuildPolicy, FileState, plan, problems_text};
use crate::campaign::{Campaign, ResolvedCampaign};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// Name of the copy of the campaign file that `plan --out` leaves in the output directory
/// (`status --out DIR` reads it when no `--campaign` is given).
pub const CAMPAIGN_TOML: &str = "campaign.toml";

/// Arguments of `shearfarm-coordinator plan`.
#[derive(Clone, Debug, clap::Args)]
pub struct PlanArgs {
    /// Campaign file (TOML).
    #[arg(long)]
    pub campaign: PathBuf,
    /// Also prepare this output directory: DIR/rows/ and a copy of the campaign file as
    /// DIR/campaign.toml (refused if DIR already holds a different campaign file).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print only the `--array` range (`0-N`), for scripts.
    #[arg(long)]
    pub array_only: bool,
}

/// Build checks of `finalize` and `status --out`.
#[derive(Clone, Debug, clap::Args)]
pub struct BuildArgs {
    /// Accept only files made by this build [default: this program's build].
    #[arg(long, value_name = "BUILD", conflicts_with = "any_build")]
    pub build: Option<String>,
    /// Accept files of any build with this build's job-spec schema (and version-1 files,
    /// which record neither).
    #[arg(long)]
    pub any_build: bool,
}

impl BuildArgs {
    /// The policy.
    pub fn policy(&self) -> BuildPolicy {
        match (&self.build, self.any_build) {
            (_, true) => BuildPolicy::Any,
            (Some(b), false) => BuildPolicy::Exactly(b.clone()),
            (None, false) => BuildPolicy::this_build(),
        }
    }
}

/// Arguments of `shearfarm-coordinator finalize`.
#[derive(Clone, Debug, clap::Args)]
pub struct FinalizeArgs {
    /// Campaign file (TOML).
    #[arg(long)]
    pub campaign: PathBuf,
    /// Output directory of the campaign (rows in DIR/rows) [default: the campaign's
    /// output.dir].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Which builds' files are accepted.
    #[command(flatten)]
    pub builds: BuildArgs,
}

fn load(campaign: &Path) -> anyhow::Result<ResolvedCampaign> {
    let (c, _) = Campaign::load(campaign)?;
    Ok(c.resolve()?)
}

/// The plan as text: one `index region realisation file` line per job, then the count and the
/// `--array` line.
pub fn plan_text(rc: &ResolvedCampaign) -> String {
    let keys = plan(rc);
    let mut s = String::from("# index region realisation file\n");
    for (i, k) in keys.iter().enumerate() {
        s.push_str(&format!(
            "{i} {} {} rows/{}\n",
            k.region,
            k.realisation,
            crate::rowfile::file_name(*k)
        ));
    }
    s.push_str(&format!(
        "# {} jobs ({} regions × {} realisations, {} rows each)\n# sbatch --array=0-{}%K deploy/slurm/array/run-job.sbatch\n",
        keys.len(),
        rc.regions.len(),
        rc.campaign.realisations,
        rc.rows_per_job(),
        keys.len().saturating_sub(1)
    ));
    s
}

/// Runs `plan`.
pub fn plan_cmd(a: &PlanArgs) -> anyhow::Result<()> {
    let rc = load(&a.campaign)?;
    if let Some(dir) = &a.out {
        prepare_dir(&a.campaign, dir)?;
    }
    if a.array_only {
        println!("0-{}", plan(&rc).len().saturating_sub(1));
    } else {
        print!("{}", plan_text(&rc));
    }
    Ok(())
}

/// Creates DIR/rows and copies the campaign file to DIR/campaign.toml (atomically).
fn prepare_dir(campaign: &Path, dir: &Path) -> anyhow::Result<()> {
    let text = std::fs::read(campaign)
        .with_context(|| format!("reading the campaign file {}", campaign.display()))?;
    std::fs::create_dir_all(dir.join("rows"))
        .with_context(|| format!("creating {}", dir.join("rows").display()))?;
    let dest = dir.join(CAMPAIGN_TOML);
    if let Ok(old) = std::fs::read(&dest) {
        anyhow::ensure!(
            old == text,
            "{} holds a different campaign file: use another output directory (or remove it if the directory has no rows of that campaign)",
            dest.display()
        );
        return Ok(());
    }
    let tmp = dir.join(format!(".{CAMPAIGN_TOML}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, &text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &dest).with_context(|| format!("writing {}", dest.display()))?;
    Ok(())
}

/// Runs `finalize`; returns whether the summary is final (exit 0) or not (exit 3).
pub fn finalize_cmd(a: &FinalizeArgs) -> anyhow::Result<bool> {
    let rc = load(&a.campaign)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| rc.campaign.output.dir.clone());
    let o = super::finalize(&rc, &out, &a.builds.policy())?;
    let (done, missing, bad) = o.scan.counts();
    eprint!("{}", problems_text(&o.scan, &a.campaign, &out));
    for (k, e) in &o.unreadable {
        eprintln!("job {k}: changed while folding ({e}); not folded");
    }
    if !o.scan.temporaries.is_empty() {
        eprintln!(
            "{} temporary file(s) of interrupted writes in {} (never folded; run-job removes its own)",
            o.scan.temporaries.len(),
            out.join("rows").display()
        );
    }
    println!("{}", crate::outputs::table_markdown(&o.summary));
    println!(
        "{done} of {} jobs verified and folded, {missing} missing, {bad} corrupt or foreign; wrote {} and summary.md{}",
        o.scan.jobs.len(),
        out.join("summary.json").display(),
        if o.is_complete() {
            ""
        } else {
            " (NOT final: rerun the jobs listed above, then finalize again)"
        }
    );
    Ok(o.is_complete())
}

/// Runs `status --out DIR` (campaign file: `campaign`, else DIR/campaign.toml).
pub fn status_cmd(out: &Path, campaign: Option<&Path>, builds: &BuildArgs) -> anyhow::Result<()> {
    let file = campaign
        .map(Path::to_owned)
        .unwrap_or_else(|| out.join(CAMPAIGN_TOML));
    let rc = load(&file).with_context(|| {
        format!(
            "status --out needs the campaign: --campaign FILE, or {} (written by `plan --out`)",
            out.join(CAMPAIGN_TOML).display()
        )
    })?;
    let st = super::status(&rc, out, &builds.policy());
    let (done, missing, bad) = st.scan.counts();
    println!(
        "campaign {}: {} jobs: {done} done, {missing} missing, {bad} corrupt or foreign; regions complete {}/{}",
        rc.campaign.name,
        st.scan.jobs.len(),
        st.regions_complete.0,
        st.regions_complete.1
    );
    for (name, e) in &st.live {
        match e {
            Some(b) => println!(
                "  {name}: m1 = {:.5} ± {:.5}  m2 = {:.5} ± {:.5}  c1 = {:.2e} ± {:.2e}  c2 = {:.2e} ± {:.2e}  ({} objects, complete regions only)",
                b.m1, b.m1_err, b.m2, b.m2_err, b.c1, b.c1_err, b.c2, b.c2_err, b.n_objects
            ),
            None => println!("  {name}: no estimate yet (no complete region)"),
        }
    }
    for j in st.scan.jobs.iter() {
        if let FileState::Bad(r) = &j.state {
            println!("  bad: {}: {r}", j.path.display());
        }
    }
    Ok(())
}
