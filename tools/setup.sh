#!/usr/bin/env bash
# Installs everything the stack needs on a fresh Debian machine (idempotent): system
# packages, the Python test peers, and native libraries built from source.
# Packages come by name through apt and pip; nothing is downloaded from elsewhere.
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian packages the build and the tests need: libclang for the v4l bindings, cmake
# to build NCNN, faketime to fetch NCNN's source (see tools/build-ncnn.sh), and DejaVu
# Sans for the text of the mission report (`sar report`); on an x86-64 machine, for the Pi
# build (tools/build-pi.sh), the aarch64 cross compiler and sysroot, and qemu-user to run
# its tests.
need_apt=(libclang-dev cmake faketime fonts-dejavu-core tmux)
cross_host=false
[ "$(uname -m)" = x86_64 ] && cross_host=true
$cross_host && need_apt+=(gcc-aarch64-linux-gnu g++-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user)

if ! command -v cargo >/dev/null; then
    echo "setup: cargo is missing: install the Rust toolchain (rustup) first" >&2
    exit 1
fi

if ((${#need_apt[@]})); then
    missing=()
    for pkg in "${need_apt[@]}"; do
        dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
    done
    if ((${#missing[@]})); then
        echo "setup: installing ${missing[*]}"
        SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
        $SUDO apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
    fi
fi
# Independent test peers from PyPI (pinned): pymavlink speaks MAVLink from outside our code;
# mcap reads our recordings and jsonschema checks their messages against their schemas;
# rerun-sdk (the version ground/rerun writes with) reads the .rrd files; eclipse-zenoh
# (the version of the zenoh crate) plays a ground station for the telemetry.
python_peers=("pymavlink==2.4.50" "mcap==1.6.0" "jsonschema==4.26.0" "rerun-sdk==0.36.3" "eclipse-zenoh==1.10.2")
missing_py=()
for spec in "${python_peers[@]}"; do
    name="${spec%%==*}"; want="${spec##*==}"
    have="$(python3 -c "import importlib.metadata as m; print(m.version('$name'))" 2>/dev/null || true)"
    [ "$have" = "$want" ] || missing_py+=("$spec")
done
if ((${#missing_py[@]})); then
    echo "setup: installing ${missing_py[*]}"
    python3 -m pip install --quiet --disable-pip-version-check "${missing_py[@]}"
fi

# The Rust standard library for the Pi 5 (rustup fetches it by name).
if $cross_host && ! rustup target list --installed | grep -qx aarch64-unknown-linux-gnu; then
    echo "setup: adding the Rust target aarch64-unknown-linux-gnu (for tools/build-pi.sh)"
    rustup target add aarch64-unknown-linux-gnu
fi

# NCNN, built from its PyPI source distribution into .ncnn/ (static, CPU only).
./tools/build-ncnn.sh

# The fuzz pass (tools/fuzz.sh): cargo-fuzz (pinned) on the nightly toolchain, which
# libFuzzer and the sanitizers need. The machine image carries a nightly; rustup adds one
# where it does not.
if ! rustup run nightly rustc --version >/dev/null 2>&1; then
    echo "setup: installing the nightly toolchain (for the fuzz pass)"
    rustup toolchain install nightly --profile minimal
fi
if [ "$(cargo fuzz --version 2>/dev/null)" != "cargo-fuzz 0.13.2" ]; then
    echo "setup: installing cargo-fuzz 0.13.2 (a few minutes)"
    cargo install --quiet --locked cargo-fuzz --version 0.13.2
fi

# The Debian packages (tools/package.sh): cargo-deb (pinned).
if [ "$(cargo deb --version 2>/dev/null)" != "cargo-deb 3.8.0" ]; then
    echo "setup: installing cargo-deb 3.8.0 (a few minutes)"
    cargo install --quiet --locked cargo-deb --version 3.8.0
fi

echo "setup: ready"
