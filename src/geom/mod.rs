//! Geometry that is naturally sequential or small: rigid transforms, oriented boxes, voxels, kNN,
//! clustering, rotated IoU and NMS. Plain Rust (with rayon where it pays), no tensors.
pub mod boxes;
pub mod hash;
pub mod knn;
pub mod transform;
pub mod voxel;
