//! Geometry that is naturally sequential or small: rigid transforms, oriented boxes, voxels, kNN,
//! clustering, rotated IoU, NMS and bipartite matching. Plain Rust (with rayon where it pays).
pub mod boxes;
pub mod fit;
pub mod hash;
pub mod iou;
pub mod knn;
pub mod matching;
pub mod nms;
pub mod transform;
pub mod voxel;
