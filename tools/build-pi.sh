#!/usr/bin/env bash
# Cross-builds the stack for the Raspberry Pi 5 (aarch64-unknown-linux-gnu) on an x86-64
# Debian machine, and with --test runs the libraries' unit tests and the inference check
# on the committed model under qemu-user. tools/setup.sh installs what it needs
# (the rustup target, Debian's aarch64 cross compiler and sysroot, qemu-user); the linker,
# the C compilers, bindgen's sysroot and the qemu runner are set in .cargo/config.toml.
#
#   tools/build-pi.sh            # every binary, into target/aarch64-unknown-linux-gnu/release/
#   tools/build-pi.sh --test     # CI: the same at opt-level 1 (the `emulated` profile, into
#                                # …/emulated/), and the tests under emulation
#
# Every crate but sar-rerun, which converts recordings to Rerun files for viewing on the
# ground (not a vehicle service), and the system tests, which spawn whole stacks with Python
# peers and run natively only (they use sar-rerun too): Rerun's SDK alone costs about half
# of a cold build.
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

# The vehicle's crates.
crates=(--workspace --exclude sar-rerun --exclude sar-system-tests)
profile=release
$test && profile=emulated
start=$SECONDS
echo "build-pi: building every binary for $target (profile $profile; all but sar-rerun and the system tests)"
cargo build --profile "$profile" "${crates[@]}" --locked --target "$target"
echo "build-pi: built in $((SECONDS - start)) s"
file "${CARGO_TARGET_DIR:-target}/$target/$profile/sar" 2>/dev/null | sed 's/^/build-pi: /' || true

if $test; then
    start=$SECONDS
    # The libraries' unit tests (the pure logic: what float maths and the target's
    # alignment could change), then the detector on the Ultralytics fixture frames against
    # the stored x86-64 run. Both with the same crates, so that cargo resolves the same
    # features and builds nothing twice. The node tests in each service's main.rs (the same
    # logic behind the bus, in both modes) run natively only: they check wiring, not
    # arithmetic, and building and running nine more test binaries under emulation was
    # about a fifth of CI (the inference node's alone made seven forward passes, 398 s).
    echo "build-pi: the libraries' unit tests under qemu-aarch64"
    cargo test --profile "$profile" "${crates[@]}" --locked --target "$target" --lib --no-fail-fast
    echo "build-pi: the detector on the fixture frames under qemu-aarch64"
    cargo test --profile "$profile" "${crates[@]}" --locked --target "$target" --test across_cpus -- --nocapture
    echo "build-pi: tests under emulation passed in $((SECONDS - start)) s"
fi
