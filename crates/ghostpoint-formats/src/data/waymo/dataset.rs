//! A dataset view over a folder of Waymo v1 segments: every `*.tfrecord` file is one segment, one record
//! per frame, frames in time order. The index of `(file, byte offset)` per frame is built by scanning the
//! TFRecord framing only (12 bytes a record); a frame is decoded when it is loaded.
//!
//! Options: multi-sweep (the keyframe plus the `sweeps − 1` previous frames of the same segment, merged
//! into the keyframe's vehicle frame through the poses, Δt in seconds), the 20 % training subset (every
//! 5th frame, as in the Waymo-20% protocol; `every = 5`), and whether `TYPE_SIGN` is a label.
use crate::data::loader::OnBadScan;
use crate::data::scan::Scan;
use crate::data::source::ScanSource;
use crate::data::waymo::frame::{merge_sweeps, WaymoClasses, WaymoFrame};
use crate::data::waymo::tfrecord::{self, RecordPos};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WaymoOptions {
    /// Frames merged into one scan (1 = single sweep).
    pub sweeps: usize,
    /// Keep every `every`-th frame of each segment (1 = all, 5 = the 20 % subset).
    pub every: usize,
    pub classes: WaymoClasses,
    /// `error` (default): a segment with an unreadable record header (cut off, corrupted framing) fails
    /// the open, naming it. `skip`: its readable records are kept and the lost rest becomes one more
    /// scan whose load fails with that error, so the loader lists it under `on_bad_scan: skip`. Set by
    /// the caller's `loader.on_bad_scan`, not a dataset key.
    #[serde(skip)]
    pub on_bad_scan: OnBadScan,
}

impl Default for WaymoOptions {
    fn default() -> Self {
        WaymoOptions { sweeps: 1, every: 1, classes: WaymoClasses::default(), on_bad_scan: OnBadScan::Error }
    }
}

/// One segment file and the positions of its records.
#[derive(Debug, Clone)]
pub struct Segment {
    pub path: PathBuf,
    pub records: Vec<RecordPos>,
    /// Why the records after `records` could not be indexed (only under `on_bad_scan: skip`).
    pub lost_tail: Option<String>,
}

#[derive(Debug, Clone)]
pub struct WaymoDataset {
    root: PathBuf,
    options: WaymoOptions,
    segments: Vec<Segment>,
    /// (segment, record) of each scan.
    items: Vec<(usize, usize)>,
}

impl WaymoDataset {
    /// Open a folder of segments (or a single `.tfrecord` file).
    pub fn open(root: impl AsRef<Path>, options: WaymoOptions) -> Result<WaymoDataset> {
        let root = root.as_ref().to_path_buf();
        if options.sweeps == 0 || options.every == 0 {
            return Err(Error::config("waymo", "sweeps and every must be at least 1"));
        }
        let files = crate::data::source::files_with_extension(&root, "tfrecord", "no *.tfrecord segment files")?;
        let mut segments = Vec::with_capacity(files.len());
        let mut items = Vec::new();
        for path in files {
            let (records, lost) = tfrecord::scan_index_prefix_of(&path)?;
            let lost_tail = options.on_bad_scan.lost_rest(lost)?;
            let si = segments.len();
            items.extend((0..records.len()).step_by(options.every).map(|r| (si, r)));
            if lost_tail.is_some() {
                // The lost rest, as one scan that fails to load (listed by the loader).
                items.push((si, records.len()));
            }
            segments.push(Segment { path, records, lost_tail });
        }
        Ok(WaymoDataset { root, options, segments, items })
    }

    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// Decode the frame at (segment, record), with points.
    pub fn frame(&self, segment: usize, record: usize) -> Result<WaymoFrame> {
        let seg = self.segments.get(segment).ok_or_else(|| Error::runtime(format!("waymo: segment {segment} out of range")))?;
        let pos = seg
            .records
            .get(record)
            .ok_or_else(|| Error::data(&seg.path, format!("record {record} out of range ({})", seg.records.len())))?;
        let rec = tfrecord::read_record_at(&seg.path, pos.offset)?;
        WaymoFrame::decode(&rec.payload, &seg.path, pos.offset, true)
    }

    fn item(&self, i: usize) -> Result<(usize, usize)> {
        self.items.get(i).copied().ok_or_else(|| Error::runtime(format!("waymo: scan {i} out of range ({})", self.items.len())))
    }
}

impl ScanSource for WaymoDataset {
    fn describe(&self) -> String {
        format!(
            "waymo v1 {} segments, {} frames (every {}, {} sweeps, sign {}) @ {}",
            self.segments.len(),
            self.items.len(),
            self.options.every,
            self.options.sweeps,
            if self.options.classes.keep_sign { "kept" } else { "dropped" },
            self.root.display()
        )
    }
    fn len(&self) -> usize {
        self.items.len()
    }
    fn id(&self, i: usize) -> String {
        match self.item(i) {
            Ok((s, r)) => format!("{}#{}", self.segments[s].path.display(), r),
            Err(_) => format!("waymo#{i}"),
        }
    }
    fn load(&self, i: usize) -> Result<Scan> {
        let (s, r) = self.item(i)?;
        let seg = &self.segments[s];
        if let (Some(e), true) = (&seg.lost_tail, r == seg.records.len()) {
            return Err(Error::data(&seg.path, format!("records from {r} on are lost: {e}")));
        }
        let key = self.frame(s, r)?;
        let mut scan = key.to_scan(self.options.classes);
        let previous: Vec<WaymoFrame> =
            (1..self.options.sweeps).filter_map(|k| r.checked_sub(k)).map(|pr| self.frame(s, pr)).collect::<Result<_>>()?;
        merge_sweeps(&mut scan, &key, &previous);
        Ok(scan)
    }
}
