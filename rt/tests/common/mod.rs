//! Helpers shared by this crate's tests (each test binary uses only some of them).
#[allow(dead_code)]
pub mod baxter;
#[allow(dead_code)]
#[path = "../../beat/tests/common/drums.rs"]
pub mod drums;
