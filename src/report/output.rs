//! Output files that are written together or not at all: each is written to a hidden
//! temporary name beside its final one ([`temp_path`]), and only when every one
//! is written and no final name is taken by a directory are they all synced to the disk and
//! renamed into place (a rename that fails after others undoes them). The syncs wait for
//! the commit, so that writing a file does not stall the work between the files.
//! Dropped before [`Outputs::commit`] (a write failed, or the command failed after
//! writing), it removes its temporary files and the directories it created.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::plan_json::temp_path;

/// A set of output files being written (see the module docs).
#[derive(Debug, Default)]
pub struct Outputs {
    /// (temporary, final) paths of the files written so far.
    staged: Vec<(PathBuf, PathBuf)>,
    /// Directories this set created, outermost first.
    created: Vec<PathBuf>,
    committed: bool,
}

impl Outputs {
    /// An empty set.
    pub fn new() -> Outputs {
        Outputs::default()
    }

    /// Makes sure `dir` (and its parents) exist; the ones made here are removed again
    /// unless the set is committed. `Err`: the message names the directory.
    pub fn dir(&mut self, dir: &Path) -> Result<(), String> {
        let mut missing = Vec::new();
        let mut d = dir;
        while !d.as_os_str().is_empty() && !d.exists() {
            missing.push(d.to_path_buf());
            match d.parent() {
                Some(p) => d = p,
                None => break,
            }
        }
        if d.exists() && !d.is_dir() {
            return Err(format!("{} exists and is not a directory", d.display()));
        }
        for m in missing.into_iter().rev() {
            std::fs::create_dir(&m).map_err(|e| format!("cannot create {}: {e}", m.display()))?;
            self.created.push(m);
        }
        Ok(())
    }

    /// Writes the file `path` (under its temporary name) with `write`; `path`'s directory
    /// must exist ([`Outputs::dir`]). `Err`: the message names the file.
    pub fn file(
        &mut self,
        path: &Path,
        write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    ) -> Result<(), String> {
        let tmp = temp_path(path);
        let fail = |e: std::io::Error| format!("cannot write {}: {e}", path.display());
        self.staged.push((tmp.clone(), path.to_path_buf()));
        let mut out = BufWriter::new(File::create(&tmp).map_err(fail)?);
        write(&mut out).map_err(fail)?;
        out.flush().map_err(fail)
    }

    /// Writes the file `path` with `bytes`.
    pub fn bytes(&mut self, path: &Path, bytes: &[u8]) -> Result<(), String> {
        self.file(path, |w| w.write_all(bytes))
    }

    /// Writes the file `path` by `make`, which writes the file at the path it is given
    /// (an image encoder, say).
    pub fn made(
        &mut self,
        path: &Path,
        make: impl FnOnce(&Path) -> Result<(), String>,
    ) -> Result<(), String> {
        let tmp = temp_path(path);
        self.staged.push((tmp.clone(), path.to_path_buf()));
        make(&tmp).map_err(|e| format!("cannot write {}: {e}", path.display()))
    }

    /// Renames every file into place. Refuses, leaving nothing, when a final name is a
    /// directory. A file already there is kept aside until every rename is done: when one
    /// fails after others, those are undone and the earlier files put back.
    pub fn commit(mut self) -> Result<(), String> {
        for (_, path) in &self.staged {
            if path.is_dir() {
                return Err(format!(
                    "cannot write {}: it is a directory",
                    path.display()
                ));
            }
        }
        // Every file reaches the disk before any takes its name.
        for (tmp, path) in &self.staged {
            File::open(tmp)
                .and_then(|f| f.sync_all())
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        }
        // (final path, where its earlier file was kept) of the files renamed so far.
        let mut done: Vec<(PathBuf, Option<PathBuf>)> = Vec::new();
        let mut failure = None;
        for (tmp, path) in &self.staged {
            let kept = path.with_file_name(format!(
                ".{}.{}.old",
                path.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                std::process::id()
            ));
            let earlier = path.is_file() && std::fs::rename(path, &kept).is_ok();
            match std::fs::rename(tmp, path) {
                Ok(()) => done.push((path.clone(), earlier.then_some(kept))),
                Err(e) => {
                    if earlier {
                        let _ = std::fs::rename(&kept, path);
                    }
                    failure = Some(format!("cannot write {}: {e}", path.display()));
                    break;
                }
            }
        }
        if let Some(why) = failure {
            for (path, kept) in done.iter().rev() {
                let _ = std::fs::remove_file(path);
                if let Some(kept) = kept {
                    let _ = std::fs::rename(kept, path);
                }
            }
            return Err(why);
        }
        for (_, kept) in &done {
            if let Some(kept) = kept {
                let _ = std::fs::remove_file(kept);
            }
        }
        self.committed = true;
        Ok(())
    }
}

impl Drop for Outputs {
    fn drop(&mut self) {
        if self.committed {
            return;
        }
        for (tmp, _) in &self.staged {
            let _ = std::fs::remove_file(tmp);
        }
        for dir in self.created.iter().rev() {
            let _ = std::fs::remove_dir(dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_with_a_directory_in_the_way_writes_nothing() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("out");
        std::fs::create_dir_all(out.join("b.txt")).unwrap();
        let mut o = Outputs::new();
        o.dir(&out.join("sub")).unwrap();
        o.bytes(&out.join("a.txt"), b"a").unwrap();
        o.bytes(&out.join("sub").join("c.txt"), b"c").unwrap();
        o.bytes(&out.join("b.txt"), b"b").unwrap();
        let err = o.commit().unwrap_err();
        assert!(err.contains("b.txt") && err.contains("directory"), "{err}");
        let mut left: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, ["b.txt"], "only the directory that was there");
    }

    #[test]
    fn a_rename_that_fails_after_others_puts_the_earlier_files_back() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("out");
        std::fs::create_dir_all(out.join("sub")).unwrap();
        std::fs::write(out.join("a.txt"), "earlier").unwrap();
        let mut o = Outputs::new();
        o.bytes(&out.join("a.txt"), b"new").unwrap();
        o.bytes(&out.join("sub").join("b.txt"), b"new").unwrap();
        // The second file's temporary goes away before the commit: its rename fails after
        // the first one's was done.
        std::fs::remove_dir_all(out.join("sub")).unwrap();
        let err = o.commit().unwrap_err();
        assert!(err.contains("b.txt"), "{err}");
        assert_eq!(
            std::fs::read_to_string(out.join("a.txt")).unwrap(),
            "earlier"
        );
        let left: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(left, ["a.txt"], "no temporary or kept file is left");
    }

    #[test]
    fn a_committed_set_writes_every_file_and_leaves_no_temporary() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("out");
        let mut o = Outputs::new();
        o.dir(&out.join("sub")).unwrap();
        o.bytes(&out.join("a.txt"), b"a").unwrap();
        o.made(&out.join("sub").join("c.txt"), |p| {
            std::fs::write(p, "c").map_err(|e| e.to_string())
        })
        .unwrap();
        o.commit().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a.txt")).unwrap(), "a");
        assert_eq!(std::fs::read_to_string(out.join("sub/c.txt")).unwrap(), "c");
        let names = |d: &Path| -> Vec<String> {
            std::fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect()
        };
        assert_eq!(names(&out).len(), 2, "{:?}", names(&out));
        assert_eq!(names(&out.join("sub")), ["c.txt"]);
    }
}
