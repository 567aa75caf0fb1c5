//! Helpers shared by this crate's tests (each test binary uses only some of them).
#[allow(dead_code)]
pub mod drums;
