//! Seeded mutation fuzzing of the Waymo TFRecord / Frame / range image / Objects parsers and the MCAP
//! reader and point-cloud decoders, on stable Rust (no cargo-fuzz).
//!
//! Inputs: the real files under `$GHOSTPOINT_SHARED` (skipped with a message when unset) plus a synthetic
//! Waymo segment with range images (always). Mutations: bit flips, random bytes, truncation at a random
//! offset, and hostile length fields written at the offsets where the formats keep lengths (TFRecord
//! length with a *valid* length CRC, MCAP record lengths, chunk record-lengths and uncompressed sizes,
//! string lengths), set to `u64::MAX`, `u32::MAX`, or just past the end of the file.
//!
//! Checked for every case: no panic (`catch_unwind`, reporting target, seed and mutation), no hang
//! (each case under 2 s), and no single allocation larger than `64 × input size + 2 MiB` (a tracking
//! global allocator; 64× is the decompression bound the readers enforce). The whole run stays within
//! a ~15 s budget split between the targets.
use ghostpoint::data::mcap::{self, decode::CloudKind, McapFile};
use ghostpoint::data::waymo::{self, range_image::Matrix, tfrecord, WaymoFrame};
use ghostpoint::util::rng::Rng;
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

struct Tracking;
static MAX_ALLOC: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        MAX_ALLOC.fetch_max(l.size(), Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        MAX_ALLOC.fetch_max(new, Ordering::Relaxed);
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static GLOBAL: Tracking = Tracking;

#[derive(Default)]
struct Report {
    cases: usize,
    errors: usize,
    failures: Vec<String>,
    max_ratio: f64,
    max_case: String,
    per_target: Vec<String>,
}

/// Mutate `clean`; `lengths` are offsets of length fields (with their width in bytes).
fn mutate(rng: &mut Rng, clean: &[u8], lengths: &[(usize, usize)]) -> (Vec<u8>, String) {
    let mut b = clean.to_vec();
    if b.is_empty() {
        return (b, "empty".into());
    }
    let n = b.len() as u64;
    match rng.below(6) {
        0 => {
            let k = 1 + rng.below(8);
            let mut what = Vec::new();
            for _ in 0..k {
                let (p, bit) = (rng.below(n) as usize, rng.below(8));
                b[p] ^= 1 << bit;
                what.push(format!("{p}:{bit}"));
            }
            (b, format!("bit flips {}", what.join(",")))
        }
        1 => {
            let p = rng.below(n) as usize;
            let v = rng.next_u64() as u8;
            b[p] = v;
            (b, format!("byte {p} = {v:#04x}"))
        }
        2 => {
            let len = rng.below(n) as usize;
            b.truncate(len);
            (b, format!("truncate to {len}"))
        }
        _ if !lengths.is_empty() => {
            let (p, w) = lengths[rng.below(lengths.len() as u64) as usize];
            let v: u64 = match rng.below(4) {
                0 => u64::MAX,
                1 => u32::MAX as u64,
                2 => n + 1 + rng.below(16),
                _ => n.saturating_sub(p as u64).saturating_sub(rng.below(64)),
            };
            let bytes = v.to_le_bytes();
            if p + w <= b.len() {
                b[p..p + w].copy_from_slice(&bytes[..w]);
            }
            (b, format!("length field at {p} ({w} bytes) = {v}"))
        }
        _ => {
            let p = rng.below(n.saturating_sub(8).max(1)) as usize;
            let end = (p + 8).min(b.len());
            b[p..end].copy_from_slice(&u64::MAX.to_le_bytes()[..end - p]);
            (b, format!("u64::MAX at {p}"))
        }
    }
}

/// What a target does with one input: `Err` carries the rejection message.
type Parse<'a> = &'a dyn Fn(&[u8]) -> Result<(), String>;

/// Run mutations of one input through `parse` within `budget`. When `names` is set, every rejection
/// must mention it (the file name) and where in the file (`byte`, `bytes` or `topic`).
fn fuzz(
    report: &mut Report,
    target: &str,
    clean: &[u8],
    lengths: &[(usize, usize)],
    budget: Duration,
    names: Option<&str>,
    parse: Parse,
) {
    let start = Instant::now();
    let (cases0, errors0) = (report.cases, report.errors);
    let mut seed = 0u64;
    while start.elapsed() < budget {
        seed += 1;
        let mut rng = Rng::derived(0x5eed, &[seed, target.len() as u64]);
        let (bytes, what) = mutate(&mut rng, clean, lengths);
        MAX_ALLOC.store(0, Ordering::Relaxed);
        let t = Instant::now();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| parse(&bytes)));
        let took = t.elapsed();
        let max = MAX_ALLOC.load(Ordering::Relaxed);
        let bound = 64 * bytes.len().max(clean.len()) + (2 << 20);
        report.cases += 1;
        // Relative to the input, floored at 4 KiB (below that, fixed decoder state dominates).
        let ratio = max as f64 / bytes.len().max(4096) as f64;
        if ratio > report.max_ratio {
            report.max_ratio = ratio;
            report.max_case = format!("{target} seed {seed} ({what}): {max} bytes for a {}-byte input", bytes.len());
        }
        match r {
            Err(_) => report.failures.push(format!("{target} seed {seed} ({what}): PANIC")),
            Ok(Ok(())) => {}
            Ok(Err(msg)) => {
                report.errors += 1;
                if let Some(n) = names {
                    if !msg.contains(n) || !(msg.contains("byte") || msg.contains("topic") || msg.contains("bytes")) {
                        report.failures.push(format!("{target} seed {seed} ({what}): error does not say where: {msg}"));
                    }
                }
            }
        }
        if took > Duration::from_secs(2) {
            report.failures.push(format!("{target} seed {seed} ({what}): took {took:?}"));
        }
        if max > bound {
            report.failures.push(format!("{target} seed {seed} ({what}): allocated {max} bytes in one block (bound {bound})"));
        }
    }
    report.per_target.push(format!("{target}: {} cases, {} rejected", report.cases - cases0, report.errors - errors0));
}

fn shared() -> Option<PathBuf> {
    std::env::var_os("GHOSTPOINT_SHARED").map(|s| PathBuf::from(s).join("data/real"))
}

/// Offsets of the TFRecord length fields (8 bytes) of a clean file.
fn tfrecord_lengths(bytes: &[u8]) -> Vec<(usize, usize)> {
    tfrecord::read_all_from_bytes(Path::new("x"), bytes)
        .map(|v| v.iter().map(|r| (r.pos.offset as usize, 8)).collect())
        .unwrap_or_default()
}

/// TFRecord bytes with a hostile length whose length CRC is valid (so the bounds check is what stops it).
fn hostile_tfrecord(clean: &[u8], len: u64) -> Vec<u8> {
    let mut b = clean.to_vec();
    b[..8].copy_from_slice(&len.to_le_bytes());
    let crc = tfrecord::masked_crc32c(&b[..8]);
    b[8..12].copy_from_slice(&crc.to_le_bytes());
    b
}

fn parse_tfrecord(bytes: &[u8]) -> Result<(), String> {
    let p = Path::new("fuzz.tfrecord");
    for r in tfrecord::read_all_from_bytes(p, bytes).map_err(|e| e.to_string())? {
        WaymoFrame::decode(&r.payload, p, r.pos.offset, true).map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn parse_frame(bytes: &[u8]) -> Result<(), String> {
    WaymoFrame::decode(bytes, Path::new("fuzz.tfrecord"), 0, true)
        .map(|f| drop(f.to_scan(Default::default())))
        .map_err(|e| e.to_string())
}

/// Offsets of the MCAP record length fields (top level, and inside chunks: records length, size).
fn mcap_lengths(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    if bytes.len() < 16 {
        return v;
    }
    for (off, op, body) in mcap::records::Records::new(&bytes[8..]).flatten() {
        let at = 8 + off;
        v.push((at + 1, 8));
        if op == mcap::records::op::CHUNK && body.len() > 32 {
            v.push((at + 9 + 16, 8)); // uncompressed size
            let clen = u32::from_le_bytes([body[28], body[29], body[30], body[31]]) as usize;
            v.push((at + 9 + 32 + clen, 8)); // records length
            v.push((at + 9 + 28, 4)); // compression string length
        }
        if (op == mcap::records::op::SCHEMA || op == mcap::records::op::CHANNEL) && body.len() > 6 {
            v.push((at + 9 + 2 + if op == mcap::records::op::CHANNEL { 2 } else { 0 }, 4));
            // first string
        }
    }
    v
}

/// Open, list, read every message and decode every cloud; `clouds`: the clean file has a point-cloud topic.
fn parse_mcap(dir: &Path, bytes: &[u8], clouds: bool) -> Result<(), String> {
    let p = dir.join("fuzz.mcap");
    std::fs::write(&p, bytes).map_err(|e| format!("fuzz.mcap: byte 0: cannot write: {e}"))?;
    let f = McapFile::open(&p).map_err(|e| e.to_string())?;
    let _ = f.topics();
    for (ch, msgs) in &f.messages {
        let c = f.channels.get(ch).ok_or("fuzz.mcap: byte 0: message of unknown channel")?;
        for (i, m) in msgs.iter().enumerate() {
            let data = f.read_message(m).map_err(|e| e.to_string())?;
            if let Some(k) = CloudKind::of(c) {
                mcap::decode::decode_cloud(&f, c, k, i, &data).map_err(|e| e.to_string())?;
            }
        }
    }
    match mcap::decode::point_cloud_channel(&f, None) {
        Err(e) if clouds => Err(e.to_string()),
        _ => Ok(()),
    }
}

#[test]
fn fuzz_all_parsers() {
    let mut report = Report::default();
    let dir = std::env::temp_dir().join(format!("gp-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let per = Duration::from_millis(1200);

    // Waymo: a synthetic segment with range images (always available).
    let frame = prost::Message::encode_to_vec(&waymo::synthetic::synthetic_frame("fuzz", 1, 0.0, 120));
    let seg = tfrecord::encode_record(&frame);
    assert_eq!(parse_tfrecord(&seg), Ok(()), "clean synthetic segment must parse");
    assert!(parse_tfrecord(&hostile_tfrecord(&seg, u64::MAX - 3))
        .unwrap_err()
        .contains("fuzz.tfrecord: tfrecord record at byte 0"));
    fuzz(&mut report, "synthetic tfrecord", &seg, &tfrecord_lengths(&seg), per, Some("fuzz.tfrecord"), &parse_tfrecord);
    fuzz(&mut report, "synthetic frame payload", &frame, &[], per, Some("fuzz.tfrecord"), &parse_frame);
    // MatrixFloat behind zlib: mutate the decompressed matrix, recompress, decode and convert.
    let mut ri = Matrix::zeros(16, 64, 4);
    for (i, v) in ri.data.iter_mut().enumerate() {
        *v = (i % 97) as f32 * 0.5;
    }
    let raw = prost::Message::encode_to_vec(&waymo::proto::MatrixFloat {
        data: ri.data.clone(),
        shape: Some(waymo::proto::MatrixShape { dims: vec![16, 64, 4] }),
    });
    let geom = waymo::range_image::LaserGeometry {
        extrinsic: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
        inclinations: (0..16).map(|i| 0.1 - 0.02 * i as f64).collect(),
    };
    fuzz(&mut report, "range image matrix", &raw, &[], per, None, &|b| {
        let mut enc = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
        let _ = std::io::Write::write_all(&mut enc, b);
        let z = enc.finish().unwrap_or_default();
        let m = Matrix::from_compressed(&z, 4, Path::new("fuzz"), "ri").map_err(|e| e.to_string())?;
        waymo::range_image::range_image_to_points(&m, &geom, None, 1, 0, &mut Vec::new(), Path::new("fuzz"))
            .map(drop)
            .map_err(|e| e.to_string())
    });

    match shared() {
        None => eprintln!("skipping real-file fuzzing: GHOSTPOINT_SHARED unset"),
        Some(root) => {
            let val = std::fs::read(root.join("waymo/mmdet3d_tests/waymo_format/validation/val.tfrecord")).unwrap();
            assert_eq!(parse_tfrecord(&val), Ok(()));
            for len in [u64::MAX, u32::MAX as u64, val.len() as u64 - 15, val.len() as u64] {
                let e = parse_tfrecord(&hostile_tfrecord(&val, len)).unwrap_err();
                assert!(e.contains("byte 0") && e.contains("truncated"), "hostile length {len}: {e}");
            }
            fuzz(&mut report, "val.tfrecord", &val, &tfrecord_lengths(&val), per, Some("fuzz.tfrecord"), &parse_tfrecord);
            fuzz(&mut report, "val.tfrecord payload", &val[12..val.len() - 4], &[], per, Some("fuzz.tfrecord"), &parse_frame);
            let gt = std::fs::read(root.join("waymo/mmdet3d_tests/waymo_format/gt.bin")).unwrap();
            fuzz(&mut report, "gt.bin", &gt, &[], Duration::from_millis(500), None, &|b| {
                prost::Message::decode(b)
                    .map(|o: waymo::proto::Objects| drop(waymo::objects::summarize(&o)))
                    .map_err(|e| e.to_string())
            });
            for name in [
                "mcap/generated/nuscenes_demo_LIDAR_TOP_ros2_PointCloud2_zstd.mcap",
                "mcap/generated/nuscenes_demo_LIDAR_TOP_foxglove_PointCloud_protobuf_lz4.mcap",
                "mcap/rosbag2_tests/rosbag2_cpp/test/rosbag2_cpp/bags/topics_and_services.mcap",
                "mcap/rosbag2_tests/rosbag2_py/test/resources/mcap/talker/talker.mcap",
            ] {
                let clean = std::fs::read(root.join(name)).unwrap();
                let lengths = mcap_lengths(&clean);
                assert!(lengths.len() > 5, "{name}: records found");
                let short = name.rsplit('/').next().unwrap_or(name);
                let clouds = name.contains("generated");
                assert_eq!(parse_mcap(&dir, &clean, clouds), Ok(()), "{name}");
                fuzz(&mut report, short, &clean, &lengths, per, Some("fuzz.mcap"), &|b| parse_mcap(&dir, b, clouds));
                // The point-cloud decoders directly on mutated message bytes (bypassing chunk CRCs).
                let f = McapFile::open(root.join(name)).unwrap();
                if let Ok((c, kind)) = mcap::decode::point_cloud_channel(&f, None) {
                    let msg = f.read_message(&f.messages[&c.id][0]).unwrap();
                    fuzz(&mut report, &format!("{short} message"), &msg, &[], per, None, &|b| kind.decode(b).map(drop));
                }
            }
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
    eprintln!(
        "fuzz: {} cases, {} rejected with an error, {} failures; largest single allocation {:.1}x max(input, 4 KiB) ({})",
        report.cases,
        report.errors,
        report.failures.len(),
        report.max_ratio,
        report.max_case
    );
    for t in &report.per_target {
        eprintln!("  {t}");
    }
    assert!(report.failures.is_empty(), "{} failures:\n{}", report.failures.len(), report.failures.join("\n"));
    assert!(report.cases > 100 && report.errors > 0);
}

/// Decode throughput (points/s) of each format; `cargo test --release --test fuzz_formats -- --ignored
/// --nocapture`. Range images: a synthetic frame at Waymo's TOP size (64 × 2650, two returns, pixel
/// poses) plus a FRONT laser, full decode (protobuf, zlib, geometry) and the geometry alone.
/// PointCloud2 and foxglove.PointCloud: the real nuScenes sweep messages (34,688 points) when
/// `GHOSTPOINT_SHARED` is set, decoded from the message bytes (CDR / protobuf parse + point unpacking).
#[test]
#[ignore]
fn decode_throughput() {
    let time = |name: &str, points: usize, f: &mut dyn FnMut()| {
        f();
        let (mut n, t) = (0usize, Instant::now());
        while t.elapsed() < Duration::from_secs(2) {
            f();
            n += 1;
        }
        let s = t.elapsed().as_secs_f64();
        eprintln!("{name}: {points} points x {n} in {s:.2} s = {:.1} M points/s", (points * n) as f64 / s / 1e6);
    };
    let frame = prost::Message::encode_to_vec(&waymo::synthetic::synthetic_frame("bench", 1, 0.0, 2650));
    let p = Path::new("bench");
    let n = WaymoFrame::decode(&frame, p, 0, true).unwrap().points.len();
    time("waymo frame (protobuf + zlib + range images)", n, &mut || {
        std::hint::black_box(WaymoFrame::decode(&frame, p, 0, true).unwrap());
    });
    let f = waymo::synthetic::synthetic_frame("bench", 1, 0.0, 2650);
    let ri = f.lasers[0].ri_return1.as_ref().and_then(|r| r.range_image_compressed.as_ref()).unwrap();
    let m = Matrix::from_compressed(ri, 4, p, "ri").unwrap();
    let poses = f.lasers[0].ri_return1.as_ref().and_then(|r| r.range_image_pose_compressed.as_ref()).unwrap();
    let poses = Matrix::from_compressed(poses, 6, p, "pose").unwrap();
    let wf = WaymoFrame::decode(&frame, p, 0, false).unwrap();
    let incl: Vec<f64> = wf.lasers[0].beam_inclinations.iter().rev().copied().collect();
    let geom = waymo::range_image::LaserGeometry { extrinsic: wf.lasers[0].extrinsic, inclinations: incl };
    let pp = waymo::range_image::PixelPoses { poses: &poses, frame_pose: &wf.pose };
    let mut out = Vec::new();
    let n = waymo::range_image::range_image_to_points(&m, &geom, Some(&pp), 1, 0, &mut out, p).unwrap();
    time("waymo TOP range image -> points (pixel poses)", n, &mut || {
        out.clear();
        waymo::range_image::range_image_to_points(&m, &geom, Some(&pp), 1, 0, &mut out, p).unwrap();
    });
    let n = waymo::range_image::range_image_to_points(&m, &geom, None, 1, 0, &mut out, p).unwrap();
    time("waymo TOP range image -> points (no pixel poses)", n, &mut || {
        out.clear();
        waymo::range_image::range_image_to_points(&m, &geom, None, 1, 0, &mut out, p).unwrap();
    });
    let Some(root) = shared() else {
        eprintln!("skipping MCAP throughput: GHOSTPOINT_SHARED unset");
        return;
    };
    for name in
        ["nuscenes_demo_LIDAR_TOP_ros2_PointCloud2_zstd.mcap", "nuscenes_demo_LIDAR_TOP_foxglove_PointCloud_protobuf_lz4.mcap"]
    {
        let f = McapFile::open(root.join("mcap/generated").join(name)).unwrap();
        let (c, kind) = mcap::decode::point_cloud_channel(&f, None).unwrap();
        let msg = f.read_message(&f.messages[&c.id][0]).unwrap();
        let n = kind.decode(&msg).unwrap().points.len();
        time(&format!("{name} message decode"), n, &mut || {
            std::hint::black_box(kind.decode(&msg).unwrap());
        });
        let m = f.messages[&c.id][0];
        time(&format!("{name} read (chunk decompress) + decode"), n, &mut || {
            let f2 = McapFile::open(f.path()).unwrap();
            std::hint::black_box(kind.decode(&f2.read_message(&m).unwrap()).unwrap());
        });
    }
}
