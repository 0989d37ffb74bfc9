//! Labels between the dataset and the head: the fine lidarseg index of a point merged to the 16
//! challenge classes (the devkit's merge, [`crate::data::classes::lidarseg_class`], through the
//! official category indices), and a prediction for every point of the keyframe file.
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
/// sampled row of the j-th inside point; `sampled`: the predicted class (1–16) of each sampled row.
pub fn labels_for_every_point(points: &[[f32; 3]], inside: &[bool], inverse: &[u32], sampled: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; points.len()];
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
}
