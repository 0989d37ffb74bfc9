//! Segmentation metrics of the nuScenes devkit, reimplemented with its semantics:
//!
//! * [`lidarseg`]: nuScenes-lidarseg's mIoU and frequency-weighted IoU (`LidarSegEval`);
//! * [`panoptic`]: Panoptic nuScenes' PQ / SQ / RQ, mIoU and PQ† (`NuScenesPanopticEval`, task
//!   segmentation);
//! * [`files`]: the official submission layouts read against a dataroot, with the devkit's checks;
//! * [`output`]: our metric files and printed tables.
//!
//! Checked against nuscenes-devkit 1.2.0 on a seeded scenario (`seg/testdata`, made by the devkit
//! itself through `testdata/make_devkit_fixture.py`): every number agrees to 1e-12.
pub mod files;
pub mod lidarseg;
pub mod output;
pub mod panoptic;

#[cfg(test)]
mod devkit_tests;
#[cfg(test)]
mod tests;
