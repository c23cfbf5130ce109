//! Row files: one immutable binary file per committed job, in `<out>/rows/`.
//!
//! The format lives in [`shearfarm_proto::rowfile`] so that a worker running a job on its own
//! (`shearfarm-worker run-job`, batch mode) writes exactly the file the coordinator writes from
//! an upload; this module re-exports it so `crate::rowfile::…` paths keep working.

pub use shearfarm_proto::rowfile::*;

/// The commit log of `rows/` (issue 17, defect 8): the names of the row files the result
/// index holds, so that `export` and `report` read only committed files, never an orphan (a
/// file renamed into place by a coordinator that died before its index transaction) or a file
/// of a job that ended Failed or Cancelled. The coordinator rewrites it from the result index
/// at every start (after reconciling the row files) and appends `+ name` after each commit and
/// `- name` after each result it removes. It is not synced per line: after a crash it may lag
/// the index by the last commits (readers then see fewer files, never a wrong one) until the
/// next start rewrites it.
pub const COMMIT_LOG: &str = "committed.log";

fn log_io(path: &std::path::Path) -> impl Fn(std::io::Error) -> RowFileError + '_ {
    move |source| RowFileError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Rewrites the commit log with exactly `files` (atomically: temporary file + rename).
///
/// # Errors
/// Writing or renaming the log (the error names it).
pub fn write_commit_log(rows_dir: &std::path::Path, files: &[String]) -> Result<(), RowFileError> {
    let path = rows_dir.join(COMMIT_LOG);
    let tmp = rows_dir.join(format!("{COMMIT_LOG}.tmp"));
    let mut text = String::with_capacity(files.len() * 32);
    for f in files {
        text.push_str("+ ");
        text.push_str(f);
        text.push('\n');
    }
    std::fs::create_dir_all(rows_dir).map_err(log_io(rows_dir))?;
    std::fs::write(&tmp, text).map_err(log_io(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(log_io(&path))
}

/// Appends one entry to the commit log: `committed` true for a commit, false for a removal.
///
/// # Errors
/// Opening or writing the log.
pub fn append_commit_log(
    rows_dir: &std::path::Path,
    file: &str,
    committed: bool,
) -> Result<(), RowFileError> {
    append_commit_log_many(rows_dir, &[file], committed)
}

/// [`append_commit_log`] for several files in one write (a group commit).
///
/// # Errors
/// Opening or writing the log.
pub fn append_commit_log_many(
    rows_dir: &std::path::Path,
    files: &[&str],
    committed: bool,
) -> Result<(), RowFileError> {
    use std::io::Write;
    let path = rows_dir.join(COMMIT_LOG);
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(log_io(&path))?;
    let mark = if committed { '+' } else { '-' };
    let text: String = files.iter().map(|n| format!("{mark} {n}\n")).collect();
    f.write_all(text.as_bytes()).map_err(log_io(&path))
}

/// The row files the commit log lists as committed, sorted; `None` when `rows/` has no log
/// (an output directory written before the log existed, or by batch mode), where callers
/// fall back to [`list`]. Lines that are not `+ name` / `- name` with a `job-*.rows` name are
/// skipped (a torn last line after a crash).
///
/// # Errors
/// Reading the log.
pub fn committed_files(
    rows_dir: &std::path::Path,
) -> Result<Option<Vec<std::path::PathBuf>>, RowFileError> {
    let path = rows_dir.join(COMMIT_LOG);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(log_io(&path)(e)),
    };
    let mut set = std::collections::BTreeSet::new();
    for line in text.lines() {
        let Some((op, name)) = line.split_once(' ') else {
            continue;
        };
        if !(name.starts_with("job-") && name.ends_with(".rows")) || name.contains('/') {
            continue;
        }
        match op {
            "+" => {
                set.insert(name.to_string());
            }
            "-" => {
                set.remove(name);
            }
            _ => {}
        }
    }
    Ok(Some(set.into_iter().map(|n| rows_dir.join(n)).collect()))
}

/// The row files a reader of a finished or running campaign should read: the committed ones
/// ([`committed_files`]) or, without a commit log, every `job-*.rows` file ([`list`]).
///
/// # Errors
/// Reading the log or the directory.
pub fn readable_files(rows_dir: &std::path::Path) -> Result<Vec<std::path::PathBuf>, RowFileError> {
    match committed_files(rows_dir)? {
        Some(files) => Ok(files),
        None => list(rows_dir),
    }
}

#[cfg(test)]
mod commit_log_tests {
    use super::*;

    /// The log replays commits and removals; torn or foreign lines are ignored; without a log
    /// every row file is listed.
    #[test]
    fn commit_log_lists_exactly_the_committed_files() {
        let d = tempfile::tempdir().unwrap();
        let rows = d.path().join("rows");
        std::fs::create_dir_all(&rows).unwrap();
        for n in ["job-1-0.rows", "job-1-1.rows", "job-2-0.rows"] {
            std::fs::write(rows.join(n), b"x").unwrap();
        }
        // No log: every file.
        assert_eq!(readable_files(&rows).unwrap().len(), 3);
        write_commit_log(&rows, &["job-1-0.rows".into(), "job-1-1.rows".into()]).unwrap();
        append_commit_log(&rows, "job-2-0.rows", true).unwrap();
        append_commit_log(&rows, "job-1-1.rows", false).unwrap();
        // A torn line and a path outside rows/ are ignored.
        std::fs::OpenOptions::new()
            .append(true)
            .open(rows.join(COMMIT_LOG))
            .and_then(|mut f| std::io::Write::write_all(&mut f, b"+ ../job-9-0.rows\n+ job-3"))
            .unwrap();
        let names: Vec<String> = readable_files(&rows)
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["job-1-0.rows", "job-2-0.rows"]);
    }
}
