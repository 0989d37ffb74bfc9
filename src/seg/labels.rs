//! Labels between the dataset and the head: the fine lidarseg index of a point merged to the 16
//! challenge classes (the devkit's merge, [`crate::data::classes::lidarseg_class`], through the
//! official category indices), a prediction for every point of the keyframe file, and the panoptic
//! instances of the offset-shifted thing points.
use crate::data::classes::{lidarseg_class, NUSCENES_CATEGORIES};

/// Fine lidarseg index (official `category.json` numbering, 0–31) → challenge class 0–16 (0 =
/// ignore); an index outside the table is ignore.
pub fn merge_table() -> [u8; 256] {
    let mut t = [0u8; 256];
    for (name, idx, _) in NUSCENES_CATEGORIES {
        t[idx as usize] = lidarseg_class(name).expect("every official category merges");
    }
    t
}

/// A label for every point of the file: points the encoder saw through grid sampling take the
/// prediction of their voxel's kept point (`inverse`); points outside the range crop take the label
/// of the nearest point inside it.
///
/// `points`: every file point; `inside[i]`: whether point i passed the crop; `inverse[j]`: the
/// sampled row of the j-th inside point; `sampled`: the prediction (a class, a panoptic value) of each
/// sampled row.
pub fn labels_for_every_point<T: Copy + Default>(points: &[[f32; 3]], inside: &[bool], inverse: &[u32], sampled: &[T]) -> Vec<T> {
    let mut out = vec![T::default(); points.len()];
    let mut inside_xyz = Vec::with_capacity(inverse.len());
    let mut inside_label = Vec::with_capacity(inverse.len());
    let mut j = 0;
    for (i, &keep) in inside.iter().enumerate() {
        if keep {
            out[i] = sampled[inverse[j] as usize];
            inside_xyz.push(points[i]);
            inside_label.push(out[i]);
            j += 1;
        }
    }
    let outside: Vec<usize> = (0..points.len()).filter(|&i| !inside[i]).collect();
    if !outside.is_empty() && !inside_xyz.is_empty() {
        let queries: Vec<[f32; 3]> = outside.iter().map(|&i| points[i]).collect();
        let (nearest, _) = crate::geom::knn::knn_idw(&inside_xyz, &queries, 1);
        for (&i, &n) in outside.iter().zip(&nearest) {
            out[i] = inside_label[n as usize];
        }
    }
    out
}

/// Instances of the grid-sampled points from their classes (1–16) and predicted centres (point +
/// offset): per thing class, the connected components of the centres linked to their `k` nearest
/// neighbours within `radius` (m). Returns the panoptic value `class × 1000 + instance` of each
/// point; instances are numbered 1… over the scan (at most 999; a scan with more gives the rest 0,
/// i.e. stuff-like, and says so in the returned count), stuff points carry instance 0.
pub fn panoptic_values(classes: &[u8], centres: &[[f32; 3]], k: usize, radius: f32) -> (Vec<u16>, usize) {
    let mut values: Vec<u16> = classes.iter().map(|&c| c as u16 * 1000).collect();
    let (mut next, mut overflow) = (1u16, 0usize);
    for class in (1..=16u8).filter(|&c| crate::data::classes::lidarseg_is_thing(c)) {
        let members: Vec<usize> = (0..classes.len()).filter(|&i| classes[i] == class).collect();
        if members.is_empty() {
            continue;
        }
        let pts: Vec<[f32; 3]> = members.iter().map(|&i| centres[i]).collect();
        for comp in crate::geom::knn::radius_knn_components(&pts, k, radius, 1) {
            if next > 999 {
                overflow += comp.len();
                continue;
            }
            for j in comp {
                values[members[j]] = class as u16 * 1000 + next;
            }
            next += 1;
        }
    }
    (values, overflow)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_table_is_the_devkit_merge() {
        let t = merge_table();
        // vehicle.car 17 → car 4; flat.other 25 → other_flat 12; noise 0 and static.other 29 → ignore.
        assert_eq!((t[17], t[25], t[0], t[29], t[2], t[3]), (4, 12, 0, 0, 7, 7));
    }

    #[test]
    fn every_point_gets_a_label() {
        // Points 0, 1, 3 inside the crop; 0 and 3 share a voxel (sampled row 0), 1 is row 1.
        // Point 2 (outside) is nearest to point 3; point 4 (outside) is nearest to point 1.
        let pts = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.9, 0.0, 0.0], [0.5, 0.0, 0.0], [12.0, 0.0, 0.0]];
        let inside = [true, true, false, true, false];
        let labels = labels_for_every_point(&pts, &inside, &[0, 1, 0], &[4, 11]);
        assert_eq!(labels, vec![4, 11, 4, 4, 11]);
    }

    #[test]
    fn panoptic_values_cluster_thing_centres_per_class() {
        // Two cars whose centres are 10 m apart, a pedestrian at the first car's centre (another
        // class: its own instance), a driveable point (stuff: instance 0).
        let classes = [4, 4, 4, 4, 7, 11];
        let c = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [10.0, 0.0, 0.0], [10.2, 0.0, 0.0], [0.0, 0.0, 0.0], [3.0, 0.0, 0.0]];
        let (v, overflow) = panoptic_values(&classes, &c, 4, 0.5);
        assert_eq!(overflow, 0);
        assert_eq!(v, vec![4001, 4001, 4002, 4002, 7003, 11000]);
    }
}
