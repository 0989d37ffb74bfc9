//! Geometry that is naturally sequential or small: rigid transforms, oriented boxes, voxels, kNN,
//! clustering, rotated IoU and NMS. Plain Rust (with rayon where it pays), no tensors.
pub mod boxes;
pub mod iou;
pub mod matching;
pub mod nms;
pub mod transform;
