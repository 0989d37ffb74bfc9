//! NumPy `.npy` / `.npz` for the one layout nuScenes uses: a 1-D little-endian integer array named
//! `data` inside a zip archive (`np.savez_compressed`: deflate entries). Writing produces a standard
//! zip (local headers, central directory, CRC-32) that `numpy.load` reads; reading accepts stored and
//! deflated entries and checks sizes and CRCs against the file, naming it on every error.
use crate::error::{Error, Result};
use flate2::read::DeflateDecoder;
use flate2::write::DeflateEncoder;
use std::io::{Read, Write};
use std::path::Path;

/// Serialize a 1-D array as `.npy` version 1.0 with dtype `descr` (e.g. `<u2`).
pub fn npy_bytes(descr: &str, n: usize, data_le: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({n},), }}");
    // magic(6) + version(2) + len(2) + header + '\n' must be a multiple of 64.
    let total = 10 + header.len() + 1;
    let pad = (64 - total % 64) % 64;
    header.push_str(&" ".repeat(pad));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data_le.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data_le);
    out
}

/// Parse a 1-D `.npy` of dtype `descr`, returning the element count and the raw data bytes.
pub fn parse_npy<'a>(path: &Path, bytes: &'a [u8], descr: &str, elem: usize) -> Result<(usize, &'a [u8])> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(Error::data(path, "not a .npy array (bad magic)"));
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
        v => return Err(Error::data(path, format!("unsupported .npy version {v}"))),
    };
    let header = bytes.get(start..start + hlen).ok_or_else(|| Error::data(path, "truncated .npy header"))?;
    let header = String::from_utf8_lossy(header);
    if !header.contains(&format!("'descr': '{descr}'")) {
        return Err(Error::data(path, format!("expected dtype {descr}, header is {}", header.trim())));
    }
    if header.contains("'fortran_order': True") {
        return Err(Error::data(path, "fortran-ordered arrays are not supported"));
    }
    let shape = header.split("'shape':").nth(1).and_then(|s| s.split(')').next()).unwrap_or("");
    let dims: Vec<usize> = shape.trim().trim_start_matches('(').split(',').filter_map(|t| t.trim().parse().ok()).collect();
    if dims.len() != 1 {
        return Err(Error::data(path, format!("expected a 1-D array, shape is ({shape})")));
    }
    let data = &bytes[start + hlen..];
    let need = dims[0]
        .checked_mul(elem)
        .ok_or_else(|| Error::data(path, format!("declared shape ({}) × {elem} bytes overflows", dims[0])))?;
    if data.len() != need {
        return Err(Error::data(path, format!("array of {} elements needs {need} bytes, file has {}", dims[0], data.len())));
    }
    Ok((dims[0], data))
}

fn dos_time() -> (u16, u16) {
    // 1980-01-01 00:00:00 keeps the archive byte-identical across runs.
    (0, (0 << 9) | (1 << 5) | 1)
}

/// A zip archive with deflated entries, as `np.savez_compressed` writes.
pub fn zip_deflated(entries: &[(&str, &[u8])]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    let (time, date) = dos_time();
    for (name, data) in entries {
        let mut enc = DeflateEncoder::new(Vec::new(), flate2::Compression::new(6));
        enc.write_all(data).map_err(|e| Error::runtime(format!("deflate: {e}")))?;
        let comp = enc.finish().map_err(|e| Error::runtime(format!("deflate: {e}")))?;
        let crc = crc32fast::hash(data);
        let offset = out.len() as u32;
        let header = |sig: u32, central: bool| {
            let mut h = Vec::new();
            h.extend_from_slice(&sig.to_le_bytes());
            if central {
                h.extend_from_slice(&20u16.to_le_bytes()); // version made by
            }
            h.extend_from_slice(&20u16.to_le_bytes()); // version needed
            h.extend_from_slice(&0u16.to_le_bytes()); // flags
            h.extend_from_slice(&8u16.to_le_bytes()); // deflate
            h.extend_from_slice(&time.to_le_bytes());
            h.extend_from_slice(&date.to_le_bytes());
            h.extend_from_slice(&crc.to_le_bytes());
            h.extend_from_slice(&(comp.len() as u32).to_le_bytes());
            h.extend_from_slice(&(data.len() as u32).to_le_bytes());
            h.extend_from_slice(&(name.len() as u16).to_le_bytes());
            h.extend_from_slice(&0u16.to_le_bytes()); // extra
            if central {
                h.extend_from_slice(&0u16.to_le_bytes()); // comment
                h.extend_from_slice(&0u16.to_le_bytes()); // disk
                h.extend_from_slice(&0u16.to_le_bytes()); // internal attrs
                h.extend_from_slice(&0u32.to_le_bytes()); // external attrs
                h.extend_from_slice(&offset.to_le_bytes());
            }
            h.extend_from_slice(name.as_bytes());
            h
        };
        out.extend_from_slice(&header(0x0403_4b50, false));
        out.extend_from_slice(&comp);
        central.extend_from_slice(&header(0x0201_4b50, true));
    }
    let cd_offset = out.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0, 0, 0, 0]);
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    out.extend_from_slice(&(central.len() as u32).to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    Ok(out)
}

fn rd16(b: &[u8], at: usize) -> Option<u16> {
    b.get(at..at + 2).map(|s| u16::from_le_bytes([s[0], s[1]]))
}
fn rd32(b: &[u8], at: usize) -> Option<u32> {
    b.get(at..at + 4).map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// Extract entry `name` from a zip archive (via the central directory).
pub fn zip_entry(path: &Path, zip: &[u8], name: &str) -> Result<Vec<u8>> {
    let bad = |m: &str| Error::data(path, format!("bad zip archive: {m}"));
    let eocd = (0..zip.len().saturating_sub(21))
        .rev()
        .find(|&i| rd32(zip, i) == Some(0x0605_4b50))
        .ok_or_else(|| bad("no end-of-central-directory record"))?;
    let count = rd16(zip, eocd + 10).ok_or_else(|| bad("short EOCD"))? as usize;
    let mut at = rd32(zip, eocd + 16).ok_or_else(|| bad("short EOCD"))? as usize;
    let mut names = Vec::new();
    for _ in 0..count {
        if rd32(zip, at) != Some(0x0201_4b50) {
            return Err(bad("central directory entry signature"));
        }
        let method = rd16(zip, at + 10).ok_or_else(|| bad("short entry"))?;
        let crc = rd32(zip, at + 16).ok_or_else(|| bad("short entry"))?;
        let csize = rd32(zip, at + 20).ok_or_else(|| bad("short entry"))? as usize;
        let usize_ = rd32(zip, at + 24).ok_or_else(|| bad("short entry"))? as usize;
        let nlen = rd16(zip, at + 28).ok_or_else(|| bad("short entry"))? as usize;
        let elen = rd16(zip, at + 30).ok_or_else(|| bad("short entry"))? as usize;
        let clen = rd16(zip, at + 32).ok_or_else(|| bad("short entry"))? as usize;
        let local = rd32(zip, at + 42).ok_or_else(|| bad("short entry"))? as usize;
        let ename = zip.get(at + 46..at + 46 + nlen).ok_or_else(|| bad("short name"))?;
        let ename = String::from_utf8_lossy(ename).into_owned();
        at += 46 + nlen + elen + clen;
        if ename != name {
            names.push(ename);
            continue;
        }
        if rd32(zip, local) != Some(0x0403_4b50) {
            return Err(bad("local header signature"));
        }
        let lnlen = rd16(zip, local + 26).ok_or_else(|| bad("short local header"))? as usize;
        let lelen = rd16(zip, local + 28).ok_or_else(|| bad("short local header"))? as usize;
        let start = local + 30 + lnlen + lelen;
        let comp = zip.get(start..start + csize).ok_or_else(|| bad("entry data past the end of the file"))?;
        let data = match method {
            0 => comp.to_vec(),
            8 => {
                // Deflate expands at most ~1032:1; a larger declared size is a corrupt header, and the
                // buffer grows with what actually inflates (never pre-sized from the header alone).
                if usize_ > csize.saturating_mul(1032).saturating_add(1024) {
                    return Err(bad(&format!("entry {name}: declared size {usize_} impossible for {csize} deflated bytes")));
                }
                let mut d = Vec::with_capacity(usize_.min(csize.saturating_mul(4)).min(1 << 26));
                DeflateDecoder::new(comp)
                    .take(usize_ as u64 + 1)
                    .read_to_end(&mut d)
                    .map_err(|e| bad(&format!("inflate: {e}")))?;
                d
            }
            m => return Err(bad(&format!("unsupported compression method {m}"))),
        };
        if data.len() != usize_ || crc32fast::hash(&data) != crc {
            return Err(bad(&format!("entry {name}: size or CRC mismatch")));
        }
        return Ok(data);
    }
    Err(Error::data(path, format!("no entry '{name}' in the archive (entries: {})", names.join(", "))))
}

/// Write `{'data': u16 array}` as a compressed `.npz`.
pub fn npz_u16(values: &[u16]) -> Result<Vec<u8>> {
    let mut raw = Vec::with_capacity(values.len() * 2);
    for v in values {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    zip_deflated(&[("data.npy", &npy_bytes("<u2", values.len(), &raw))])
}

/// Read the `data` u16 array of a `.npz` file.
pub fn read_npz_u16(path: &Path) -> Result<Vec<u16>> {
    let bytes = crate::util::files::read(path)?;
    let npy = zip_entry(path, &bytes, "data.npy")?;
    let (_, data) = parse_npy(path, &npy, "<u2", 2)?;
    Ok(data.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npz_roundtrip_and_header_alignment() {
        let v: Vec<u16> = (0..1000).map(|i| (i * 37 % 65536) as u16).collect();
        let z = npz_u16(&v).unwrap();
        let p = Path::new("t.npz");
        let npy = zip_entry(p, &z, "data.npy").unwrap();
        let hlen = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let (n, data) = parse_npy(p, &npy, "<u2", 2).unwrap();
        assert_eq!(n, 1000);
        let back: Vec<u16> = data.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
        assert_eq!(back, v);
        assert!(zip_entry(p, &z, "other.npy").unwrap_err().to_string().contains("data.npy"));
        let mut broken = z.clone();
        let mid = broken.len() / 3;
        broken[mid] ^= 0xff;
        assert!(zip_entry(p, &broken, "data.npy").is_err());
        assert!(parse_npy(p, &npy, "<f4", 4).is_err());
        // A declared length whose byte count overflows usize: an error, not an overflow panic.
        let huge = npy_bytes("<u2", usize::MAX, &[0, 0]);
        let e = parse_npy(p, &huge, "<u2", 2).unwrap_err().to_string();
        assert!(e.contains("t.npz") && e.contains("overflows"), "{e}");
    }

    /// Files NumPy 2.4 wrote itself (`testdata/make_npz.py`): deflated and stored archives read back
    /// the values; an int32 array is refused naming the file and the dtype.
    #[test]
    fn reads_what_numpy_writes() {
        let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src/util/testdata");
        let want: Vec<u16> = (0..18000u32).step_by(7).map(|v| (v + 4001) as u16).collect();
        for f in ["compressed_u16.npz", "stored_u16.npz"] {
            assert_eq!(read_npz_u16(&dir.join(f)).unwrap(), want, "{f}");
        }
        let e = read_npz_u16(&dir.join("int32.npz")).unwrap_err().to_string();
        assert!(e.contains("int32.npz") && e.contains("<i4"), "{e}");
    }
}
