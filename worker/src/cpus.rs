//! How many CPUs this process may use: the default of `--threads`.
//!
//! Two limits apply on a batch node: the CPU affinity mask (Slurm's task binding, `taskset`,
//! Kubernetes' static CPU manager) and the CFS bandwidth quota of the process's cgroup
//! (Kubernetes `resources.limits.cpu`, Slurm's cgroup plugin with `ConstrainCores` sets a
//! cpuset, i.e. affinity, instead). `std::thread::available_parallelism` already applies both
//! on Linux (it reads `sched_getaffinity` and the cgroup v1/v2 quota, per its documentation),
//! but it silently falls back to the affinity count when the cgroup files cannot be found.
//! [`available_cpus`] therefore also reads the quota itself ([`cgroup_quota_cpus`]: cgroup v2
//! `cpu.max`, v1 `cpu.cfs_quota_us` / `cpu.cfs_period_us`, walking from the process's cgroup
//! up to the root, the smallest limit winning) and takes the minimum. A fractional quota is
//! rounded down, with at least one thread (as `available_parallelism` does).

use std::path::Path;

/// CPUs implied by a cgroup v2 `cpu.max` line (`"200000 100000"` → 2.0; `"max 100000"` →
/// unlimited, `None`).
pub fn parse_cpu_max(text: &str) -> Option<f64> {
    let mut it = text.split_whitespace();
    let quota = it.next()?;
    let period: f64 = it.next().map_or(Some(100_000.0), |p| p.parse().ok())?;
    if quota == "max" || period <= 0.0 {
        return None;
    }
    let q: f64 = quota.parse().ok()?;
    (q > 0.0).then_some(q / period)
}

/// CPUs implied by cgroup v1 `cpu.cfs_quota_us` and `cpu.cfs_period_us` (`-1`: unlimited).
pub fn parse_cfs(quota: &str, period: &str) -> Option<f64> {
    let q: i64 = quota.trim().parse().ok()?;
    let p: i64 = period.trim().parse().ok()?;
    (q > 0 && p > 0).then(|| q as f64 / p as f64)
}

/// The smallest CPU quota over the process's cgroup and its ancestors, in CPUs (`None`: no
/// quota found).
///
/// `proc_self_cgroup` is the text of `/proc/self/cgroup`; `cgroup_root` is where the cgroup
/// file systems are mounted (`/sys/fs/cgroup`). For cgroup v2 (`0::/path`) the files are
/// `<root>/<path>/cpu.max`; for v1 (`N:cpu,cpuacct:/path`) `<root>/<controllers>/<path>/
/// cpu.cfs_quota_us`, also trying `<root>/cpu` and `<root>/cpu,cpuacct`. Inside a container
/// the process's cgroup path may not exist under the (namespaced) mount: then the mount root
/// itself is read.
pub fn cgroup_quota_cpus(proc_self_cgroup: &str, cgroup_root: &Path) -> Option<f64> {
    let mut best: Option<f64> = None;
    let mut take = |v: Option<f64>| {
        if let Some(v) = v {
            best = Some(best.map_or(v, |b: f64| b.min(v)));
        }
    };
    for line in proc_self_cgroup.lines() {
        let mut parts = line.splitn(3, ':');
        let (Some(_id), Some(ctrls), Some(path)) = (parts.next(), parts.next(), parts.next())
        else {
            continue;
        };
        let rel = path.trim().trim_start_matches('/');
        if ctrls.is_empty() {
            // cgroup v2 unified hierarchy.
            for dir in ancestors(cgroup_root, rel) {
                take(
                    std::fs::read_to_string(dir.join("cpu.max"))
                        .ok()
                        .and_then(|t| parse_cpu_max(&t)),
                );
            }
        } else if ctrls.split(',').any(|c| c == "cpu") {
            for mount in [ctrls, "cpu", "cpu,cpuacct", "cpuacct,cpu"] {
                let base = cgroup_root.join(mount);
                if !base.is_dir() {
                    continue;
                }
                for dir in ancestors(&base, rel) {
                    let q = std::fs::read_to_string(dir.join("cpu.cfs_quota_us"));
                    let p = std::fs::read_to_string(dir.join("cpu.cfs_period_us"));
                    if let (Ok(q), Ok(p)) = (q, p) {
                        take(parse_cfs(&q, &p));
                    }
                }
                break;
            }
        }
    }
    best
}

/// `base/rel`, its parents up to `base`, and `base` itself; when `base/rel` does not exist
/// (namespaced mount) just `base`.
fn ancestors(base: &Path, rel: &str) -> Vec<std::path::PathBuf> {
    let full = base.join(rel);
    if rel.is_empty() || !full.is_dir() {
        return vec![base.to_path_buf()];
    }
    full.ancestors()
        .take_while(|p| p.starts_with(base))
        .map(Path::to_path_buf)
        .collect()
}

/// Threads for a quota of `cpus` (rounded down, at least 1) capped by `affinity`.
pub fn threads_for(affinity: usize, quota: Option<f64>) -> usize {
    let q = quota.map_or(usize::MAX, |c| (c.floor() as usize).max(1));
    affinity.min(q).max(1)
}

/// The CPUs this process may use: `available_parallelism` (affinity and, where readable,
/// cgroup quota) capped by the quota read from `/proc/self/cgroup` and `/sys/fs/cgroup`.
pub fn available_cpus() -> usize {
    let std_count = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let quota = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|t| cgroup_quota_cpus(&t, Path::new("/sys/fs/cgroup")));
    threads_for(std_count, quota)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    /// A fresh scratch directory (removed on drop); the worker has no tempfile dependency.
    struct Scratch(std::path::PathBuf);
    impl Scratch {
        fn path(&self) -> &Path {
            &self.0
        }
    }
    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }
    fn scratch() -> Scratch {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let d = std::env::temp_dir().join(format!(
            "sf-cpus-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }

    #[test]
    fn cpu_max_and_cfs_parse() {
        assert_eq!(parse_cpu_max("200000 100000\n"), Some(2.0));
        assert_eq!(parse_cpu_max("150000 100000"), Some(1.5));
        assert_eq!(parse_cpu_max("max 100000"), None);
        assert_eq!(parse_cpu_max("50000"), Some(0.5));
        assert_eq!(parse_cpu_max(""), None);
        assert_eq!(parse_cpu_max("x 100000"), None);
        assert_eq!(parse_cfs("-1", "100000"), None);
        assert_eq!(parse_cfs("400000\n", "100000\n"), Some(4.0));
        assert_eq!(parse_cfs("junk", "100000"), None);
    }

    #[test]
    fn v2_hierarchy_smallest_limit_wins() {
        let root = scratch();
        let leaf = root.path().join("kubepods/pod1/ctr");
        fs::create_dir_all(&leaf).unwrap();
        fs::write(root.path().join("cpu.max"), "max 100000\n").unwrap();
        fs::write(root.path().join("kubepods/cpu.max"), "800000 100000\n").unwrap();
        fs::write(root.path().join("kubepods/pod1/cpu.max"), "300000 100000\n").unwrap();
        fs::write(leaf.join("cpu.max"), "max 100000\n").unwrap();
        let q = cgroup_quota_cpus("0::/kubepods/pod1/ctr\n", root.path());
        assert_eq!(q, Some(3.0));
        assert_eq!(threads_for(64, q), 3);
        // Namespaced container: the path is not visible, the mount root holds the limit.
        let ns = scratch();
        fs::write(ns.path().join("cpu.max"), "250000 100000\n").unwrap();
        let q = cgroup_quota_cpus("0::/kubepods/pod9/ctr\n", ns.path());
        assert_eq!(q, Some(2.5));
        assert_eq!(threads_for(64, q), 2);
        // No limit anywhere.
        let free = scratch();
        assert_eq!(cgroup_quota_cpus("0::/\n", free.path()), None);
    }

    #[test]
    fn v1_quota_is_read_from_the_cpu_controller() {
        let root = scratch();
        let dir = root.path().join("cpu,cpuacct/slurm/uid_1/job_7");
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join("cpu.cfs_quota_us"), "-1\n").unwrap();
        fs::write(dir.join("cpu.cfs_period_us"), "100000\n").unwrap();
        let mid = root.path().join("cpu,cpuacct/slurm");
        fs::write(mid.join("cpu.cfs_quota_us"), "600000\n").unwrap();
        fs::write(mid.join("cpu.cfs_period_us"), "100000\n").unwrap();
        let text = "12:memory:/slurm/uid_1/job_7\n4:cpu,cpuacct:/slurm/uid_1/job_7\n";
        assert_eq!(cgroup_quota_cpus(text, root.path()), Some(6.0));
        // A quota below one CPU still gives one thread; affinity caps the rest.
        assert_eq!(threads_for(4, Some(0.3)), 1);
        assert_eq!(threads_for(4, Some(16.0)), 4);
        assert_eq!(threads_for(4, None), 4);
    }

    #[test]
    fn this_process_gets_at_least_one_and_at_most_the_affinity_count() {
        let n = available_cpus();
        let std_n = std::thread::available_parallelism().unwrap().get();
        assert!(n >= 1 && n <= std_n, "{n} vs {std_n}");
    }
}
