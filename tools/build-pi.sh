#!/usr/bin/env bash
# Cross-builds the stack for the Raspberry Pi 5 (aarch64-unknown-linux-gnu) on an x86-64
# Debian machine, and with --test runs the unit tests of every crate and the inference
# check on the committed model under qemu-user. tools/setup.sh installs what it needs
# (the rustup target, Debian's aarch64 cross compiler and sysroot, qemu-user); the linker,
# the C compilers, bindgen's sysroot and the qemu runner are set in .cargo/config.toml.
#
#   tools/build-pi.sh            # every binary, into target/aarch64-unknown-linux-gnu/release/
#
# Every crate but sar-rerun, which converts recordings to Rerun files for viewing on the
# ground (not a vehicle service): Rerun's SDK alone costs about half of a cold build.
#   tools/build-pi.sh --test     # and the tests under emulation
set -euo pipefail
cd "$(dirname "$0")/.."

target=aarch64-unknown-linux-gnu
test=false
case "${1:-}" in
    --test) test=true ;;
    "") ;;
    *) echo "usage: tools/build-pi.sh [--test]" >&2; exit 2 ;;
esac

for tool in aarch64-linux-gnu-gcc aarch64-linux-gnu-g++ qemu-aarch64; do
    command -v "$tool" >/dev/null || { echo "build-pi: $tool is missing: run tools/setup.sh" >&2; exit 1; }
done
rustup target list --installed | grep -qx "$target" \
    || { echo "build-pi: the Rust target $target is missing: run tools/setup.sh" >&2; exit 1; }

./tools/build-ncnn.sh --target "$target"

start=$SECONDS
echo "build-pi: building every binary for $target (all but sar-rerun)"
cargo build --release --workspace --exclude sar-rerun --locked --target "$target"
echo "build-pi: built in $((SECONDS - start)) s"
file target/"$target"/release/sar 2>/dev/null | sed 's/^/build-pi: /' || true

if $test; then
    start=$SECONDS
    # Unit tests of every crate (the pure logic, no processes), then the detector on the
    # Ultralytics fixture frames against the stored x86-64 run. The system tests spawn
    # whole stacks with Python peers: they run natively only.
    echo "build-pi: unit tests under qemu-aarch64"
    cargo test --release --workspace --exclude sar-rerun --locked --target "$target" --lib --bins --no-fail-fast
    echo "build-pi: the detector on the fixture frames under qemu-aarch64"
    cargo test --release --locked --target "$target" -p sar-inference --test across_cpus -- --nocapture
    echo "build-pi: tests under emulation passed in $((SECONDS - start)) s"
fi
