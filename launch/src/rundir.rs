//! Each launch writes into a directory of its own, so a launch never writes over the files
//! of an earlier run (its log, its results, the state its nodes resume from). Manifests
//! name it `${run_dir}` in arguments and environment values; nodes also get it as
//! `VNT_RUN_DIR`.

use std::path::{Path, PathBuf};

/// The placeholder manifests use.
pub const PLACEHOLDER: &str = "${run_dir}";

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunDir {
    /// A new directory under this root, named by the UTC start time (`stack.run_dir`);
    /// `ROOT/latest` points at the newest.
    Under(PathBuf),
    /// Exactly this directory, which must not exist yet or be empty (`vnt launch --run-dir`).
    Exactly(PathBuf),
}

#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    #[error("run directory {path} already holds files of an earlier run; a launch never writes over them: pass another --run-dir")]
    NotEmpty { path: String },
    #[error("run directory {path}: {source}")]
    Io { path: String, source: std::io::Error },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunDirError + '_ {
    move |source| RunDirError::Io { path: path.display().to_string(), source }
}

impl RunDir {
    /// Makes the directory this launch writes into.
    pub fn create(&self) -> Result<PathBuf, RunDirError> {
        match self {
            RunDir::Exactly(d) => {
                std::fs::create_dir_all(d).map_err(io(d))?;
                if std::fs::read_dir(d).map_err(io(d))?.next().is_some() {
                    return Err(RunDirError::NotEmpty { path: d.display().to_string() });
                }
                Ok(d.clone())
            }
            RunDir::Under(root) => fresh_under(root),
        }
    }
}

/// `ROOT/YYYYMMDDTHHMMSSZ` (with `-2`, `-3`... when a launch in the same second took it),
/// created atomically, and `ROOT/latest` pointed at it.
pub fn fresh_under(root: &Path) -> Result<PathBuf, RunDirError> {
    std::fs::create_dir_all(root).map_err(io(root))?;
    let stamp = utc_stamp(std::time::SystemTime::now());
    let mut dir = root.join(&stamp);
    for n in 2.. {
        match std::fs::create_dir(&dir) {
            Ok(()) => break,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 1000 => dir = root.join(format!("{stamp}-{n}")),
            Err(e) => return Err(io(&dir)(e)),
        }
    }
    // Replaced by a rename, so `latest` is never missing for a reader.
    let (latest, tmp) = (root.join("latest"), root.join(format!(".latest.{}", std::process::id())));
    let _ = std::fs::remove_file(&tmp);
    let leaf = dir.file_name().map(PathBuf::from).unwrap_or_default();
    std::os::unix::fs::symlink(&leaf, &tmp).and_then(|()| std::fs::rename(&tmp, &latest)).map_err(io(&latest))?;
    Ok(dir)
}

/// `20261222T003015Z` for a time after 1970.
pub fn utc_stamp(t: std::time::SystemTime) -> String {
    let secs = t.duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since the epoch (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// `s` with the placeholder replaced by `dir`.
pub fn expand(s: &str, dir: &Path) -> String {
    s.replace(PLACEHOLDER, &dir.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_are_utc_calendar_times() {
        let at = |s: u64| utc_stamp(std::time::UNIX_EPOCH + std::time::Duration::from_secs(s));
        assert_eq!(at(0), "19700101T000000Z");
        assert_eq!(at(951_782_400), "20000229T000000Z");
        assert_eq!(at(1_798_503_015), "20261229T001015Z");
    }

    #[test]
    fn a_launch_gets_a_fresh_directory_and_never_reuses_a_full_one() {
        let root = std::env::temp_dir().join(format!("vnt-rundir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let a = fresh_under(&root).expect("first");
        let b = fresh_under(&root).expect("second, same second");
        assert_ne!(a, b);
        assert_eq!(std::fs::canonicalize(root.join("latest")).expect("latest"), std::fs::canonicalize(&b).expect("b"));
        std::fs::write(a.join("demo.mcap"), b"x").expect("write");
        let e = RunDir::Exactly(a.clone()).create().expect_err("a directory with files");
        assert!(e.to_string().contains(&a.display().to_string()), "{e}");
        assert_eq!(std::fs::read(a.join("demo.mcap")).expect("kept"), b"x");
        assert_eq!(RunDir::Exactly(root.join("new")).create().expect("absent is fine"), root.join("new"));
        let _ = std::fs::remove_dir_all(&root);
    }
}
