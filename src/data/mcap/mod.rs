//! MCAP.
