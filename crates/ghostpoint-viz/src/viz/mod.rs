//! Pictures of the pipeline (the paper tells its story in them): a raster canvas with an embedded
//! font, colour maps, bird's-eye views with boxes / arrows / scale bar / legend, host PCA of encoder
//! features, and line plots (training curves, PR curves). The jobs that use them are
//! `tasks::viz` (`ghostpoint viz`), `tasks::export` and `tasks::report`.
pub mod bev;
pub mod canvas;
pub mod color;
pub mod dump;
pub mod pca;
pub mod plot;

pub use bev::{Bev, LegendItem, Swatch, Window};
pub use canvas::{Align, Canvas, Line};
pub use color::Rgb;
