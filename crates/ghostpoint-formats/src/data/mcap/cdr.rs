//! OMG CDR (XCDR1) decoding as ROS 2 serializes messages (`cdr` message encoding in MCAP).
//!
//! A payload opens with a 4-byte encapsulation header: representation identifier (big-endian u16:
//! `0x0000` CDR big endian, `0x0001` CDR little endian) and 2 option bytes. Every primitive of size n
//! is aligned to a multiple of n *relative to the end of that header* (8-byte types to 8). A `string`
//! is a u32 length that counts the terminating NUL, then the bytes; a `sequence<T>` is a u32 element
//! count, then the elements; `bool` is one byte.
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// Start after checking the encapsulation header.
    pub fn new(data: &'a [u8]) -> Result<Self, String> {
        if data.len() < 4 {
            return Err(format!("CDR payload of {} bytes has no 4-byte encapsulation header", data.len()));
        }
        let little = match [data[0], data[1]] {
            [0x00, 0x00] => false,
            [0x00, 0x01] => true,
            id => {
                return Err(format!(
                    "unsupported CDR representation {:#06x} (only plain CDR 0x0000/0x0001)",
                    u16::from_be_bytes(id)
                ))
            }
        };
        Ok(CdrReader { buf: &data[4..], pos: 0, little })
    }

    pub fn is_little_endian(&self) -> bool {
        self.little
    }
    /// Bytes consumed after the header.
    pub fn position(&self) -> usize {
        self.pos
    }

    fn align(&mut self, n: usize) {
        let r = self.pos % n;
        if r != 0 {
            self.pos += n - r;
        }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let left = self.buf.len().saturating_sub(self.pos);
        if n > left {
            return Err(format!("CDR {what}: needs {n} bytes at payload offset {}, {left} left", self.pos + 4));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn prim<const N: usize>(&mut self, what: &str) -> Result<[u8; N], String> {
        self.align(N);
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        if !self.little {
            a.reverse();
        }
        Ok(a)
    }

    pub fn u8(&mut self, what: &str) -> Result<u8, String> {
        Ok(self.take(1, what)?[0])
    }
    pub fn bool(&mut self, what: &str) -> Result<bool, String> {
        Ok(self.u8(what)? != 0)
    }
    pub fn u32(&mut self, what: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.prim::<4>(what)?))
    }
    pub fn i32(&mut self, what: &str) -> Result<i32, String> {
        Ok(i32::from_le_bytes(self.prim::<4>(what)?))
    }
    pub fn f64(&mut self, what: &str) -> Result<f64, String> {
        Ok(f64::from_le_bytes(self.prim::<8>(what)?))
    }
    pub fn string(&mut self, what: &str) -> Result<String, String> {
        let n = self.u32(what)? as usize;
        let b = self.take(n, what)?;
        let b = b.strip_suffix(&[0]).unwrap_or(b);
        String::from_utf8(b.to_vec()).map_err(|_| format!("CDR {what}: not UTF-8"))
    }
    /// A sequence length, checked against the bytes left assuming at least `min_elem` bytes an element.
    pub fn seq_len(&mut self, min_elem: usize, what: &str) -> Result<usize, String> {
        let n = self.u32(what)? as usize;
        let left = self.buf.len().saturating_sub(self.pos);
        if n.saturating_mul(min_elem.max(1)) > left {
            return Err(format!("CDR {what}: {n} elements cannot fit in the {left} bytes left"));
        }
        Ok(n)
    }
    /// `sequence<uint8>` borrowed from the payload.
    pub fn byte_seq(&mut self, what: &str) -> Result<&'a [u8], String> {
        let n = self.seq_len(1, what)?;
        self.take(n, what)
    }
}

/// `builtin_interfaces/Time` in nanoseconds.
pub fn read_time(r: &mut CdrReader, what: &str) -> Result<i64, String> {
    let sec = r.i32(what)?;
    let nsec = r.u32(what)?;
    Ok(sec as i64 * 1_000_000_000 + nsec as i64)
}

/// Little-endian CDR writer (used to build test payloads and TF messages).
#[derive(Default)]
pub struct CdrWriter {
    pub buf: Vec<u8>,
}

impl CdrWriter {
    pub fn new() -> Self {
        CdrWriter { buf: vec![0x00, 0x01, 0x00, 0x00] }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_the_header_and_both_orders_read() {
        // LE: u8 1, then u32 at aligned offset 4 (payload), then f64 at 8.
        let mut le = vec![0, 1, 0, 0, 7, 0, 0, 0];
        le.extend(5u32.to_le_bytes());
        le.extend(2.5f64.to_le_bytes());
        let mut r = CdrReader::new(&le).unwrap();
        assert_eq!((r.u8("a").unwrap(), r.u32("b").unwrap(), r.f64("c").unwrap()), (7, 5, 2.5));
        let mut be = vec![0, 0, 0, 0, 7, 0, 0, 0];
        be.extend(5u32.to_be_bytes());
        be.extend(2.5f64.to_be_bytes());
        let mut r = CdrReader::new(&be).unwrap();
        assert_eq!((r.u8("a").unwrap(), r.u32("b").unwrap(), r.f64("c").unwrap()), (7, 5, 2.5));
        assert!(CdrReader::new(&[0, 7, 0, 0]).is_err());
        let mut w = CdrWriter::new();
        w.string("abc");
        w.u32(u32::MAX); // hostile sequence length
        let mut r = CdrReader::new(&w.buf).unwrap();
        assert_eq!(r.string("s").unwrap(), "abc");
        assert!(r.seq_len(1, "seq").unwrap_err().contains("cannot fit"));
    }
}
