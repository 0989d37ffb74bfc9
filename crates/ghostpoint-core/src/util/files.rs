//! Atomic file output: write to a temporary sibling, fsync, then rename, so that a crash never leaves a
//! half-written checkpoint, table or results file behind.
use crate::error::{Error, IoContext, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

fn tmp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Write `bytes` to `path` atomically (parent directories are created).
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Write through a closure into a buffered temporary file, then rename it onto `path`.
pub fn write_atomic_with(
    path: impl AsRef<Path>,
    f: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> Result<()> {
    let path = path.as_ref();
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() {
            std::fs::create_dir_all(parent).at(parent)?;
        }
    }
    let tmp = tmp_path(path);
    let result = (|| -> std::io::Result<()> {
        let file = std::fs::File::create(&tmp)?;
        let mut w = std::io::BufWriter::new(file);
        f(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    std::fs::rename(&tmp, path).at(path)
}

/// Serialize `value` as pretty JSON, atomically.
pub fn write_json_atomic<T: serde::Serialize>(path: impl AsRef<Path>, value: &T) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|e| Error::runtime(format!("json: {e}")))?;
    write_atomic(path, &bytes)
}

/// Serialize `value` as compact JSON, gzipped, atomically (read back with [`read_decompressed`]).
pub fn write_json_gz_atomic<T: serde::Serialize>(path: impl AsRef<Path>, value: &T) -> Result<()> {
    let bytes = serde_json::to_vec(value).map_err(|e| Error::runtime(format!("json: {e}")))?;
    write_atomic_with(path, |w| {
        let mut enc = flate2::write::GzEncoder::new(w, flate2::Compression::best());
        enc.write_all(&bytes)?;
        enc.finish().map(|_| ())
    })
}

/// Atomically replace a directory: `fill` writes into a fresh temporary directory, which is then renamed
/// onto `dir` (an existing `dir` is removed first). Used for checkpoint directories.
pub fn write_dir_atomic<E: From<crate::error::Error>>(dir: impl AsRef<Path>, fill: impl FnOnce(&Path) -> Result<(), E>) -> Result<(), E> {
    let dir = dir.as_ref();
    let tmp = tmp_path(dir);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).at(&tmp)?;
    }
    std::fs::create_dir_all(&tmp).at(&tmp)?;
    if let Err(e) = fill(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).at(dir)?;
    }
    Ok(std::fs::rename(&tmp, dir).at(dir)?)
}

/// Read a whole file, naming it on failure.
pub fn read(path: impl AsRef<Path>) -> Result<Vec<u8>> {
    let path = path.as_ref();
    std::fs::read(path).at(path)
}

/// Read a whole file; a name ending in `.gz` is gunzipped first (the evidence protocol keeps its
/// submissions compressed in the repository, and `eval nuscenes --results x.json.gz` reads them).
pub fn read_decompressed(path: impl AsRef<Path>) -> Result<Vec<u8>> {
    use std::io::Read;
    let path = path.as_ref();
    let bytes = read(path)?;
    if path.extension().is_none_or(|e| e != "gz") {
        return Ok(bytes);
    }
    let mut out = Vec::with_capacity(bytes.len() * 4);
    flate2::read::MultiGzDecoder::new(&bytes[..])
        .read_to_end(&mut out)
        .map_err(|e| Error::data(path, format!("not a valid gzip file: {e}")))?;
    Ok(out)
}

/// Read and parse a JSON file, naming the file on failure.
pub fn read_json<T: serde::de::DeserializeOwned>(path: impl AsRef<Path>) -> Result<T> {
    let path = path.as_ref();
    let bytes = read(path)?;
    serde_json::from_slice(&bytes).map_err(|e| Error::data(path, format!("invalid JSON: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = std::env::temp_dir().join(format!("gp-files-{}", std::process::id()));
        let p = dir.join("a/b.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(p.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1);
        let failed = write_atomic_with(&p, |_| Err(std::io::Error::other("boom")));
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn gz_files_are_read_decompressed_and_a_broken_one_is_named() {
        use std::io::Write as _;
        let dir = std::env::temp_dir().join(format!("gp-files-gz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = b"{\"results\": {}}".repeat(100);
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        enc.write_all(&text).unwrap();
        let gz = enc.finish().unwrap();
        assert!(gz.len() < text.len() / 10, "the repeated text compresses");
        let (a, b, bad) = (dir.join("a.json"), dir.join("a.json.gz"), dir.join("bad.json.gz"));
        std::fs::write(&a, &text).unwrap();
        std::fs::write(&b, &gz).unwrap();
        std::fs::write(&bad, &text).unwrap(); // plain text under a .gz name
        assert_eq!(read_decompressed(&a).unwrap(), text);
        assert_eq!(read_decompressed(&b).unwrap(), text);
        let msg = read_decompressed(&bad).unwrap_err().to_string();
        assert!(msg.contains("bad.json.gz") && msg.contains("gzip"), "{msg}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
