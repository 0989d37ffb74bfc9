//! Bounded parsing of the MCAP records the reader needs (MCAP spec, format version 0).
//!
//! Framing: the file starts and ends with the 8-byte magic `0x89 M C A P 0 \r \n`; in between is a
//! sequence of records `opcode: u8, length: u64 LE, body: [length]`. Inside bodies integers are little
//! endian, a `String` is `u32 length + UTF-8`, `Bytes` is `u32` (schema data) or `u64` (chunk records)
//! length + bytes, a `Map`/`Array` is `u32 byte length + entries`. Message data runs to the end of the
//! body. The footer (opcode 0x02, 20-byte body: summary_start, summary_offset_start, summary_crc) sits
//! right before the end magic. Chunks hold records compressed with `""` (none), `"zstd"` or `"lz4"` (LZ4
//! frame format), with the CRC32 of the uncompressed records (0 = not computed).
//!
//! Why not hand bodies to the `mcap` crate's `parse_record`: its binrw strings call `reserve_exact` with
//! the declared (up to 4 GiB) length before reading, and its in-memory index helpers add offsets
//! unchecked. Every length here is checked against the bytes actually present before anything is
//! allocated; a decompressed chunk may be at most [`MAX_EXPANSION`] × its compressed size.
use std::collections::BTreeMap;

pub const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', 0x30, b'\r', b'\n'];

pub mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const DATA_END: u8 = 0x0F;
}

/// Footer record plus end magic.
pub const FOOTER_AND_MAGIC: u64 = 1 + 8 + 20 + 8;
/// Largest accepted ratio of a chunk's uncompressed to compressed size (point clouds compress < 5×).
pub const MAX_EXPANSION: u64 = 64;

/// A little-endian reader over one record body; every read is bounds-checked.
pub struct Body<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Body<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Body { buf, pos: 0 }
    }
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let left = self.buf.len() - self.pos;
        if n > left {
            return Err(format!("{what}: needs {n} bytes at body offset {}, {left} left", self.pos));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    pub fn u16(&mut self, what: &str) -> Result<u16, String> {
        let b = self.take(2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    pub fn u32(&mut self, what: &str) -> Result<u32, String> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    pub fn u64(&mut self, what: &str) -> Result<u64, String> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    pub fn string(&mut self, what: &str) -> Result<String, String> {
        let n = self.u32(what)? as usize;
        let b = self.take(n, what)?;
        String::from_utf8(b.to_vec()).map_err(|_| format!("{what}: not UTF-8"))
    }
    pub fn bytes32(&mut self, what: &str) -> Result<&'a [u8], String> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }
    pub fn bytes64(&mut self, what: &str) -> Result<&'a [u8], String> {
        let n = self.u64(what)?;
        let n = usize::try_from(n).map_err(|_| format!("{what}: length {n} too large"))?;
        self.take(n, what)
    }
    pub fn rest(&mut self) -> &'a [u8] {
        let s = &self.buf[self.pos..];
        self.pos = self.buf.len();
        s
    }
    /// A `Map`/`Array`: `u32` byte length, then a sub-body.
    pub fn sub(&mut self, what: &str) -> Result<Body<'a>, String> {
        let n = self.u32(what)? as usize;
        Ok(Body::new(self.take(n, what)?))
    }
    pub fn is_empty(&self) -> bool {
        self.pos >= self.buf.len()
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaRec {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelRec {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageRec<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkRec<'a> {
    pub message_start_time: u64,
    pub message_end_time: u64,
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: String,
    pub records: &'a [u8],
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkIndexRec {
    pub chunk_start_offset: u64,
    pub chunk_length: u64,
    pub message_index_offsets: Vec<(u16, u64)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footer {
    pub summary_start: u64,
    pub summary_offset_start: u64,
}

pub fn schema(b: &[u8]) -> Result<SchemaRec, String> {
    let mut r = Body::new(b);
    Ok(SchemaRec {
        id: r.u16("schema id")?,
        name: r.string("schema name")?,
        encoding: r.string("schema encoding")?,
        data: r.bytes32("schema data")?.to_vec(),
    })
}

pub fn channel(b: &[u8]) -> Result<ChannelRec, String> {
    let mut r = Body::new(b);
    let id = r.u16("channel id")?;
    let schema_id = r.u16("channel schema id")?;
    let topic = r.string("channel topic")?;
    let message_encoding = r.string("channel message encoding")?;
    let mut m = r.sub("channel metadata")?;
    let mut metadata = BTreeMap::new();
    while !m.is_empty() {
        let k = m.string("metadata key")?;
        let v = m.string("metadata value")?;
        metadata.insert(k, v);
    }
    Ok(ChannelRec { id, schema_id, topic, message_encoding, metadata })
}

pub fn message(b: &[u8]) -> Result<MessageRec<'_>, String> {
    let mut r = Body::new(b);
    Ok(MessageRec {
        channel_id: r.u16("message channel id")?,
        sequence: r.u32("message sequence")?,
        log_time: r.u64("message log time")?,
        publish_time: r.u64("message publish time")?,
        data: r.rest(),
    })
}

pub fn chunk(b: &[u8]) -> Result<ChunkRec<'_>, String> {
    let mut r = Body::new(b);
    Ok(ChunkRec {
        message_start_time: r.u64("chunk start time")?,
        message_end_time: r.u64("chunk end time")?,
        uncompressed_size: r.u64("chunk uncompressed size")?,
        uncompressed_crc: r.u32("chunk uncompressed crc")?,
        compression: r.string("chunk compression")?,
        records: r.bytes64("chunk records")?,
    })
}

pub fn chunk_index(b: &[u8]) -> Result<ChunkIndexRec, String> {
    let mut r = Body::new(b);
    let _start = r.u64("chunk index start time")?;
    let _end = r.u64("chunk index end time")?;
    let chunk_start_offset = r.u64("chunk start offset")?;
    let chunk_length = r.u64("chunk length")?;
    let mut m = r.sub("message index offsets")?;
    let mut message_index_offsets = Vec::new();
    while !m.is_empty() {
        message_index_offsets.push((m.u16("message index channel")?, m.u64("message index offset")?));
    }
    Ok(ChunkIndexRec { chunk_start_offset, chunk_length, message_index_offsets })
}

/// Message index: channel and `(log_time, offset in the uncompressed chunk)` entries.
pub fn message_index(b: &[u8]) -> Result<(u16, Vec<(u64, u64)>), String> {
    let mut r = Body::new(b);
    let ch = r.u16("message index channel")?;
    let mut a = r.sub("message index entries")?;
    let mut v = Vec::new();
    while !a.is_empty() {
        v.push((a.u64("entry log time")?, a.u64("entry offset")?));
    }
    Ok((ch, v))
}

/// Statistics: total message count.
pub fn statistics_message_count(b: &[u8]) -> Result<u64, String> {
    Body::new(b).u64("statistics message count")
}

pub fn footer(b: &[u8]) -> Result<Footer, String> {
    let mut r = Body::new(b);
    Ok(Footer { summary_start: r.u64("footer summary start")?, summary_offset_start: r.u64("footer summary offset start")? })
}

/// Records of an in-memory byte run (a decompressed chunk, a summary section): `(offset, opcode, body)`.
pub struct Records<'a> {
    buf: &'a [u8],
    pos: usize,
    failed: bool,
}

impl<'a> Records<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Records { buf, pos: 0, failed: false }
    }
}

impl<'a> Iterator for Records<'a> {
    type Item = Result<(usize, u8, &'a [u8]), String>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed || self.pos >= self.buf.len() {
            return None;
        }
        let at = self.pos;
        let left = self.buf.len() - at;
        if left < 9 {
            self.failed = true;
            return Some(Err(format!("record at offset {at}: {left} bytes left, a record header needs 9")));
        }
        let op = self.buf[at];
        let mut l = [0u8; 8];
        l.copy_from_slice(&self.buf[at + 1..at + 9]);
        let len = u64::from_le_bytes(l);
        if len > (left - 9) as u64 {
            self.failed = true;
            return Some(Err(format!(
                "record at offset {at} (opcode {op:#04x}): length {len} exceeds the {} bytes left",
                left - 9
            )));
        }
        let end = at + 9 + len as usize;
        self.pos = end;
        Some(Ok((at, op, &self.buf[at + 9..end])))
    }
}

/// Decompress a chunk's records, checking the declared size (bounded by [`MAX_EXPANSION`]) and CRC.
pub fn decompress(c: &ChunkRec) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let compressed = c.records.len() as u64;
    let cap = compressed.saturating_mul(MAX_EXPANSION).saturating_add(1 << 20);
    if c.uncompressed_size > cap {
        return Err(format!(
            "chunk declares {} uncompressed bytes for {compressed} compressed (more than {MAX_EXPANSION}x)",
            c.uncompressed_size
        ));
    }
    let want = c.uncompressed_size;
    let mut out = Vec::with_capacity(want as usize);
    let res = match c.compression.as_str() {
        "" => {
            out.extend_from_slice(c.records);
            Ok(())
        }
        "zstd" => zstd::stream::read::Decoder::new(c.records).and_then(|d| d.take(want + 1).read_to_end(&mut out).map(|_| ())),
        "lz4" => lz4_flex::frame::FrameDecoder::new(c.records).take(want + 1).read_to_end(&mut out).map(|_| ()),
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
    res.map_err(|e| format!("{} decompression failed: {e}", c.compression))?;
    if out.len() as u64 != want {
        return Err(format!("chunk decompressed to {} bytes, header says {want}", out.len()));
    }
    if c.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&out);
        if crc != c.uncompressed_crc {
            return Err(format!("chunk CRC mismatch (stored {:#010x}, computed {crc:#010x})", c.uncompressed_crc));
        }
    }
    Ok(out)
}
