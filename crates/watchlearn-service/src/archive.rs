//! What an uploaded file is, and the safe way in: a RealSense recording (ROS 1 `.bag` or
//! ROS 2 `.db3`, recognised by their first bytes, not by a name a client chose) or an archive
//! (`.zip`, `.tar`) of an image folder in the `import folder` layout.
//!
//! Archives are read entry by entry and refused whole if any entry could land outside the
//! folder (an absolute path, a `..` component — "zip-slip"), or is a link or a device; a file
//! is only ever created under the destination from a name checked here. Also refused: more
//! than [`MAX_ENTRIES`] entries or [`MAX_EXTRACTED_BYTES`] unpacked (a zip bomb).

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::Context;

/// Entries an archive may hold.
pub const MAX_ENTRIES: usize = 100_000;
/// Bytes an archive may unpack to.
pub const MAX_EXTRACTED_BYTES: u64 = 64 << 30;

/// What an uploaded file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordingKind {
    /// A ROS 1 bag (`#ROSBAG V2.0`).
    Bag,
    /// A ROS 2 bag's SQLite file.
    Db3,
    Zip,
    Tar,
}

impl RecordingKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Bag => "bag",
            Self::Db3 => "db3",
            Self::Zip => "zip",
            Self::Tar => "tar",
        }
    }

    pub fn parse(s: &str) -> anyhow::Result<Self> {
        Ok(match s {
            "bag" => Self::Bag,
            "db3" => Self::Db3,
            "zip" => Self::Zip,
            "tar" => Self::Tar,
            other => anyhow::bail!("unknown recording kind {other:?}"),
        })
    }

    /// Whether it is an archive of an image folder.
    pub fn is_archive(self) -> bool {
        matches!(self, Self::Zip | Self::Tar)
    }

    /// Recognises `head` (the file's first 512 bytes or fewer).
    pub fn sniff(head: &[u8]) -> Option<Self> {
        if head.starts_with(b"#ROSBAG V2.0") {
            Some(Self::Bag)
        } else if head.starts_with(b"SQLite format 3\0") {
            Some(Self::Db3)
        } else if head.starts_with(b"PK\x03\x04") || head.starts_with(b"PK\x05\x06") {
            Some(Self::Zip)
        } else if head.len() >= 262 && &head[257..262] == b"ustar" {
            Some(Self::Tar)
        } else {
            None
        }
    }
}

/// The relative path an archive entry named `name` may be written to, or why not.
fn safe_relative(name: &str) -> Result<PathBuf, String> {
    if name.contains('\0') {
        return Err("a NUL byte in its name".into());
    }
    // Backslashes are separators on Windows, where the archive may have been made.
    let path = Path::new(name);
    if name.starts_with('/') || name.starts_with('\\') || path.is_absolute() {
        return Err("an absolute path".into());
    }
    let mut out = PathBuf::new();
    for part in name.split(['/', '\\']) {
        if part.contains(':') {
            return Err("a ':' (a drive or stream name)".into());
        }
        match part {
            "" | "." => {}
            ".." => return Err("a '..' component".into()),
            p => out.push(p),
        }
    }
    Ok(out)
}

/// [`safe_relative`] of an entry: a folder may be the archive's root (`./`), a file may not.
fn entry_path(name: &str, is_dir: bool) -> Result<PathBuf, String> {
    let rel = safe_relative(name)?;
    if rel.as_os_str().is_empty() && !is_dir {
        return Err("an empty name".into());
    }
    Ok(rel)
}

fn refuse(archive: &Path, entry: &str, why: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{}: archive entry {entry:?} refused: {why}",
        archive.display()
    )
}

/// Unpacks `archive` (zip or tar) into `dest` (created; must not exist), refusing the whole
/// archive on the first unsafe entry. Returns the number of files written.
pub fn extract(archive: &Path, kind: RecordingKind, dest: &Path) -> anyhow::Result<usize> {
    anyhow::ensure!(
        !dest.exists(),
        "{}: already exists, not unpacking over it",
        dest.display()
    );
    std::fs::create_dir_all(dest).with_context(|| format!("cannot create {}", dest.display()))?;
    let outcome = match kind {
        RecordingKind::Zip => extract_zip(archive, dest),
        RecordingKind::Tar => extract_tar(archive, dest),
        other => Err(anyhow::anyhow!(
            "{}: a {} recording is not an archive",
            archive.display(),
            other.name()
        )),
    };
    if outcome.is_err() {
        let _ = std::fs::remove_dir_all(dest);
    }
    outcome
}

struct Budget {
    entries: usize,
    bytes: u64,
}

impl Budget {
    fn take(&mut self, archive: &Path, entry: &str, bytes: u64) -> anyhow::Result<()> {
        self.entries += 1;
        self.bytes = self.bytes.saturating_add(bytes);
        if self.entries > MAX_ENTRIES {
            return Err(refuse(
                archive,
                entry,
                &format!("more than {MAX_ENTRIES} entries"),
            ));
        }
        if self.bytes > MAX_EXTRACTED_BYTES {
            return Err(refuse(
                archive,
                entry,
                &format!("more than {MAX_EXTRACTED_BYTES} bytes unpacked"),
            ));
        }
        Ok(())
    }
}

fn write_entry(
    archive: &Path,
    dest: &Path,
    rel: &Path,
    entry: &str,
    reader: &mut dyn Read,
    limit: u64,
) -> anyhow::Result<u64> {
    let path = dest.join(rel);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    // create_new: two entries with one name are refused, not silently overwritten.
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&path)
        .map_err(|e| refuse(archive, entry, &format!("cannot create it: {e}")))?;
    // Read one byte past the declared size: an entry that lies about its size is refused.
    let copied = std::io::copy(&mut reader.take(limit + 1), &mut file)
        .with_context(|| format!("{}: reading entry {entry:?}", archive.display()))?;
    if copied > limit {
        return Err(refuse(archive, entry, "longer than its declared size"));
    }
    Ok(copied)
}

fn extract_zip(archive: &Path, dest: &Path) -> anyhow::Result<usize> {
    let file = std::fs::File::open(archive)
        .with_context(|| format!("cannot open {}", archive.display()))?;
    let mut zip = zip::ZipArchive::new(file)
        .map_err(|e| anyhow::anyhow!("{}: not a readable zip: {e}", archive.display()))?;
    // Every name is checked before anything is written: a refused archive leaves nothing.
    let mut budget = Budget {
        entries: 0,
        bytes: 0,
    };
    let mut plan = Vec::with_capacity(zip.len());
    for i in 0..zip.len() {
        let entry = zip
            .by_index_raw(i)
            .map_err(|e| anyhow::anyhow!("{}: entry {i}: {e}", archive.display()))?;
        let name = String::from_utf8_lossy(entry.name_raw()).into_owned();
        let rel = entry_path(&name, entry.is_dir()).map_err(|why| refuse(archive, &name, &why))?;
        if entry.is_symlink() {
            return Err(refuse(archive, &name, "a symbolic link"));
        }
        if let Some(mode) = entry.unix_mode() {
            let kind = mode & 0o170000;
            if kind != 0 && kind != 0o100000 && kind != 0o040000 {
                return Err(refuse(archive, &name, "not a plain file or folder"));
            }
        }
        budget.take(archive, &name, entry.size())?;
        plan.push((i, name, rel, entry.is_dir(), entry.size()));
    }
    let mut files = 0;
    for (i, name, rel, is_dir, size) in plan {
        if is_dir {
            std::fs::create_dir_all(dest.join(&rel))?;
            continue;
        }
        let mut entry = zip
            .by_index(i)
            .map_err(|e| anyhow::anyhow!("{}: entry {name:?}: {e}", archive.display()))?;
        write_entry(archive, dest, &rel, &name, &mut entry, size)?;
        files += 1;
    }
    Ok(files)
}

fn extract_tar(archive: &Path, dest: &Path) -> anyhow::Result<usize> {
    // Two passes, as for zip: every header is checked before a byte is written.
    let open = || -> anyhow::Result<tar::Archive<std::fs::File>> {
        let file = std::fs::File::open(archive)
            .with_context(|| format!("cannot open {}", archive.display()))?;
        Ok(tar::Archive::new(file))
    };
    let mut budget = Budget {
        entries: 0,
        bytes: 0,
    };
    let mut tar = open()?;
    let entries = tar
        .entries()
        .map_err(|e| anyhow::anyhow!("{}: not a readable tar: {e}", archive.display()))?;
    for entry in entries {
        let entry = entry.map_err(|e| anyhow::anyhow!("{}: {e}", archive.display()))?;
        let name = String::from_utf8_lossy(&entry.path_bytes()).into_owned();
        let kind = entry.header().entry_type();
        entry_path(&name, kind.is_dir()).map_err(|why| refuse(archive, &name, &why))?;
        if !(kind.is_file() || kind.is_dir()) {
            let what = if kind.is_symlink() || kind.is_hard_link() {
                "a link"
            } else {
                "not a plain file or folder"
            };
            return Err(refuse(archive, &name, what));
        }
        budget.take(archive, &name, entry.size())?;
    }
    let mut tar = open()?;
    let mut files = 0;
    for entry in tar.entries()? {
        let mut entry = entry?;
        let name = String::from_utf8_lossy(&entry.path_bytes()).into_owned();
        let is_dir = entry.header().entry_type().is_dir();
        let rel = entry_path(&name, is_dir).map_err(|why| refuse(archive, &name, &why))?;
        if is_dir {
            std::fs::create_dir_all(dest.join(&rel))?;
            continue;
        }
        let size = entry.size();
        write_entry(archive, dest, &rel, &name, &mut entry, size)?;
        files += 1;
    }
    Ok(files)
}

/// The folder inside an unpacked archive that holds the recording: the archive's root, or
/// its only top-level folder (archives made with `zip -r rec.zip rec/`).
pub fn recording_root(unpacked: &Path) -> anyhow::Result<PathBuf> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(unpacked)
        .with_context(|| format!("cannot list {}", unpacked.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| !n.to_string_lossy().starts_with('.'))
        })
        .collect();
    entries.sort();
    if entries.len() == 1 && entries[0].is_dir() {
        return Ok(entries.remove(0));
    }
    Ok(unpacked.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_leave_the_folder_are_refused() {
        for bad in [
            "/etc/passwd",
            "../x",
            "a/../../x",
            "a\\..\\x",
            "C:/x",
            "a\0b",
        ] {
            assert!(safe_relative(bad).is_err(), "{bad:?}");
        }
        // The root folder is an entry of many tars; a file needs a name.
        assert_eq!(entry_path("./", true).unwrap(), PathBuf::new());
        assert!(entry_path("./", false).is_err() && entry_path("", false).is_err());
        assert_eq!(
            safe_relative("rec/rgb/000001.png").unwrap(),
            PathBuf::from("rec/rgb/000001.png")
        );
        assert_eq!(safe_relative("./a//b").unwrap(), PathBuf::from("a/b"));
    }

    fn tar_with(dir: &Path, build: impl FnOnce(&mut tar::Builder<std::fs::File>)) -> PathBuf {
        let path = dir.join("a.tar");
        let mut b = tar::Builder::new(std::fs::File::create(&path).unwrap());
        build(&mut b);
        b.finish().unwrap();
        path
    }

    fn file_header(size: u64) -> tar::Header {
        let mut h = tar::Header::new_gnu();
        h.set_size(size);
        h.set_mode(0o644);
        h.set_entry_type(tar::EntryType::Regular);
        h
    }

    #[test]
    fn a_tar_with_a_link_or_a_parent_path_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let good = tar_with(dir.path(), |b| {
            let mut h = file_header(3);
            b.append_data(&mut h, "rec/a.txt", &b"abc"[..]).unwrap();
        });
        assert_eq!(
            RecordingKind::sniff(&std::fs::read(&good).unwrap()[..512]),
            Some(RecordingKind::Tar)
        );
        let out = dir.path().join("good");
        assert_eq!(extract(&good, RecordingKind::Tar, &out).unwrap(), 1);
        assert_eq!(std::fs::read(out.join("rec/a.txt")).unwrap(), b"abc");
        assert_eq!(recording_root(&out).unwrap(), out.join("rec"));

        std::fs::remove_file(&good).unwrap();
        let link = tar_with(dir.path(), |b| {
            let mut h = file_header(3);
            b.append_data(&mut h, "rec/a.txt", &b"abc"[..]).unwrap();
            let mut l = tar::Header::new_gnu();
            l.set_entry_type(tar::EntryType::Symlink);
            l.set_size(0);
            b.append_link(&mut l, "rec/b", "/etc/passwd").unwrap();
        });
        let out = dir.path().join("link");
        let e = extract(&link, RecordingKind::Tar, &out)
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"rec/b\" refused: a link"), "{e}");
        assert!(!out.exists());

        std::fs::remove_file(&link).unwrap();
        let slip = tar_with(dir.path(), |b| {
            let mut h = file_header(1);
            // tar::Builder refuses "..", so the name goes into the header raw.
            h.as_old_mut().name[..9].copy_from_slice(b"../evil.t");
            h.set_cksum();
            b.append(&h, &b"x"[..]).unwrap();
        });
        let out = dir.path().join("slip");
        let e = extract(&slip, RecordingKind::Tar, &out)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a '..' component"), "{e}");
        assert!(!out.exists() && !dir.path().join("evil.t").exists());
    }

    #[test]
    fn a_zip_slip_archive_is_refused_before_anything_is_written() {
        use std::io::Write;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.zip");
        let mut z = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        z.start_file("rec/ok.txt", options).unwrap();
        z.write_all(b"fine").unwrap();
        z.start_file("../../evil.txt", options).unwrap();
        z.write_all(b"evil").unwrap();
        z.finish().unwrap();
        assert_eq!(
            RecordingKind::sniff(&std::fs::read(&path).unwrap()),
            Some(RecordingKind::Zip)
        );
        let out = dir.path().join("x");
        let e = extract(&path, RecordingKind::Zip, &out)
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"../../evil.txt\" refused"), "{e}");
        assert!(!out.exists());
        assert!(!dir.path().join("evil.txt").exists());
    }
}
