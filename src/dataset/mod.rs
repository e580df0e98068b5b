//! Training-data views of recordings: the DAgger round manifest.

pub mod manifest;
