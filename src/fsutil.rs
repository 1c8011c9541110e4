//! Small file-system helpers shared by every writer.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The temporary sibling a file is written to before it is renamed.
pub fn temp_sibling(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    path.with_file_name(format!(".{name}.partial-{}", std::process::id()))
}

/// Writes `bytes` to `path` so that `path` either keeps its old content or
/// holds all of `bytes`: the data goes to a temporary sibling first, is
/// flushed, then renamed into place. On error the temporary file is removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temp_sibling(path);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Name of the manifest a folder written by voxkin holds: the list of its
/// files, written last, so a reader can tell a complete set.
pub const MANIFEST: &str = "voxkin-manifest.json";

/// An absolute, normalised form of `path` (its parent canonicalised when it
/// exists), to tell whether two output paths name the same file.
fn identity(path: &Path) -> PathBuf {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let parent = parent.canonicalize().unwrap_or(parent);
    match path.file_name() {
        Some(n) => parent.join(n),
        None => parent,
    }
}

/// The files of one run (e.g. a BVH, its sidecar, a report), written under
/// temporary names beside their targets and renamed only by [`commit`].
///
/// The *primary* file (the first target) is removed first and renamed last,
/// so whenever it exists every other file of the same run is complete; a
/// failure or a kill before the commit leaves the old outputs untouched and
/// the temporary files are removed when the set is dropped.
///
/// [`commit`]: OutputFiles::commit
pub struct OutputFiles {
    targets: Vec<PathBuf>,
    staged: Vec<Option<PathBuf>>,
}

impl OutputFiles {
    /// Checks the targets before any work is done: no two may name the same
    /// file, and each one's folder must exist. `labels` name them in errors
    /// (e.g. `--out`, `--report`).
    pub fn new(targets: &[(&str, &Path)]) -> Result<Self, String> {
        for (i, (la, a)) in targets.iter().enumerate() {
            if a.as_os_str().is_empty() || a.file_name().is_none() {
                return Err(format!("{la}: '{}' is not a file name", a.display()));
            }
            if a.is_dir() {
                return Err(format!("{la}: {} is a directory", a.display()));
            }
            let dir = a
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            if !dir.is_dir() {
                return Err(format!("{la}: folder {} does not exist", dir.display()));
            }
            for (lb, b) in &targets[..i] {
                if identity(a) == identity(b) {
                    return Err(format!(
                        "{lb} and {la} name the same file {}; give each output its own path",
                        a.display()
                    ));
                }
            }
        }
        Ok(Self {
            targets: targets.iter().map(|(_, p)| p.to_path_buf()).collect(),
            staged: vec![None; targets.len()],
        })
    }

    /// Writes the content of target `index` to its temporary name.
    pub fn write(&mut self, index: usize, bytes: &[u8]) -> std::io::Result<()> {
        let target = &self.targets[index];
        let tmp = temp_sibling(target);
        let result = (|| {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(bytes)?;
            f.sync_all()
        })();
        match result {
            Ok(()) => {
                self.staged[index] = Some(tmp);
                Ok(())
            }
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                Err(std::io::Error::new(
                    e.kind(),
                    format!("{}: {e}", target.display()),
                ))
            }
        }
    }

    /// Renames every written file into place: the old primary is removed
    /// first, the primary is renamed last.
    pub fn commit(mut self) -> std::io::Result<()> {
        let primary = &self.targets[0];
        if self.staged[0].is_some() && primary.exists() {
            std::fs::remove_file(primary).map_err(|e| {
                std::io::Error::new(e.kind(), format!("{}: {e}", primary.display()))
            })?;
        }
        let order: Vec<usize> = (1..self.targets.len()).chain([0]).collect();
        for i in order {
            if let Some(tmp) = self.staged[i].take() {
                std::fs::rename(&tmp, &self.targets[i]).map_err(|e| {
                    let _ = std::fs::remove_file(&tmp);
                    std::io::Error::new(e.kind(), format!("{}: {e}", self.targets[i].display()))
                })?;
            }
        }
        Ok(())
    }
}

impl Drop for OutputFiles {
    fn drop(&mut self) {
        for tmp in self.staged.iter().flatten() {
            let _ = std::fs::remove_file(tmp);
        }
    }
}

/// A folder of outputs (frames, masks) built under a temporary sibling name
/// and swapped into place by [`commit`] when the whole run succeeded, with
/// a [`MANIFEST`] written last. An existing target is used only when it is
/// empty, or (with `force`, the tools' `--force`) holds a voxkin manifest
/// (voxkin wrote it): a reused folder never mixes old and new frames, an
/// earlier run is not replaced by accident, and a folder of the user's own
/// files is never deleted.
///
/// [`commit`]: OutputDir::commit
pub struct OutputDir {
    target: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

impl OutputDir {
    /// Checks `target` and creates the temporary folder beside it (and the
    /// target's parent folders when missing).
    ///
    /// A folder that already holds files is refused unless `force`; with
    /// `force` it is replaced (at the commit) only when voxkin wrote it.
    pub fn create(target: &Path, force: bool) -> Result<Self, String> {
        if target.exists() {
            if !target.is_dir() {
                return Err(format!("{} exists and is not a folder", target.display()));
            }
            let entries = std::fs::read_dir(target)
                .map_err(|e| format!("{}: cannot read folder: {e}", target.display()))?;
            let count = entries.count();
            if count > 0 && !target.join(MANIFEST).is_file() {
                return Err(format!(
                    "{} is not empty and was not written by voxkin (no {MANIFEST}); choose a new or empty folder",
                    target.display()
                ));
            }
            if count > 0 && !force {
                return Err(format!(
                    "{} already holds the {} files of an earlier run; pass --force to replace them, or choose a new folder",
                    target.display(),
                    count - 1
                ));
            }
        }
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent)
            .map_err(|e| format!("{}: cannot create folder: {e}", parent.display()))?;
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| format!("'{}' is not a folder name", target.display()))?;
        let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if tmp.exists() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        std::fs::create_dir(&tmp)
            .map_err(|e| format!("{}: cannot create folder: {e}", tmp.display()))?;
        Ok(Self {
            target: target.to_path_buf(),
            tmp,
            committed: false,
        })
    }

    /// The folder to write into until the commit.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// The folder the outputs will have after the commit.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Writes the manifest (`command` and the sorted file list), then puts
    /// the folder in place of the target.
    pub fn commit(mut self, command: &str) -> std::io::Result<()> {
        let mut files: Vec<String> = std::fs::read_dir(&self.tmp)?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        files.sort_by(|a, b| natural_cmp(a, b));
        let manifest = serde_json::json!({
            "written_by": format!("voxkin {}", env!("CARGO_PKG_VERSION")),
            "command": command,
            "complete": true,
            "files": files,
        });
        let text = serde_json::to_vec_pretty(&manifest).map_err(std::io::Error::other)?;
        write_atomic(&self.tmp.join(MANIFEST), &text)?;
        if self.target.exists() {
            let old = self.tmp.with_file_name(format!(
                "{}.old",
                self.tmp.file_name().unwrap_or_default().to_string_lossy()
            ));
            std::fs::rename(&self.target, &old)?;
            std::fs::rename(&self.tmp, &self.target)?;
            let _ = std::fs::remove_dir_all(&old);
        } else {
            std::fs::rename(&self.tmp, &self.target)?;
        }
        self.committed = true;
        Ok(())
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// The command that wrote the voxkin folder `target` (its manifest's
/// `command`), if it is one.
pub fn written_by(target: &Path) -> Option<String> {
    let bytes = std::fs::read(target.join(MANIFEST)).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
    v["command"].as_str().map(str::to_string)
}

/// Natural ordering of file names: runs of digits compare by value, so `f2`
/// sorts before `f10`. Ties (e.g. `f02` and `f2`) fall back to byte order.
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    use std::cmp::Ordering;
    let (ab, bb) = (a.as_bytes(), b.as_bytes());
    let (mut i, mut j) = (0, 0);
    while i < ab.len() && j < bb.len() {
        if ab[i].is_ascii_digit() && bb[j].is_ascii_digit() {
            let si = i;
            while i < ab.len() && ab[i].is_ascii_digit() {
                i += 1;
            }
            let sj = j;
            while j < bb.len() && bb[j].is_ascii_digit() {
                j += 1;
            }
            let da = a[si..i].trim_start_matches('0');
            let db = b[sj..j].trim_start_matches('0');
            let ord = da.len().cmp(&db.len()).then_with(|| da.cmp(db));
            if ord != Ordering::Equal {
                return ord;
            }
        } else {
            let ord = ab[i].cmp(&bb[j]);
            if ord != Ordering::Equal {
                return ord;
            }
            i += 1;
            j += 1;
        }
    }
    (ab.len() - i).cmp(&(bb.len() - j)).then_with(|| a.cmp(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec![
            "f10.ply", "f2.ply", "f1.ply", "g.ply", "f02.ply", "f100.ply", "f9a.ply",
        ];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            vec!["f1.ply", "f02.ply", "f2.ply", "f9a.ply", "f10.ply", "f100.ply", "g.ply"]
        );
    }

    #[test]
    fn output_files_appear_together_or_not_at_all() {
        let d = tempfile::tempdir().unwrap();
        let (a, b) = (d.path().join("m.bvh"), d.path().join("m.json"));
        std::fs::write(&a, "old bvh").unwrap();
        std::fs::write(&b, "old json").unwrap();
        // Dropped before the commit: the old pair stays, no temporary is left.
        let mut set = OutputFiles::new(&[("--out", &a), ("--report", &b)]).unwrap();
        set.write(0, b"new bvh").unwrap();
        drop(set);
        assert_eq!(std::fs::read(&a).unwrap(), b"old bvh");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 2);
        let mut set = OutputFiles::new(&[("--out", &a), ("--report", &b)]).unwrap();
        set.write(0, b"new bvh").unwrap();
        set.write(1, b"new json").unwrap();
        set.commit().unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"new bvh");
        assert_eq!(std::fs::read(&b).unwrap(), b"new json");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 2);
        // The same file twice, directly or through "./", is refused.
        let same = d.path().join(".").join("m.bvh");
        let e = OutputFiles::new(&[("--out", &a), ("--report", &same)])
            .err()
            .unwrap();
        assert!(e.contains("--out and --report name the same file"), "{e}");
        let e = OutputFiles::new(&[("--out", &d.path().join("no/x.bvh"))])
            .err()
            .unwrap();
        assert!(e.contains("does not exist"), "{e}");
    }

    #[test]
    fn output_dir_replaces_only_its_own_folders() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("frames");
        let out = OutputDir::create(&target, false).unwrap();
        std::fs::write(out.path().join("frame_0001.ply"), "x").unwrap();
        assert!(!target.exists(), "nothing appears before the commit");
        out.commit("synth").unwrap();
        assert!(target.join(MANIFEST).is_file() && target.join("frame_0001.ply").is_file());
        // A second run is refused without force, and with it replaces the
        // folder: no old frame survives.
        let e = OutputDir::create(&target, false).err().unwrap();
        assert!(e.contains("--force"), "{e}");
        let out = OutputDir::create(&target, true).unwrap();
        std::fs::write(out.path().join("frame_0002.ply"), "y").unwrap();
        out.commit("synth").unwrap();
        assert!(!target.join("frame_0001.ply").exists());
        assert!(target.join("frame_0002.ply").is_file());
        // A failed run (dropped) leaves the last complete set and no temporary.
        let out = OutputDir::create(&target, true).unwrap();
        std::fs::write(out.path().join("frame_0003.ply"), "z").unwrap();
        drop(out);
        assert!(target.join("frame_0002.ply").is_file());
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
        // A folder of someone else's files is refused, not replaced.
        let mine = d.path().join("mine");
        std::fs::create_dir(&mine).unwrap();
        std::fs::write(mine.join("thesis.tex"), "keep").unwrap();
        let e = OutputDir::create(&mine, true).err().unwrap();
        assert!(e.contains("not written by voxkin"), "{e}");
        assert!(mine.join("thesis.tex").is_file());
    }

    #[test]
    fn atomic_write_leaves_no_partial() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.bin");
        write_atomic(&p, b"hello").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"hello");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
        // Writing into a missing directory fails and leaves nothing.
        assert!(write_atomic(&d.path().join("missing/x"), b"x").is_err());
    }
}
