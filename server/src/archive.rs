//! Extraction of an uploaded sequence archive (tar, optionally gzip), entry by entry.
//!
//! `tar::Archive::unpack` is never used on uploads: every entry must be a regular file or a
//! folder with a relative path of normal components (no `..`, no absolute path, no links or
//! devices); entry count, entry size and total size are capped, counting the bytes actually
//! read (a gzip bomb stops at the cap, whatever its headers claim). Extraction goes into a
//! folder the caller owns and deletes on error, so nothing lands outside it.

use std::io::{BufRead, BufReader, Read};
use std::path::{Component, Path, PathBuf};
use thiserror::Error;

/// Caps of one archive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArchiveLimits {
    /// Entries at most.
    pub max_entries: usize,
    /// Bytes of one file at most.
    pub max_entry_bytes: u64,
    /// Bytes of all files at most (uncompressed).
    pub max_total_bytes: u64,
}

impl Default for ArchiveLimits {
    fn default() -> Self {
        Self { max_entries: 200_000, max_entry_bytes: 256 << 20, max_total_bytes: 16 << 30 }
    }
}

/// Why an archive is refused.
#[derive(Debug, Error)]
pub enum ArchiveError {
    /// The archive cannot be read (truncated, not a tar).
    #[error("the archive is unreadable (truncated or not a tar): {0}")]
    Malformed(String),
    /// An entry's path is absolute or leaves the folder.
    #[error("entry {0:?}: absolute paths and '..' are not allowed")]
    UnsafePath(String),
    /// An entry is a link, device or other special file.
    #[error("entry {0:?}: only regular files and folders are allowed (no links or devices)")]
    NotAFile(String),
    /// Too many entries.
    #[error("more than {0} entries")]
    TooManyEntries(usize),
    /// One entry is too large.
    #[error("entry {path:?} is larger than {limit} bytes")]
    EntryTooLarge {
        /// The entry.
        path: String,
        /// The cap.
        limit: u64,
    },
    /// The files together are too large.
    #[error("the archive holds more than {0} bytes")]
    TooLarge(u64),
    /// No files at all.
    #[error("the archive holds no files")]
    Empty,
    /// Writing the files failed.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// What an extraction wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Extracted {
    /// Files written.
    pub files: usize,
    /// Bytes written.
    pub bytes: u64,
}

/// Extracts `reader` (a tar, or a gzip of one: detected from its first bytes) into `dest`,
/// which must exist.
pub fn extract(reader: impl Read, dest: &Path, limits: &ArchiveLimits) -> Result<Extracted, ArchiveError> {
    let mut buffered = BufReader::new(reader);
    let head = buffered.fill_buf().map_err(|e| ArchiveError::Malformed(e.to_string()))?;
    let gzip = head.starts_with(&[0x1f, 0x8b]);
    if gzip {
        extract_tar(flate2::bufread::MultiGzDecoder::new(buffered), dest, limits)
    } else {
        extract_tar(buffered, dest, limits)
    }
}

fn extract_tar(reader: impl Read, dest: &Path, limits: &ArchiveLimits) -> Result<Extracted, ArchiveError> {
    let mut archive = tar::Archive::new(reader);
    let entries = archive.entries().map_err(|e| ArchiveError::Malformed(e.to_string()))?;
    let mut done = Extracted::default();
    for (count, entry) in entries.enumerate() {
        if count >= limits.max_entries {
            return Err(ArchiveError::TooManyEntries(limits.max_entries));
        }
        let mut entry = entry.map_err(|e| ArchiveError::Malformed(e.to_string()))?;
        let raw = entry.path().map_err(|e| ArchiveError::Malformed(e.to_string()))?.into_owned();
        let shown = raw.display().to_string();
        let relative = safe_relative(&raw).ok_or_else(|| ArchiveError::UnsafePath(shown.clone()))?;
        let kind = entry.header().entry_type();
        if kind.is_dir() {
            if !relative.as_os_str().is_empty() {
                let path = dest.join(&relative);
                std::fs::create_dir_all(&path).map_err(|source| ArchiveError::Write { path, source })?;
            }
            continue;
        }
        if !kind.is_file() {
            return Err(ArchiveError::NotAFile(shown));
        }
        if relative.as_os_str().is_empty() {
            return Err(ArchiveError::UnsafePath(shown));
        }
        let path = dest.join(&relative);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .map_err(|source| ArchiveError::Write { path: parent.to_owned(), source })?;
        }
        let mut file =
            std::fs::File::create(&path).map_err(|source| ArchiveError::Write { path: path.clone(), source })?;
        // Read one byte past the cap to tell "exactly at the cap" from "over it".
        let copied = std::io::copy(&mut (&mut entry).take(limits.max_entry_bytes + 1), &mut file).map_err(|e| {
            // A short read of the data is a truncated archive; a failed write, a write error.
            if e.kind() == std::io::ErrorKind::UnexpectedEof || e.kind() == std::io::ErrorKind::InvalidData {
                ArchiveError::Malformed(e.to_string())
            } else {
                ArchiveError::Write { path: path.clone(), source: e }
            }
        })?;
        if copied > limits.max_entry_bytes {
            return Err(ArchiveError::EntryTooLarge { path: shown, limit: limits.max_entry_bytes });
        }
        if copied < entry.header().size().unwrap_or(0) {
            return Err(ArchiveError::Malformed(format!("entry {shown:?} is cut short")));
        }
        done.files += 1;
        done.bytes += copied;
        if done.bytes > limits.max_total_bytes {
            return Err(ArchiveError::TooLarge(limits.max_total_bytes));
        }
    }
    if done.files == 0 {
        return Err(ArchiveError::Empty);
    }
    Ok(done)
}

/// The path made of normal components only (`.` dropped); `None` for anything absolute or
/// climbing out.
fn safe_relative(path: &Path) -> Option<PathBuf> {
    let mut out = PathBuf::new();
    for component in path.components() {
        match component {
            Component::Normal(part) => out.push(part),
            Component::CurDir => {}
            Component::ParentDir | Component::RootDir | Component::Prefix(_) => return None,
        }
    }
    Some(out)
}

/// The sequence folder inside an extracted archive: `dir` itself when it holds camera
/// folders, or its single sub-folder when the archive wrapped the sequence in one.
pub fn sequence_root(dir: &Path) -> PathBuf {
    sequence_root_beside(dir, None)
}

/// [`sequence_root`] of an archive that may also hold, in the top-level folder `clip`, an
/// empty-room clip: that folder is not the sequence.
pub fn sequence_root_beside(dir: &Path, clip: Option<&str>) -> PathBuf {
    let has_camera = |d: &Path| {
        std::fs::read_dir(d).is_ok_and(|entries| entries.flatten().any(|e| e.path().join("sensor.yaml").is_file()))
    };
    if has_camera(dir) {
        return dir.to_owned();
    }
    let folders: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.is_dir() && clip.is_none_or(|c| p.file_name().is_none_or(|n| n != c)))
                .collect()
        })
        .unwrap_or_default();
    match folders.as_slice() {
        [only] if has_camera(only) => only.clone(),
        _ => dir.to_owned(),
    }
}

/// Whether `name` can be a top-level folder of an archive: one plain path component.
pub fn is_folder_name(name: &str) -> bool {
    let mut components = Path::new(name).components();
    matches!((components.next(), components.next()), (Some(Component::Normal(_)), None))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tar_of(entries: &[(&str, &[u8])]) -> Vec<u8> {
        let mut builder = tar::Builder::new(Vec::new());
        for (path, data) in entries {
            let mut header = tar::Header::new_gnu();
            header.set_size(data.len() as u64);
            header.set_mode(0o644);
            header.set_entry_type(tar::EntryType::Regular);
            // set_path refuses '..'; write the raw name to build hostile archives.
            let name = path.as_bytes();
            header.as_old_mut().name[..name.len()].copy_from_slice(name);
            header.set_cksum();
            builder.append(&header, *data).unwrap();
        }
        builder.into_inner().unwrap()
    }

    #[test]
    fn a_plain_and_a_gzipped_archive_extract_inside_the_folder() {
        let bytes = tar_of(&[("seq/cam0/sensor.yaml", b"x"), ("seq/cam0/data.csv", b"#t\n")]);
        for data in [bytes.clone(), {
            let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
            std::io::Write::write_all(&mut gz, &bytes).unwrap();
            gz.finish().unwrap()
        }] {
            let dir = tempfile::tempdir().unwrap();
            let done = extract(data.as_slice(), dir.path(), &ArchiveLimits::default()).unwrap();
            assert_eq!(done.files, 2);
            assert_eq!(sequence_root(dir.path()), dir.path().join("seq"));
        }
    }

    #[test]
    fn hostile_archives_are_refused() {
        let limits = ArchiveLimits { max_entries: 10, max_entry_bytes: 1000, max_total_bytes: 1500 };
        let dir = tempfile::tempdir().unwrap();
        let run = |data: &[u8]| extract(data, dir.path(), &limits);
        assert!(matches!(run(&tar_of(&[("../evil", b"x")])), Err(ArchiveError::UnsafePath(_))));
        assert!(matches!(run(&tar_of(&[("/etc/evil", b"x")])), Err(ArchiveError::UnsafePath(_))));
        let many: Vec<(String, &[u8])> = (0..20).map(|i| (format!("f{i}"), &b"x"[..])).collect();
        let many: Vec<(&str, &[u8])> = many.iter().map(|(p, d)| (p.as_str(), *d)).collect();
        assert!(matches!(run(&tar_of(&many)), Err(ArchiveError::TooManyEntries(10))));
        assert!(matches!(run(&tar_of(&[("big", &[0u8; 1200])])), Err(ArchiveError::EntryTooLarge { .. })));
        assert!(matches!(run(&tar_of(&[("a", &[0u8; 900]), ("b", &[0u8; 900])])), Err(ArchiveError::TooLarge(_))));
        let whole = tar_of(&[("a", &[7u8; 900])]);
        assert!(matches!(run(&whole[..700]), Err(ArchiveError::Malformed(_))), "{:?}", run(&whole[..700]));
        assert!(matches!(run(b""), Err(ArchiveError::Empty) | Err(ArchiveError::Malformed(_))));
        // A link.
        let mut builder = tar::Builder::new(Vec::new());
        let mut header = tar::Header::new_gnu();
        header.set_entry_type(tar::EntryType::Symlink);
        header.set_size(0);
        builder.append_link(&mut header, "link", "/etc/passwd").unwrap();
        assert!(matches!(run(&builder.into_inner().unwrap()), Err(ArchiveError::NotAFile(_))));
        // A gzip bomb: 1 MB of zeros compresses to a kilobyte; the total cap stops it.
        let big = tar_of(&[("zeros", &vec![0u8; 1 << 20])]);
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        std::io::Write::write_all(&mut gz, &big).unwrap();
        let bomb = gz.finish().unwrap();
        assert!(bomb.len() < 5000);
        assert!(matches!(run(&bomb), Err(ArchiveError::EntryTooLarge { .. })));
        // Nothing escaped the folder.
        assert!(!dir.path().parent().unwrap().join("evil").exists());
    }
}
