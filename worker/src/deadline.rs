//! Walltime awareness: a worker with a deadline (`--deadline`, or Slurm's
//! `SLURM_JOB_END_TIME`) does not lease a job it cannot finish before it.
//!
//! Before each lease the worker checks `now + estimate > deadline`; if so it stops leasing and
//! exits 0. The estimate is `--job-time-estimate` when given, else 1.25 × the longest of this
//! worker's last 8 finished jobs (lease to commit, wall clock); before its first job finishes
//! a worker without an explicit estimate only stops at the deadline itself. A job already
//! running when the deadline nears is the signal handler's business (`srun --signal=TERM@T`).

use std::collections::VecDeque;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Safety factor on the measured job time.
pub const ESTIMATE_MARGIN: f64 = 1.25;
/// Finished jobs remembered for the estimate.
pub const ESTIMATE_WINDOW: usize = 8;
/// Environment variable Slurm sets to the job's end time (Unix seconds).
pub const SLURM_END_ENV: &str = "SLURM_JOB_END_TIME";

/// Current time, Unix seconds.
pub fn now_unix() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Parses an RFC 3339 time (`2026-12-12T18:00:00Z`, `...T18:00:00.5+01:00`, a space instead
/// of `T`) to Unix seconds.
///
/// # Errors
/// A message naming what is malformed.
pub fn parse_rfc3339(s: &str) -> Result<f64, String> {
    let bad = || format!("{s:?} is not an RFC 3339 time like 2026-12-12T18:00:00Z");
    let t = s.trim();
    if t.len() < 20 || !t.is_ascii() {
        return Err(bad());
    }
    let num = |a: usize, b: usize| t[a..b].parse::<i64>().map_err(|_| bad());
    let (y, mo, d) = (num(0, 4)?, num(5, 7)?, num(8, 10)?);
    let sep = t.as_bytes()[10];
    if &t[4..5] != "-" || &t[7..8] != "-" || !matches!(sep, b'T' | b't' | b' ') {
        return Err(bad());
    }
    let (h, mi, se) = (num(11, 13)?, num(14, 16)?, num(17, 19)?);
    if &t[13..14] != ":" || &t[16..17] != ":" {
        return Err(bad());
    }
    if !(1..=12).contains(&mo) || !(1..=31).contains(&d) || h > 23 || mi > 59 || se > 60 {
        return Err(bad());
    }
    let mut rest = &t[19..];
    let mut frac = 0.0;
    if let Some(r) = rest.strip_prefix('.') {
        let n = r.find(|c: char| !c.is_ascii_digit()).unwrap_or(r.len());
        if n == 0 {
            return Err(bad());
        }
        frac = format!("0.{}", &r[..n]).parse::<f64>().map_err(|_| bad())?;
        rest = &r[n..];
    }
    let offset_s = match rest {
        "Z" | "z" => 0,
        o if o.len() == 6 && (o.starts_with('+') || o.starts_with('-')) && &o[3..4] == ":" => {
            let oh: i64 = o[1..3].parse().map_err(|_| bad())?;
            let om: i64 = o[4..6].parse().map_err(|_| bad())?;
            let v = oh * 3600 + om * 60;
            if o.starts_with('-') { -v } else { v }
        }
        _ => return Err(bad()),
    };
    let secs = days_from_civil(y, mo, d) * 86_400 + h * 3600 + mi * 60 + se - offset_s;
    Ok(secs as f64 + frac)
}

/// Parses `--deadline`: seconds from `now_unix` (`3600`, `5400.5`) or an RFC 3339 time.
/// Returns Unix seconds.
///
/// # Errors
/// Neither a non-negative number nor an RFC 3339 time.
pub fn parse_deadline(s: &str, now_unix: f64) -> Result<f64, String> {
    if let Ok(v) = s.trim().parse::<f64>() {
        if v.is_finite() && v >= 0.0 {
            return Ok(now_unix + v);
        }
        return Err(format!("--deadline {s:?}: seconds must be non-negative"));
    }
    parse_rfc3339(s).map_err(|e| format!("--deadline: {e} (or a number of seconds from now)"))
}

/// The Slurm end time from `SLURM_JOB_END_TIME` (Unix seconds), if set and sensible.
pub fn slurm_end_time(value: Option<&str>) -> Option<f64> {
    value?
        .trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v > 0.0)
}

/// Recent job durations and the estimate derived from them.
#[derive(Clone, Debug, Default)]
pub struct JobTimer {
    fixed: Option<Duration>,
    recent: VecDeque<Duration>,
}

impl JobTimer {
    /// A timer with an optional fixed estimate (`--job-time-estimate`).
    pub fn new(fixed: Option<Duration>) -> Self {
        Self {
            fixed,
            recent: VecDeque::new(),
        }
    }

    /// Records a finished job's wall time.
    pub fn record(&mut self, d: Duration) {
        if self.recent.len() == ESTIMATE_WINDOW {
            self.recent.pop_front();
        }
        self.recent.push_back(d);
    }

    /// The time one more job is expected to take (`None`: nothing known yet).
    pub fn estimate(&self) -> Option<Duration> {
        self.fixed
            .or_else(|| self.recent.iter().max().map(|m| m.mul_f64(ESTIMATE_MARGIN)))
    }

    /// Whether a job leased at `now_unix` would end after `deadline_unix`.
    pub fn too_late(&self, now_unix: f64, deadline_unix: f64) -> bool {
        let est = self.estimate().map_or(0.0, |d| d.as_secs_f64());
        now_unix + est > deadline_unix
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_known_answers() {
        // `date -u -d 2026-12-12T13:32:36Z +%s` = 1797082356.
        assert_eq!(
            parse_rfc3339("2026-12-12T13:32:36Z").unwrap(),
            1_797_082_356.0
        );
        assert_eq!(parse_rfc3339("1970-01-01T00:00:00Z").unwrap(), 0.0);
        // Leap day 2000-02-29T12:34:56Z = 951827696; +01:00 is an hour earlier in UTC.
        assert_eq!(
            parse_rfc3339("2000-02-29T12:34:56Z").unwrap(),
            951_827_696.0
        );
        assert_eq!(
            parse_rfc3339("2000-02-29T13:34:56+01:00").unwrap(),
            951_827_696.0
        );
        assert_eq!(
            parse_rfc3339("2000-02-29 07:04:56.25-05:30").unwrap(),
            951_827_696.25
        );
        for bad in [
            "",
            "2026-12-12",
            "2026-13-01T00:00:00Z",
            "2026-12-12T25:00:00Z",
            "2026-12-12T10:00:00",
            "2026-12-12T10:00:00+0100",
            "2026/12/12T10:00:00Z",
        ] {
            assert!(parse_rfc3339(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn deadlines_and_slurm() {
        assert_eq!(parse_deadline("3600", 1000.0).unwrap(), 4600.0);
        assert_eq!(parse_deadline("1970-01-01T01:00:00Z", 5.0).unwrap(), 3600.0);
        assert!(parse_deadline("-5", 0.0).is_err());
        assert!(parse_deadline("soon", 0.0).is_err());
        assert_eq!(slurm_end_time(Some("1797082356")), Some(1_797_082_356.0));
        assert_eq!(slurm_end_time(Some("0")), None);
        assert_eq!(slurm_end_time(Some("x")), None);
        assert_eq!(slurm_end_time(None), None);
    }

    #[test]
    fn estimate_uses_the_longest_recent_job_with_margin() {
        let mut t = JobTimer::new(None);
        assert_eq!(t.estimate(), None);
        assert!(!t.too_late(100.0, 100.0));
        assert!(t.too_late(100.1, 100.0));
        t.record(Duration::from_secs(40));
        t.record(Duration::from_secs(80));
        t.record(Duration::from_secs(60));
        assert_eq!(t.estimate(), Some(Duration::from_secs(100)));
        assert!(!t.too_late(0.0, 100.0));
        assert!(t.too_late(0.5, 100.0));
        // The window forgets old jobs.
        for _ in 0..ESTIMATE_WINDOW {
            t.record(Duration::from_secs(8));
        }
        assert_eq!(t.estimate(), Some(Duration::from_secs(10)));
        let fixed = JobTimer::new(Some(Duration::from_secs(30)));
        assert!(fixed.too_late(71.0, 100.0));
        assert!(!fixed.too_late(70.0, 100.0));
    }
}
