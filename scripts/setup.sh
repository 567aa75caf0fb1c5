#!/usr/bin/env bash
# Installs what tactus needs on a Debian machine and builds it.
#   scripts/setup.sh            install system packages + Rust if missing, build release binary
#   scripts/setup.sh --deps     only install what is missing (used by .ci/run and before the tests)
# Safe to run again: it installs only what is absent.
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian packages the build links against (ALSA for live audio input, found through pkg-config),
# tmux, which the BLInK terminal-UI test drives `tactus teach` through, and openssl, which makes
# the certificates of the bridge's TLS test.
# The ROS 1 tests' partners (tactus itself needs no ROS): a real master (ros-core: roscore),
# rospy and rostopic for the SDK-style client and `rostopic hz`, the standard messages' Python
# classes, and genpy to make Python classes of Baxter's messages from rt/ros/msg.
packages=(build-essential pkg-config libasound2-dev tmux openssl
  ros-core python3-rospy python3-rostopic python3-genpy python3-sensor-msgs python3-geometry-msgs)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# Node.js runs the live view's test client (tests/view, Foxglove's protocol client from npm);
# a machine that has node from elsewhere keeps it.
command -v node >/dev/null 2>&1 || missing+=(nodejs npm)
if ((${#missing[@]})); then
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "setup: installing Debian packages: ${missing[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${missing[@]}"
fi

# Rust 1.89 or newer (edition 2024). Debian's own cargo is older, so use rustup when needed.
need_rust() {
  command -v cargo >/dev/null 2>&1 || return 0
  local v; v=$(rustc --version | awk '{print $2}')
  [ "$(printf '%s\n1.89.0\n' "$v" | sort -V | head -n1)" != "1.89.0" ]
}
if need_rust; then
  echo "setup: installing the Rust toolchain with rustup"
  curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh -s -- -y --profile minimal --component clippy,rustfmt
  # shellcheck disable=SC1091
  . "$HOME/.cargo/env"
fi

# The live view's test client (Foxglove's own protocol client and readers, from npm), pinned
# by its lock file; only when its packages are not there yet.
if [ ! -d tests/view/node_modules ] || [ tests/view/package-lock.json -nt tests/view/node_modules ]; then
  echo "setup: installing the view test's client packages (npm ci --prefix tests/view)"
  npm ci --prefix tests/view --no-audit --no-fund --loglevel=error
fi

if [ "${1:-}" = "--deps" ]; then
  exit 0
fi
echo "setup: building tactus (release)"
cargo build --release --locked -p tactus
echo "setup: done — the program is target/release/tactus"
