//! Writing output files safely, and progress bars.

use std::fs;
use std::io;
use std::path::Path;

/// Writes `bytes` to `path` atomically, creating parent folders: the registry's atomic write
/// ([`crate::server::registry::files::write_atomic`]: temporary file, fsync, rename, fsync of
/// the folder). A reader sees the old file or the new one, never a part.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir)?;
    }
    crate::server::registry::files::write_atomic(path, bytes)
}

/// A progress bar on standard error, drawn only when it is a terminal (indicatif hides it
/// otherwise), for work measured in `len` units.
pub fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:30}] {percent:>3}% {elapsed_precise} (eta {eta})",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    .progress_chars("=> ");
    bar.set_style(style);
    bar.set_message(what.to_string());
    bar
}

/// A progress callback for [`crate::model::Model::fit`] (fraction 0 to 1) drawing on `bar`
/// (1000 units).
pub fn fit_progress(bar: &indicatif::ProgressBar) -> impl Fn(f64) + Sync + '_ {
    move |p: f64| bar.set_position((p.clamp(0.0, 1.0) * 1000.0) as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_atomic_write_creates_parent_folders_and_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a/b/set.json");
        write_atomic(&path, b"{}").unwrap();
        write_atomic(&path, b"{\"x\": 1}").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"{\"x\": 1}");
        let names: Vec<_> = fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("set.json")]);
    }
}
