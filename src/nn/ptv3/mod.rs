//! Point Transformer V3.
