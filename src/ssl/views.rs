//! The two views of a scan that one pretraining step sees: each augmented (the transform recorded),
//! grid-sampled at the encoder's input cell and block-masked at `ssl.mask_size` (the paper's 1 m cells,
//! ratio `ssl.mask_ratio`), with the scan's labelled boxes kept where hallucination quality is measured.
use crate::data::scan::Scan;
use crate::data::transforms::{augment, Augment};
use crate::error::{Error, Result};
use crate::geom::voxel::grid_sample;
use crate::nn::ptv3::Ptv3Config;
use crate::ssl::config::SslConfig;
use crate::ssl::masking::block_mask;
use crate::ssl::objective::{LossGrid, ViewInput};
use crate::util::rng::Rng;

/// What view making needs of the run's config, and nothing else.
#[derive(Debug, Clone)]
pub struct ViewSpec {
    grid: LossGrid,
    /// Mask cell edge in input voxels (`ssl.mask_size / model.grid_size`).
    mask_cell: i32,
    mask_ratio: f64,
    augments: Vec<Augment>,
    keep_boxes: bool,
}

/// A view with fewer occupied voxels than this is too sparse to train on.
pub const MIN_VIEW_VOXELS: usize = 64;

impl ViewSpec {
    pub fn new(model: &Ptv3Config, ssl: &SslConfig, augments: &[Augment], keep_boxes: bool) -> Result<ViewSpec> {
        let grid = LossGrid::from_model(model)?;
        let mask_cell = (ssl.mask_size / grid.voxel).round() as i32;
        Ok(ViewSpec { grid, mask_cell, mask_ratio: ssl.mask_ratio, augments: augments.to_vec(), keep_boxes })
    }
}

/// Two augmented, grid-sampled, block-masked views of a scan. An empty scan is an error (a bad scan:
/// `loader.on_bad_scan` decides); a sparse one (a view with fewer than [`MIN_VIEW_VOXELS`] occupied
/// voxels) gives no views and is left out of its batch, counted.
pub fn make_views(scan: &Scan, spec: &ViewSpec, rng: &mut Rng) -> Result<Vec<ViewInput>> {
    if scan.points.is_empty() {
        return Err(crate::data::loader::empty_scan_error(scan).into());
    }
    let views: Vec<Option<ViewInput>> = (0..2).map(|_| one_view(scan, spec, rng)).collect::<Result<_>>()?;
    // The scan's own key, from its loader stream (seed, epoch, scan): what the step draws per view.
    let scan_key = rng.next_u64();
    let mut views = views.into_iter().collect::<Option<Vec<_>>>().unwrap_or_default();
    for (v, view) in views.iter_mut().enumerate() {
        view.key = Rng::derived(scan_key, &[v as u64]).next_u64();
    }
    Ok(views)
}

fn one_view(scan: &Scan, spec: &ViewSpec, rng: &mut Rng) -> Result<Option<ViewInput>> {
    let mut s = scan.clone();
    let transform = augment(&mut s, &spec.augments, rng);
    let gs = grid_sample(s.points.iter().map(|p| [p[0], p[1], p[2]]), spec.grid.voxel as f32, Some(rng))
        .map_err(|e| Error::data(&scan.id, e.to_string()))?;
    if gs.kept.len() < MIN_VIEW_VOXELS {
        return Ok(None);
    }
    let mask = block_mask(&gs.grid_coord, spec.mask_cell, spec.grid.stride, spec.mask_ratio, rng)?;
    let boxes = if spec.keep_boxes { s.boxes.iter().filter(|a| a.label.is_some()).map(|a| a.bbox).collect() } else { Vec::new() };
    Ok(Some(ViewInput {
        points: gs.kept.iter().map(|&i| s.points[i]).collect(),
        grid: gs.grid_coord,
        origin: gs.origin,
        visible: mask.visible,
        transform,
        boxes,
        key: 0,
    }))
}
