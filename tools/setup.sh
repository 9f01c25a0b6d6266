#!/usr/bin/env bash
# Installs everything the stack needs on a fresh Debian machine (idempotent): system
# packages, the Python test peers, and native libraries built from source.
# Packages come by name through apt and pip; nothing is downloaded from elsewhere.
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian packages the build and the tests need.
need_apt=()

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
echo "setup: ready"
