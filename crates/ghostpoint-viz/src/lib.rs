//! ghostpoint-viz: pictures without a GUI: a raster canvas with an embedded font, bird's-eye views
//! with boxes, line plots, PR curves, colour maps and PCA colouring. No libtorch.
pub(crate) use ghostpoint_core::{error, geom, util};

pub mod viz;

pub use ghostpoint_core::{Error, Result};
