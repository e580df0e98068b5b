//! The deterministic 30 Hz control core.
