//! nuScenes ground truth from a dataroot's tables, as the devkit's `load_gt` builds it.
use crate::data::classes::DetClass;
use crate::data::nuscenes::db::NuScenesDb;
use crate::data::nuscenes::source::box_velocity;
use crate::error::Result;
use crate::eval::nuscenes::{self as nus, GroundTruth, RackBox, SampleInfo};

/// The devkit's `load_gt` for the samples of `split`: detection-class boxes with `box_velocity`,
/// num_pts = lidar + radar, the first attribute; bicycle racks and ego positions per sample.
pub fn nuscenes_ground_truth(db: &NuScenesDb, split: &str) -> Result<GroundTruth> {
    let mut gt = GroundTruth::default();
    for si in db.split_samples(split)? {
        let sample = &db.sample[si];
        let sd = db.lidar_of(si)?;
        let ego = db.ego_pose_of(sd);
        let mut info = SampleInfo { ego_translation: ego.translation, bike_racks: Vec::new() };
        let mut boxes = Vec::new();
        for &ai in &db.sample_anns[si] {
            let a = &db.sample_annotation[ai];
            let cat = &db.category_of_instance(&a.instance_token).name;
            if cat == "static_object.bicycle_rack" {
                info.bike_racks.push(RackBox { translation: a.translation, size: a.size, rotation: a.rotation });
            }
            let Some(class) = DetClass::from_category(cat) else { continue };
            let v = box_velocity(db, ai);
            let attr = a.attribute_tokens.first().map(|t| db.attribute[db.idx.attribute[t]].name.clone()).unwrap_or_default();
            let mut b = nus::ground_truth_box(
                &sample.token,
                a.translation,
                a.size,
                a.rotation,
                [v[0], v[1]],
                a.num_lidar_pts,
                a.num_radar_pts,
                class,
                &attr,
            );
            // Visibility tokens are "1" … "4" in the devkit's visibility.json; others count in no bucket.
            b.visibility = a.visibility_token.parse::<u8>().ok().filter(|v| (1..=4).contains(v));
            boxes.push(b);
        }
        gt.samples.insert(sample.token.clone(), info);
        if !boxes.is_empty() {
            gt.boxes.insert(sample.token.clone(), boxes);
        }
    }
    Ok(gt)
}
