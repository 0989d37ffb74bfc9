//! Loading a nuScenes dataroot: the 13 tables of `<dataroot>/<version>/`, token indices, and a check of
//! every link the loader follows (a broken token names the table, the row and the key). Optional
//! `lidarseg.json`, `panoptic.json` and our `splits.json` are read when present.
use super::schema::*;
use crate::error::{Error, Result};
use crate::geom::transform::{Pose, Quat};
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// A token → row index map for one table (Fx hashing: tokens are not attacker-chosen keys here, and
/// SipHash cost a trainval-sized open a second).
pub type Index = crate::geom::hash::FxHashMap<Token, usize>;

pub struct NuScenesDb {
    pub dataroot: PathBuf,
    pub version: String,
    pub category: Vec<Category>,
    pub attribute: Vec<Attribute>,
    pub visibility: Vec<Visibility>,
    pub instance: Vec<Instance>,
    pub sensor: Vec<Sensor>,
    pub calibrated_sensor: Vec<CalibratedSensor>,
    pub ego_pose: Vec<EgoPose>,
    pub log: Vec<Log>,
    pub scene: Vec<Scene>,
    pub sample: Vec<Sample>,
    pub sample_data: Vec<SampleData>,
    pub sample_annotation: Vec<SampleAnnotation>,
    pub map: Vec<Map>,
    pub lidarseg: Vec<LabelFile>,
    pub panoptic: Vec<LabelFile>,
    pub splits: Option<Splits>,
    pub idx: Indices,
    /// For each sample, its LIDAR_TOP sample_data row.
    pub sample_lidar: Vec<usize>,
    /// For each sample, its annotation rows.
    pub sample_anns: Vec<Vec<usize>>,
    /// sample_data token → lidarseg / panoptic row.
    pub lidarseg_by_sd: Index,
    pub panoptic_by_sd: Index,
}

#[derive(Default)]
pub struct Indices {
    pub category: Index,
    pub attribute: Index,
    pub visibility: Index,
    pub instance: Index,
    pub sensor: Index,
    pub calibrated_sensor: Index,
    pub ego_pose: Index,
    pub log: Index,
    pub scene: Index,
    pub sample: Index,
    pub sample_data: Index,
    pub sample_annotation: Index,
}

fn read_table<T: DeserializeOwned + Send>(dir: &Path, name: &str) -> Result<Vec<T>> {
    let path = dir.join(format!("{name}.json"));
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(Error::data(
                &path,
                format!("missing table '{name}' (a nuScenes version folder holds 13 tables: {})", TABLES.join(", ")),
            ))
        }
        Err(e) => return Err(Error::io(&path, e)),
    };
    // The plain parse first; only a table that fails is parsed again to name the failing path
    // (tracking the path of every element slows a trainval-sized open by seconds).
    let fast = serde_json::from_slice(&bytes).ok();
    fast.map(Ok).unwrap_or_else(|| {
        let mut de = serde_json::Deserializer::from_slice(&bytes);
        serde_path_to_error::deserialize(&mut de)
            .map_err(|e| Error::data(&path, format!("table '{name}': at {}: {}", e.path(), e.inner())))
    })
}

fn read_optional<T: DeserializeOwned + Send>(dir: &Path, name: &str) -> Result<Vec<T>> {
    if dir.join(format!("{name}.json")).exists() {
        read_table(dir, name)
    } else {
        Ok(Vec::new())
    }
}

fn index_of<T>(rows: &[T], table: &str, dir: &Path, token: impl Fn(&T) -> &str) -> Result<Index> {
    let mut m = crate::geom::hash::map_with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        if m.insert(token(r).to_string(), i).is_some() {
            return Err(Error::data(dir.join(format!("{table}.json")), format!("duplicate token {} (row {i})", token(r))));
        }
    }
    Ok(m)
}

/// Resolve a link: `key` of row `row` in `table` must name a row of `target`.
fn link(idx: &Index, token: &str, dir: &Path, table: &str, row: &str, key: &str, target: &str) -> Result<usize> {
    idx.get(token).copied().ok_or_else(|| {
        Error::data(
            dir.join(format!("{table}.json")),
            format!("broken link: row {row}: {key} = '{token}' is not a token of table '{target}'"),
        )
    })
}

/// Largest accepted box edge, metres (nuScenes' longest objects, trailers and buses, are under 20 m).
pub const MAX_BOX_SIZE_M: f64 = 100.0;

/// A row's `rotation` must be a quaternion of finite, non-zero norm (it is normalised when used; a zero
/// quaternion would become NaN) and its `translation` finite.
fn check_pose(dir: &Path, table: &str, i: usize, token: &str, q: [f64; 4], t: [f64; 3]) -> Result<()> {
    let bad =
        |key: &str, msg: String| Error::data(dir.join(format!("{table}.json")), format!("row {i} (token {token}): {key} {msg}"));
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 1e-6) {
        return Err(bad("rotation", format!("{q:?} is not a rotation quaternion (norm {norm})")));
    }
    if !t.iter().all(|v| v.is_finite()) {
        return Err(bad("translation", format!("{t:?} is not finite")));
    }
    Ok(())
}

/// A box `size` must be finite, positive and at most [`MAX_BOX_SIZE_M`] on every edge.
fn check_size(dir: &Path, i: usize, token: &str, size: [f64; 3]) -> Result<()> {
    if size.iter().all(|v| v.is_finite() && *v > 0.0 && *v <= MAX_BOX_SIZE_M) {
        return Ok(());
    }
    Err(Error::data(
        dir.join("sample_annotation.json"),
        format!("row {i} (token {token}): size {size:?} must be finite, positive and at most {MAX_BOX_SIZE_M} m"),
    ))
}

/// Resolve an optional prev/next link ("" = none).
fn opt_link(idx: &Index, token: &str, dir: &Path, table: &str, row: &str, key: &str) -> Result<()> {
    if !token.is_empty() {
        link(idx, token, dir, table, row, key, table)?;
    }
    Ok(())
}

impl NuScenesDb {
    /// Load `<dataroot>/<version>/` and check its links.
    pub fn load(dataroot: impl AsRef<Path>, version: &str) -> Result<NuScenesDb> {
        let dataroot = dataroot.as_ref().to_path_buf();
        let dir = dataroot.join(version);
        if !dir.is_dir() {
            return Err(Error::data(
                &dir,
                format!("not a nuScenes version folder (expected <dataroot>/{version}/ with the 13 tables)"),
            ));
        }
        // The annotation table is most of the bytes (≈ 75 % of trainval's): parse it beside the rest.
        let (sample_annotation, rest) = rayon::join(
            || read_table::<SampleAnnotation>(&dir, "sample_annotation"),
            || -> Result<_> {
                Ok((
                    read_table::<Category>(&dir, "category")?,
                    read_table::<Attribute>(&dir, "attribute")?,
                    read_table::<Visibility>(&dir, "visibility")?,
                    read_table::<Instance>(&dir, "instance")?,
                    read_table::<Sensor>(&dir, "sensor")?,
                    read_table::<CalibratedSensor>(&dir, "calibrated_sensor")?,
                    read_table::<EgoPose>(&dir, "ego_pose")?,
                    read_table::<Log>(&dir, "log")?,
                    read_table::<Scene>(&dir, "scene")?,
                    read_table::<Sample>(&dir, "sample")?,
                    read_table::<SampleData>(&dir, "sample_data")?,
                    read_table::<Map>(&dir, "map")?,
                ))
            },
        );
        let (
            category,
            attribute,
            visibility,
            instance,
            sensor,
            calibrated_sensor,
            ego_pose,
            log,
            scene,
            sample,
            sample_data,
            map,
        ) = rest?;
        let sample_annotation = sample_annotation?;
        let lidarseg: Vec<LabelFile> = read_optional(&dir, "lidarseg")?;
        let panoptic: Vec<LabelFile> = read_optional(&dir, "panoptic")?;
        let splits_path = dir.join("splits.json");
        let splits: Option<Splits> = if splits_path.exists() { Some(crate::util::files::read_json(&splits_path)?) } else { None };

        let idx = Indices {
            category: index_of(&category, "category", &dir, |r| &r.token)?,
            attribute: index_of(&attribute, "attribute", &dir, |r| &r.token)?,
            visibility: index_of(&visibility, "visibility", &dir, |r| &r.token)?,
            instance: index_of(&instance, "instance", &dir, |r| &r.token)?,
            sensor: index_of(&sensor, "sensor", &dir, |r| &r.token)?,
            calibrated_sensor: index_of(&calibrated_sensor, "calibrated_sensor", &dir, |r| &r.token)?,
            ego_pose: index_of(&ego_pose, "ego_pose", &dir, |r| &r.token)?,
            log: index_of(&log, "log", &dir, |r| &r.token)?,
            scene: index_of(&scene, "scene", &dir, |r| &r.token)?,
            sample: index_of(&sample, "sample", &dir, |r| &r.token)?,
            sample_data: index_of(&sample_data, "sample_data", &dir, |r| &r.token)?,
            sample_annotation: index_of(&sample_annotation, "sample_annotation", &dir, |r| &r.token)?,
        };

        // Geometry the loader turns into poses and boxes.
        for (i, r) in ego_pose.iter().enumerate() {
            check_pose(&dir, "ego_pose", i, &r.token, r.rotation, r.translation)?;
        }
        for (i, r) in calibrated_sensor.iter().enumerate() {
            check_pose(&dir, "calibrated_sensor", i, &r.token, r.rotation, r.translation)?;
        }
        for (i, r) in sample_annotation.iter().enumerate() {
            check_pose(&dir, "sample_annotation", i, &r.token, r.rotation, r.translation)?;
            check_size(&dir, i, &r.token, r.size)?;
        }

        // Links the loader follows.
        for s in &scene {
            link(&idx.log, &s.log_token, &dir, "scene", &s.token, "log_token", "log")?;
            link(&idx.sample, &s.first_sample_token, &dir, "scene", &s.token, "first_sample_token", "sample")?;
            link(&idx.sample, &s.last_sample_token, &dir, "scene", &s.token, "last_sample_token", "sample")?;
        }
        for s in &sample {
            link(&idx.scene, &s.scene_token, &dir, "sample", &s.token, "scene_token", "scene")?;
            opt_link(&idx.sample, &s.prev, &dir, "sample", &s.token, "prev")?;
            opt_link(&idx.sample, &s.next, &dir, "sample", &s.token, "next")?;
        }
        for c in &calibrated_sensor {
            link(&idx.sensor, &c.sensor_token, &dir, "calibrated_sensor", &c.token, "sensor_token", "sensor")?;
        }
        let mut sample_lidar = vec![usize::MAX; sample.len()];
        for (i, sd) in sample_data.iter().enumerate() {
            let si = link(&idx.sample, &sd.sample_token, &dir, "sample_data", &sd.token, "sample_token", "sample")?;
            link(&idx.ego_pose, &sd.ego_pose_token, &dir, "sample_data", &sd.token, "ego_pose_token", "ego_pose")?;
            let ci = link(
                &idx.calibrated_sensor,
                &sd.calibrated_sensor_token,
                &dir,
                "sample_data",
                &sd.token,
                "calibrated_sensor_token",
                "calibrated_sensor",
            )?;
            opt_link(&idx.sample_data, &sd.prev, &dir, "sample_data", &sd.token, "prev")?;
            opt_link(&idx.sample_data, &sd.next, &dir, "sample_data", &sd.token, "next")?;
            let sensor_row = &sensor[idx.sensor[&calibrated_sensor[ci].sensor_token]];
            if sd.is_key_frame && sensor_row.channel == "LIDAR_TOP" {
                sample_lidar[si] = i;
            }
        }
        // Each annotation's links are independent: checked in parallel, its sample row kept.
        use rayon::prelude::*;
        let ann_sample: Vec<usize> = sample_annotation
            .par_iter()
            .map(|a| -> Result<usize> {
                let si = link(&idx.sample, &a.sample_token, &dir, "sample_annotation", &a.token, "sample_token", "sample")?;
                let ii =
                    link(&idx.instance, &a.instance_token, &dir, "sample_annotation", &a.token, "instance_token", "instance")?;
                link(
                    &idx.category,
                    &instance[ii].category_token,
                    &dir,
                    "instance",
                    &instance[ii].token,
                    "category_token",
                    "category",
                )?;
                if !a.visibility_token.is_empty() {
                    link(
                        &idx.visibility,
                        &a.visibility_token,
                        &dir,
                        "sample_annotation",
                        &a.token,
                        "visibility_token",
                        "visibility",
                    )?;
                }
                for t in &a.attribute_tokens {
                    link(&idx.attribute, t, &dir, "sample_annotation", &a.token, "attribute_tokens", "attribute")?;
                }
                opt_link(&idx.sample_annotation, &a.prev, &dir, "sample_annotation", &a.token, "prev")?;
                opt_link(&idx.sample_annotation, &a.next, &dir, "sample_annotation", &a.token, "next")?;
                Ok(si)
            })
            .collect::<Result<_>>()?;
        let mut sample_anns = vec![Vec::new(); sample.len()];
        for (i, &si) in ann_sample.iter().enumerate() {
            sample_anns[si].push(i);
        }
        let lidarseg_by_sd = label_index(&lidarseg, &idx.sample_data, &dir, "lidarseg")?;
        let panoptic_by_sd = label_index(&panoptic, &idx.sample_data, &dir, "panoptic")?;
        Ok(NuScenesDb {
            dataroot,
            version: version.to_string(),
            category,
            attribute,
            visibility,
            instance,
            sensor,
            calibrated_sensor,
            ego_pose,
            log,
            scene,
            sample,
            sample_data,
            sample_annotation,
            map,
            lidarseg,
            panoptic,
            splits,
            idx,
            sample_lidar,
            sample_anns,
            lidarseg_by_sd,
            panoptic_by_sd,
        })
    }

    pub fn version_dir(&self) -> PathBuf {
        self.dataroot.join(&self.version)
    }

    /// The LIDAR_TOP keyframe sample_data of sample `si`, or an error naming the sample.
    pub fn lidar_of(&self, si: usize) -> Result<&SampleData> {
        match self.sample_lidar.get(si) {
            Some(&i) if i != usize::MAX => Ok(&self.sample_data[i]),
            _ => Err(Error::data(
                self.version_dir().join("sample_data.json"),
                format!(
                    "sample {} has no LIDAR_TOP keyframe sample_data",
                    self.sample.get(si).map(|s| s.token.as_str()).unwrap_or("?")
                ),
            )),
        }
    }

    pub fn ego_pose_of(&self, sd: &SampleData) -> Pose {
        let e = &self.ego_pose[self.idx.ego_pose[&sd.ego_pose_token]];
        Pose::new(Quat::from_wxyz(e.rotation), e.translation)
    }

    pub fn calib_of(&self, sd: &SampleData) -> Pose {
        let c = &self.calibrated_sensor[self.idx.calibrated_sensor[&sd.calibrated_sensor_token]];
        Pose::new(Quat::from_wxyz(c.rotation), c.translation)
    }

    pub fn category_of_instance(&self, instance_token: &str) -> &Category {
        let inst = &self.instance[self.idx.instance[instance_token]];
        &self.category[self.idx.category[&inst.category_token]]
    }

    /// Scene names of a split: `mini_train` / `mini_val` (official), `all`, or a key of `splits.json`.
    pub fn split_scenes(&self, split: &str) -> Result<Vec<String>> {
        if let Some(s) = self.splits.as_ref().and_then(|m| m.get(split)) {
            return Ok(s.clone());
        }
        match split {
            "all" => Ok(self.scene.iter().map(|s| s.name.clone()).collect()),
            "mini_train" => Ok(MINI_TRAIN.iter().map(|s| s.to_string()).collect()),
            "mini_val" => Ok(MINI_VAL.iter().map(|s| s.to_string()).collect()),
            _ => {
                let known: Vec<String> = self.splits.as_ref().map(|m| m.keys().cloned().collect()).unwrap_or_default();
                Err(Error::config(
                    "split",
                    format!(
                        "unknown split '{split}' for {}: known are all, mini_train, mini_val{}{}",
                        self.version,
                        if known.is_empty() { "" } else { ", " },
                        known.join(", ")
                    ),
                ))
            }
        }
    }

    /// Sample rows of the scenes of `split`, in scene order then time order.
    pub fn split_samples(&self, split: &str) -> Result<Vec<usize>> {
        let names = self.split_scenes(split)?;
        let mut out = Vec::new();
        for name in &names {
            let scene = self.scene.iter().find(|s| &s.name == name).ok_or_else(|| {
                Error::data(
                    self.version_dir().join("scene.json"),
                    format!("split '{split}' names scene '{name}', which is not in this version"),
                )
            })?;
            let mut tok = scene.first_sample_token.as_str();
            let mut guard = 0;
            while !tok.is_empty() {
                let si = self.idx.sample[tok];
                out.push(si);
                tok = &self.sample[si].next;
                guard += 1;
                if guard > self.sample.len() {
                    return Err(Error::data(
                        self.version_dir().join("sample.json"),
                        format!("cycle in the next links of scene {name}"),
                    ));
                }
            }
        }
        Ok(out)
    }
}

fn label_index(rows: &[LabelFile], sd: &Index, dir: &Path, table: &str) -> Result<Index> {
    let mut m = crate::geom::hash::map_with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        link(sd, &r.sample_data_token, dir, table, &r.token, "sample_data_token", "sample_data")?;
        m.insert(r.sample_data_token.clone(), i);
    }
    Ok(m)
}
