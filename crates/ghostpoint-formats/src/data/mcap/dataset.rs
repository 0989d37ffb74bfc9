//! An unlabeled pretraining source over MCAP recordings: a folder of `.mcap` files (or one file), the
//! point-cloud topic of each (chosen by name or the only one), one scan per message, in log-time order.
//! Files are indexed at open (see [`crate::data::mcap::read`]) and one message is decoded per `load`.
//!
//! Multi-sweep: when a file has transforms (`/tf`-style `TFMessage` or `foxglove.FrameTransform`) that
//! connect the cloud's `frame_id` to a root frame, the previous `sweeps − 1` clouds of the same topic are
//! moved into the keyframe's sensor frame through the tree (`Δt` = seconds before the keyframe, from
//! log times); without transforms every scan is a single sweep.
use crate::data::loader::OnBadScan;
use crate::data::mcap::decode::{self, CloudKind};
use crate::data::mcap::read::{McapFile, MsgRef};
use crate::data::mcap::tf::TfTree;
use crate::data::scan::Scan;
use crate::data::source::ScanSource;
use crate::error::{Error, Result};
use crate::geom::transform::Pose;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct McapOptions {
    /// Point-cloud topic; `None` takes the only point-cloud topic of each file.
    pub topic: Option<String>,
    /// Clouds merged per scan (0 or 1 = single sweep).
    pub sweeps: usize,
    /// `error` (default): a cut-off or corrupted file fails the open, naming it. `skip`: the clouds
    /// before its first unreadable record are kept and the lost rest becomes one more scan whose load
    /// fails with that error, so the loader lists it under `on_bad_scan: skip`. Set from the caller's
    /// `loader.on_bad_scan`, not a dataset key.
    #[serde(skip)]
    pub on_bad_scan: OnBadScan,
}

struct FileEntry {
    file: McapFile,
    channel: u16,
    kind: CloudKind,
    clouds: Vec<MsgRef>,
    tf: TfTree,
}

pub struct McapDataset {
    root: PathBuf,
    options: McapOptions,
    files: Vec<FileEntry>,
    items: Vec<Item>,
    /// What was lost of a cut-off or corrupted file (under `on_bad_scan: skip`): the file and why.
    lost: Vec<(PathBuf, String)>,
}

#[derive(Debug, Clone, Copy)]
enum Item {
    /// Cloud `k` of file `f`.
    Cloud(usize, usize),
    /// The unreadable rest of a file, `lost[j]`.
    Lost(usize),
}

impl McapDataset {
    pub fn open(root: impl AsRef<Path>, options: McapOptions) -> Result<McapDataset> {
        let root = root.as_ref().to_path_buf();
        let paths = crate::data::source::files_with_extension(&root, "mcap", "no *.mcap files")?;
        let mut files = Vec::new();
        let mut items = Vec::new();
        let mut lost = Vec::new();
        for p in paths {
            let (file, tail) = McapFile::open_prefix(&p)?;
            let tail = options.on_bad_scan.lost_rest(tail)?;
            match (decode::point_cloud_channel(&file, options.topic.as_deref()), &tail) {
                (Ok((c, kind)), _) => {
                    let channel = c.id;
                    let clouds = file.messages.get(&channel).cloned().unwrap_or_default();
                    let tf = if options.sweeps > 1 { load_tf(&file)? } else { TfTree::default() };
                    items.extend((0..clouds.len()).map(|k| Item::Cloud(files.len(), k)));
                    files.push(FileEntry { file, channel, kind, clouds, tf });
                }
                // Cut off before its point-cloud channel: all of it is lost.
                (Err(_), Some(_)) => {}
                (Err(e), None) => return Err(e),
            }
            if let Some(why) = tail {
                items.push(Item::Lost(lost.len()));
                lost.push((p, why));
            }
        }
        Ok(McapDataset { root, options, files, items, lost })
    }

    /// Scan of one cloud, and the cloud's frame id.
    fn cloud_scan(&self, fi: usize, k: usize) -> Result<(Scan, String)> {
        let e = &self.files[fi];
        let m = e.clouds.get(k).ok_or_else(|| Error::runtime(format!("mcap: cloud {k} out of range")))?;
        let c = e.file.channels.get(&e.channel).ok_or_else(|| Error::runtime("mcap: channel vanished"))?;
        let data = e.file.read_message(m)?;
        let cloud = decode::decode_cloud(&e.file, c, e.kind, k, &data)?;
        let mut scan = Scan {
            id: format!("{}@{}", c.topic, m.log_time),
            scene: e.file.path().display().to_string(),
            timestamp_us: (m.log_time / 1000) as i64,
            points: cloud.points,
            ring: cloud.ring,
            semantic: None,
            panoptic: None,
            boxes: vec![],
            lidar_to_global: Pose::IDENTITY,
            lidar_to_ego: Pose::IDENTITY,
        };
        if let Some((_, pose)) = e.tf.lookup(&cloud.frame_id, m.log_time as i64) {
            scan.lidar_to_global = pose;
        }
        Ok((scan, cloud.frame_id))
    }
}

fn load_tf(file: &McapFile) -> Result<TfTree> {
    let mut tree = TfTree::default();
    for c in file.channels.values() {
        for (i, m) in file.messages.get(&c.id).into_iter().flatten().enumerate() {
            let data = file.read_message(m)?;
            match decode::decode_transforms(c, &data) {
                None => break,
                Some(Ok(ts)) => ts.into_iter().for_each(|t| tree.insert(t)),
                Some(Err(e)) => return Err(Error::data(file.path(), format!("topic {} message {i}: {e}", c.topic))),
            }
        }
    }
    Ok(tree)
}

impl ScanSource for McapDataset {
    fn describe(&self) -> String {
        let tf = self.files.iter().filter(|f| !f.tf.is_empty()).count();
        format!(
            "mcap {} files, {} clouds, topic {}, {} sweeps ({tf} files with transforms) @ {}",
            self.files.len(),
            self.items.len(),
            self.options.topic.as_deref().unwrap_or("<only point-cloud topic>"),
            self.options.sweeps.max(1),
            self.root.display()
        )
    }
    fn len(&self) -> usize {
        self.items.len()
    }
    fn id(&self, i: usize) -> String {
        match self.items.get(i) {
            Some(&Item::Cloud(f, k)) => format!("{}#{k}", self.files[f].file.path().display()),
            Some(&Item::Lost(j)) => format!("{}#rest", self.lost[j].0.display()),
            None => format!("mcap#{i}"),
        }
    }
    fn load(&self, i: usize) -> Result<Scan> {
        let (fi, k) = match self.items.get(i) {
            Some(&Item::Cloud(fi, k)) => (fi, k),
            Some(&Item::Lost(j)) => {
                let (path, why) = &self.lost[j];
                return Err(Error::data(path, format!("the rest of the file is lost: {why}")));
            }
            None => return Err(Error::runtime(format!("mcap: scan {i} out of range ({})", self.items.len()))),
        };
        let (mut scan, _) = self.cloud_scan(fi, k)?;
        let e = &self.files[fi];
        if self.options.sweeps <= 1 || e.tf.is_empty() {
            return Ok(scan);
        }
        let key_t = e.clouds[k].log_time;
        for j in (k.saturating_sub(self.options.sweeps - 1)..k).rev() {
            let (sweep, frame) = self.cloud_scan(fi, j)?;
            let Some(motion) = e.tf.motion(&frame, e.clouds[j].log_time as i64, key_t as i64) else { continue };
            let m = motion.to_affine_f32();
            let dt = (key_t.saturating_sub(e.clouds[j].log_time) as f64 * 1e-9) as f32;
            for (i, p) in sweep.points.iter().enumerate() {
                let q = [
                    m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + m[0][3],
                    m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + m[1][3],
                    m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + m[2][3],
                ];
                // Applied after the reader's finite filter: a far or non-finite transform drops the point.
                if crate::geom::voxel::plausible(q) {
                    scan.points.push([q[0], q[1], q[2], p[3], dt]);
                    if let (Some(r), Some(&v)) = (scan.ring.as_mut(), sweep.ring.as_ref().and_then(|s| s.get(i))) {
                        r.push(v);
                    }
                }
            }
            match (scan.ring.as_mut(), sweep.ring) {
                (Some(_), Some(_)) => {}
                _ => scan.ring = None,
            }
        }
        Ok(scan)
    }
}
