//! ROS 2 `sensor_msgs/msg/PointCloud2` in CDR:
//! `Header { stamp { int32 sec, uint32 nanosec }, string frame_id }, uint32 height, uint32 width,
//! PointField[] fields { string name, uint32 offset, uint8 datatype, uint32 count }, bool is_bigendian,
//! uint32 point_step, uint32 row_step, uint8[] data, bool is_dense`.
//! Both the CDR byte order (encapsulation header) and the point-data byte order (`is_bigendian`) are
//! honoured independently.
use crate::data::mcap::cdr::{self, CdrReader, CdrWriter};
use crate::data::mcap::cloud::{self, Cloud, Field, Layout, NumKind};

#[derive(Debug, Clone, PartialEq)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

/// A decoded `PointCloud2`; `data` borrows the message.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud2<'a> {
    pub stamp_ns: i64,
    pub frame_id: String,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: &'a [u8],
    pub is_dense: bool,
}

pub fn parse(msg: &[u8]) -> Result<PointCloud2<'_>, String> {
    let mut r = CdrReader::new(msg)?;
    let stamp_ns = cdr::read_time(&mut r, "header.stamp")?;
    let frame_id = r.string("header.frame_id")?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    // A PointField takes at least 4 (name length) + 4 + 1 + 4 bytes.
    let n = r.seq_len(13, "fields")?;
    let mut fields = Vec::with_capacity(n);
    for _ in 0..n {
        fields.push(PointField {
            name: r.string("field name")?,
            offset: r.u32("field offset")?,
            datatype: r.u8("field datatype")?,
            count: r.u32("field count")?,
        });
    }
    let is_bigendian = r.bool("is_bigendian")?;
    let point_step = r.u32("point_step")?;
    let row_step = r.u32("row_step")?;
    let data = r.byte_seq("data")?;
    let is_dense = r.bool("is_dense")?;
    Ok(PointCloud2 { stamp_ns, frame_id, height, width, fields, is_bigendian, point_step, row_step, data, is_dense })
}

impl PointCloud2<'_> {
    pub fn layout(&self) -> Result<Layout, String> {
        let mut fields = Vec::with_capacity(self.fields.len());
        for f in &self.fields {
            let kind =
                NumKind::from_ros(f.datatype).ok_or_else(|| format!("field {:?}: unknown datatype {}", f.name, f.datatype))?;
            fields.push(Field { name: f.name.clone(), offset: f.offset, kind });
        }
        Ok(Layout {
            fields,
            point_step: self.point_step,
            width: self.width,
            height: self.height,
            row_step: self.row_step,
            big_endian: self.is_bigendian,
        })
    }

    pub fn to_cloud(&self) -> Result<Cloud, String> {
        let mut c = cloud::decode(&self.layout()?, self.data)?;
        c.frame_id = self.frame_id.clone();
        c.stamp_ns = self.stamp_ns;
        Ok(c)
    }
}

/// Decode a CDR `PointCloud2` message into points.
pub fn decode(msg: &[u8]) -> Result<Cloud, String> {
    parse(msg)?.to_cloud()
}

/// Serialize a little-endian CDR `PointCloud2` (for tests and benchmarks).
pub fn encode(pc: &PointCloud2) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.i32(pc.stamp_ns.div_euclid(1_000_000_000) as i32);
    w.u32(pc.stamp_ns.rem_euclid(1_000_000_000) as u32);
    w.string(&pc.frame_id);
    w.u32(pc.height);
    w.u32(pc.width);
    w.u32(pc.fields.len() as u32);
    for f in &pc.fields {
        w.string(&f.name);
        w.u32(f.offset);
        w.u8(f.datatype);
        w.u32(f.count);
    }
    w.u8(pc.is_bigendian as u8);
    w.u32(pc.point_step);
    w.u32(pc.row_step);
    w.bytes(pc.data);
    w.u8(pc.is_dense as u8);
    w.buf
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(name: &str, offset: u32, datatype: u8) -> PointField {
        PointField { name: name.into(), offset, datatype, count: 1 }
    }

    #[test]
    fn round_trip_and_big_endian_cdr() {
        let mut data = Vec::new();
        for p in [[1.0f32, 2.0, 3.0, 100.0], [f32::NAN, 0.0, 0.0, 0.0], [-4.0, 5.5, 0.0, 255.0]] {
            for v in p {
                data.extend(v.to_le_bytes());
            }
        }
        let pc = PointCloud2 {
            stamp_ns: 1_532_402_927_647_951_000,
            frame_id: "lidar".into(),
            height: 1,
            width: 3,
            fields: vec![field("x", 0, 7), field("y", 4, 7), field("z", 8, 7), field("i", 12, 7)],
            is_bigendian: false,
            point_step: 16,
            row_step: 48,
            data: &data,
            is_dense: false,
        };
        let bytes = encode(&pc);
        assert_eq!(parse(&bytes).unwrap(), pc);
        let c = decode(&bytes).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0, 100.0 / 255.0, 0.0], [-4.0, 5.5, 0.0, 1.0, 0.0]]);
        assert_eq!((c.skipped_non_finite, c.stamp_ns, c.frame_id.as_str()), (1, pc.stamp_ns, "lidar"));

        // The same message hand-serialised as big-endian CDR (header 0x0000).
        let mut be = vec![0u8, 0, 0, 0];
        let pad = |b: &mut Vec<u8>, n: usize| {
            while !(b.len() - 4).is_multiple_of(n) {
                b.push(0)
            }
        };
        let u32be = |b: &mut Vec<u8>, v: u32| {
            pad(b, 4);
            b.extend(v.to_be_bytes())
        };
        let strbe = |b: &mut Vec<u8>, s: &str| {
            u32be(b, s.len() as u32 + 1);
            b.extend(s.as_bytes());
            b.push(0);
        };
        u32be(&mut be, 1_532_402_927);
        u32be(&mut be, 647_951_000);
        strbe(&mut be, "lidar");
        u32be(&mut be, 1);
        u32be(&mut be, 3);
        u32be(&mut be, 4);
        for f in &pc.fields {
            strbe(&mut be, &f.name);
            u32be(&mut be, f.offset);
            be.push(f.datatype);
            u32be(&mut be, 1);
        }
        be.push(0);
        u32be(&mut be, 16);
        u32be(&mut be, 48);
        u32be(&mut be, data.len() as u32);
        be.extend(&data);
        be.push(0);
        assert_eq!(parse(&be).unwrap(), pc);

        assert!(decode(&bytes[..bytes.len() - 10]).is_err());
        let mut bad = pc.clone();
        bad.fields[3].datatype = 9;
        assert!(decode(&encode(&bad)).unwrap_err().contains("unknown datatype 9"));
    }
}
