//! Generates the Rust types of the ROS 1 messages in `msg/` (Baxter's `baxter_core_msgs` and the
//! few standard messages they use), so the build needs no ROS installation and no network.

use std::path::PathBuf;

fn main() {
    let msg =
        PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it")).join("msg");
    let (source, inputs) =
        roslibrust_codegen::find_and_generate_ros_messages_without_ros_package_path(vec![
            msg.clone(),
        ])
        .unwrap_or_else(|e| panic!("generating ROS messages from {}: {e}", msg.display()));
    for input in inputs {
        println!("cargo:rerun-if-changed={}", input.display());
    }
    println!("cargo:rerun-if-changed={}", msg.display());
    let out =
        PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets it")).join("ros_messages.rs");
    std::fs::write(&out, source.to_string())
        .unwrap_or_else(|e| panic!("writing {}: {e}", out.display()));
}
