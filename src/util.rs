//! Small I/O helpers: atomic writes, hashing, progress bars.
//!
//! Every model, dataset and report is written through these so that an interrupted run never
//! leaves a partial file where a complete one is expected.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use sha2::{Digest, Sha256};

/// Write `bytes` to `path` via a temporary file in the same directory and a rename.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = parent_dir(path);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut tmp = tempfile::NamedTempFile::new_in(&dir)
        .with_context(|| format!("creating a temporary file in {}", dir.display()))?;
    tmp.write_all(bytes)
        .with_context(|| format!("writing {}", path.display()))?;
    make_shareable(tmp.path(), 0o644);
    tmp.as_file().sync_all().ok();
    tmp.persist(path)
        .with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}

/// Pretty JSON, written atomically.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value).context("serialising JSON")?;
    atomic_write(path, &bytes)
}

/// Read and parse a JSON file, naming the file and the position on error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("parsing JSON in {}", path.display()))
}

/// Read JSON, or gzip-compressed JSON (detected by its magic bytes, whatever the name).
///
/// Gzipped JSON is the compact form for big per-frame data (seeds, tracks): RLE mask strings
/// compress ~4× and the file stays inspectable with `zcat | jq`.
pub fn read_json_gz<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    use std::io::Read;
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let json = if bytes.starts_with(&[0x1f, 0x8b]) {
        let mut out = Vec::new();
        flate2::read::GzDecoder::new(&bytes[..])
            .read_to_end(&mut out)
            .with_context(|| format!("decompressing {}", path.display()))?;
        out
    } else {
        bytes
    };
    serde_json::from_slice(&json).with_context(|| format!("parsing JSON in {}", path.display()))
}

/// Compact JSON, gzip-compressed when the name ends in `.gz`; written atomically.
pub fn write_json_gz<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let json = serde_json::to_vec(value).context("serialising JSON")?;
    let bytes = if path.extension().is_some_and(|e| e == "gz") {
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&json)?;
        enc.finish()?
    } else {
        json
    };
    atomic_write(path, &bytes)
}

/// Encode an image by the extension of `path` and write it atomically.
pub fn save_image(path: &Path, img: &image::RgbImage) -> Result<()> {
    let format = image::ImageFormat::from_path(path)
        .with_context(|| format!("unknown image extension: {}", path.display()))?;
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, format)
        .with_context(|| format!("encoding {}", path.display()))?;
    atomic_write(path, buf.get_ref())
}

/// SHA-256 of the sources this binary was built from (`build.rs`): keys caches of stage outputs
/// to the code, and goes into the reports beside the version.
pub const SOURCE_SHA256: &str = env!("SHOWTELL_SOURCE_SHA256");

pub fn sha256_bytes(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut h = Sha256::new();
    std::io::copy(&mut f, &mut h).with_context(|| format!("reading {}", path.display()))?;
    Ok(hex(&h.finalize()))
}

/// SHA-256 of `"<name> <sha256>\n"` per file, in the given order: how a frame folder is
/// recorded (`showtell synth`, seeders, detector negatives).
pub fn frames_sha256(files: &[PathBuf]) -> Result<String> {
    let mut manifest = String::new();
    for p in files {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default();
        manifest.push_str(&format!("{name} {}\n", sha256_file(p)?));
    }
    Ok(sha256_bytes(manifest.as_bytes()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `tempfile` creates owner-only (0600/0700) entries; outputs are meant to be read like any other
/// written file, so give them ordinary permissions before they become visible.
pub fn make_shareable(path: &Path, mode: u32) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).ok();
    }
    #[cfg(not(unix))]
    let _ = (path, mode);
}

fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// A directory that becomes visible at `target` only when [`StagedDir::commit`] is called.
///
/// Content is written into a sibling staging directory; commit swaps it into place (replacing a
/// previous version), and dropping without commit removes the staging directory.
pub struct StagedDir {
    staging: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl StagedDir {
    pub fn new(target: &Path) -> Result<Self> {
        let parent = parent_dir(target);
        std::fs::create_dir_all(&parent)
            .with_context(|| format!("creating {}", parent.display()))?;
        let name = target
            .file_name()
            .with_context(|| format!("{} has no directory name", target.display()))?
            .to_string_lossy()
            .into_owned();
        let staging = tempfile::Builder::new()
            .prefix(&format!(".{name}.staging-"))
            .tempdir_in(&parent)
            .with_context(|| format!("creating a staging directory in {}", parent.display()))?
            .keep();
        make_shareable(&staging, 0o755);
        Ok(Self {
            staging,
            target: target.to_path_buf(),
            committed: false,
        })
    }

    /// Where to write the content.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    pub fn commit(mut self) -> Result<PathBuf> {
        if self.target.exists() {
            let old = self.staging.with_extension("old");
            std::fs::rename(&self.target, &old)
                .with_context(|| format!("moving aside {}", self.target.display()))?;
            std::fs::rename(&self.staging, &self.target)
                .with_context(|| format!("renaming into {}", self.target.display()))?;
            std::fs::remove_dir_all(&old).ok();
        } else {
            std::fs::rename(&self.staging, &self.target)
                .with_context(|| format!("renaming into {}", self.target.display()))?;
        }
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            std::fs::remove_dir_all(&self.staging).ok();
        }
    }
}

/// Each named parameter of `what` lies within [0, 1] (NaN is out of range); the error names the
/// first that does not.
pub fn ensure_fractions<T>(what: &str, fields: &[(&str, T)]) -> Result<()>
where
    T: Copy + Into<f64> + std::fmt::Display,
{
    for &(name, v) in fields {
        anyhow::ensure!(
            (0.0..=1.0).contains(&v.into()),
            "{what} parameter {name} must be within [0, 1] (got {v})"
        );
    }
    Ok(())
}

/// A progress bar on stderr, hidden when stderr is not a terminal or `SHOWTELL_NO_PROGRESS` is set.
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let pb = if std::env::var_os("SHOWTELL_NO_PROGRESS").is_some() {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix:>12} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

/// Root of showtell's caches (descriptors, seeds, tracks): `$SHOWTELL_CACHE`, else
/// `<user cache dir>/showtell`. Models have their own (`$SHOWTELL_MODELS`, see `models`).
pub fn cache_root() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("SHOWTELL_CACHE") {
        return Ok(PathBuf::from(p));
    }
    Ok(dirs::cache_dir()
        .context("no user cache directory (set SHOWTELL_CACHE to choose where caches go)")?
        .join("showtell"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fractions_out_of_range_or_nan_are_named() {
        assert!(ensure_fractions("x", &[("a", 0.0f32), ("b", 1.0)]).is_ok());
        let e = ensure_fractions("x", &[("a", 0.5f64), ("b", 1.5)]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "x parameter b must be within [0, 1] (got 1.5)"
        );
        let e = ensure_fractions("x", &[("c", f32::NAN)]).unwrap_err();
        assert!(e.to_string().contains("parameter c "), "{e}");
    }

    #[test]
    fn staged_dir_commits_or_vanishes() {
        let root = tempfile::tempdir().unwrap();
        let target = root.path().join("ds");
        {
            let s = StagedDir::new(&target).unwrap();
            std::fs::write(s.path().join("a"), b"1").unwrap();
        }
        assert!(!target.exists());
        assert_eq!(
            std::fs::read_dir(root.path()).unwrap().count(),
            0,
            "staging left behind"
        );
        let s = StagedDir::new(&target).unwrap();
        std::fs::write(s.path().join("a"), b"2").unwrap();
        s.commit().unwrap();
        assert_eq!(std::fs::read(target.join("a")).unwrap(), b"2");
        let s = StagedDir::new(&target).unwrap();
        std::fs::write(s.path().join("b"), b"3").unwrap();
        s.commit().unwrap();
        assert!(!target.join("a").exists());
        assert_eq!(std::fs::read_dir(root.path()).unwrap().count(), 1);
    }

    #[test]
    fn atomic_write_and_hash() {
        let root = tempfile::tempdir().unwrap();
        let p = root.path().join("x.json");
        write_json(&p, &vec![1, 2, 3]).unwrap();
        let v: Vec<i32> = read_json(&p).unwrap();
        assert_eq!(v, vec![1, 2, 3]);
        assert_eq!(
            sha256_bytes(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let err = read_json::<Vec<i32>>(&root.path().join("missing.json")).unwrap_err();
        assert!(format!("{err:#}").contains("missing.json"));
    }
}
