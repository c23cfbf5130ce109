//! Upper bounds of a campaign (issue 17, defect 9): values that would otherwise be accepted
//! and then overflow a deadline, allocate gigabytes per upload, or make one job run for days.
//! Errors name the field and the bound, like the other validation errors.

use super::CampaignError;
use super::{ResolvedCampaign, invalid};

/// Largest lease time-to-live, heartbeat interval and restart grace, seconds (7 days): far
/// beyond any real job, far below where `now + ttl` in milliseconds overflows.
pub const MAX_DURATION_S: f64 = 7.0 * 86_400.0;
/// Most objects per region (the paper's density is about 1,900; a job holds one region).
pub const MAX_OBJECTS_PER_REGION: u32 = 1_000_000;
/// Most rows per job (objects × variants): the coordinator keeps one bit of bookkeeping per
/// row of an upload in flight, and a job's rows are one upload.
pub const MAX_ROWS_PER_JOB: u64 = 4_000_000;
/// Largest stamp side, pixels (`sim.stamp_max`, `sim.stamp_override`): a 2048² stamp already
/// takes about 32 MiB per image plane in the metacal step.
pub const MAX_STAMP: usize = 2048;
/// Most charged attempts or lost leases of a job.
pub const MAX_ATTEMPTS: u32 = 1000;

/// Checks the upper bounds of a resolved campaign.
pub fn check(rc: &ResolvedCampaign) -> Result<(), CampaignError> {
    let c = &rc.campaign;
    let l = &c.lease;
    for (field, v) in [
        ("lease.ttl_s", l.ttl_s),
        ("lease.heartbeat_s", l.heartbeat_s),
        ("lease.restart_grace_s", l.restart_grace_s),
        ("lease.stall_s", l.stall_s),
        ("lease.max_job_s", l.max_job_s),
    ] {
        if v.is_nan() || v > MAX_DURATION_S {
            return Err(invalid(
                field,
                format!("{v} s is more than the limit of {MAX_DURATION_S} s (7 days)"),
            ));
        }
    }
    if l.max_attempts > MAX_ATTEMPTS {
        return Err(invalid(
            "lease.max_attempts",
            format!("{} is more than {MAX_ATTEMPTS}", l.max_attempts),
        ));
    }
    if l.max_worker_lost > MAX_ATTEMPTS {
        return Err(invalid(
            "lease.max_worker_lost",
            format!("{} is more than {MAX_ATTEMPTS}", l.max_worker_lost),
        ));
    }
    if c.objects_per_region > MAX_OBJECTS_PER_REGION {
        return Err(invalid(
            "objects_per_region",
            format!(
                "{} is more than {MAX_OBJECTS_PER_REGION} objects per region (one job is one region: use more regions)",
                c.objects_per_region
            ),
        ));
    }
    if rc.rows_per_job() > MAX_ROWS_PER_JOB {
        return Err(invalid(
            "variants",
            format!(
                "{} objects × {} variants = {} rows per job, more than {MAX_ROWS_PER_JOB}",
                c.objects_per_region,
                rc.variants.len(),
                rc.rows_per_job()
            ),
        ));
    }
    for (i, v) in rc.variants.iter().enumerate() {
        let field = |f: &str| {
            if c.variants.is_empty() {
                format!("sim.{f}")
            } else {
                format!("variants[{i}].sim.{f}")
            }
        };
        if v.sim.stamp_max > MAX_STAMP {
            return Err(invalid(
                field("stamp_max"),
                format!("{} pixels is more than {MAX_STAMP}", v.sim.stamp_max),
            ));
        }
        if let Some(n) = v.sim.stamp_override
            && n > MAX_STAMP
        {
            return Err(invalid(
                field("stamp_override"),
                format!("{n} pixels is more than {MAX_STAMP}"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::campaign::Campaign;

    fn field_of(toml: &str) -> String {
        match Campaign::from_toml(toml).unwrap().resolve() {
            Err(super::CampaignError::Invalid { field, reason }) => {
                assert!(!reason.is_empty());
                field
            }
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => panic!("accepted:\n{toml}"),
        }
    }

    const BASE: &str = "name = \"x\"\npreset = \"basic-0.02\"\n[regions]\npixels = [1]\n";

    #[test]
    fn upper_bounds_are_enforced_with_the_field_named() {
        assert!(Campaign::from_toml(BASE).unwrap().resolve().is_ok());
        let with = |extra: &str| format!("{BASE}{extra}");
        assert_eq!(
            field_of(&with("[lease]\nttl_s = 1e300\nheartbeat_s = 1\n")),
            "lease.ttl_s"
        );
        assert_eq!(
            field_of(&with("[lease]\nrestart_grace_s = 1e12\n")),
            "lease.restart_grace_s"
        );
        assert_eq!(
            field_of(&with("[lease]\nmax_attempts = 4000000000\n")),
            "lease.max_attempts"
        );
        assert_eq!(
            field_of(&format!("objects_per_region = 4000000000\n{BASE}")),
            "objects_per_region"
        );
        assert_eq!(
            field_of(&format!("density_per_arcmin2 = 1e5\n{BASE}")),
            "objects_per_region"
        );
        assert_eq!(
            field_of(
                "name = \"x\"\npreset = \"basic-0.02\"\nobjects_per_region = 4096\n[regions]\npixels = [1]\n[sim]\nstamp_override = 4096\n"
            ),
            "sim.stamp_override"
        );
        // At the bound is fine.
        assert!(
            Campaign::from_toml(&with("[lease]\nttl_s = 604800\nheartbeat_s = 60\n"))
                .unwrap()
                .resolve()
                .is_ok()
        );
    }
}
