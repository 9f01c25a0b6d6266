#!/usr/bin/env bash
# Makes the `sar` Debian package (cargo-deb; the layout is in ground/cli/Cargo.toml) from
# binaries already built, into target/debian/sar_<version>-1_<arch>.deb.
#
#   tools/package.sh                                   # x86-64 (after cargo build --release)
#   tools/package.sh --target aarch64-unknown-linux-gnu  # arm64, for the Pi (after tools/build-pi.sh)
#   tools/package.sh --check   # both (after tools/build-pi.sh --test, whose opt-level 1
#                              # binaries the arm64 one is made of); checks the arm64 one's
#                              # contents, and installs the x86-64 one here with dpkg -i,
#                              # checks it and removes it (root or sudo; CI does this)
set -euo pipefail
cd "$(dirname "$0")/.."

target=""
check=false
while (($#)); do
    case "$1" in
        --target) target="${2:?--target needs a Rust target triple}"; shift 2 ;;
        --check) check=true; shift ;;
        *) echo "usage: tools/package.sh [--target TRIPLE] [--check]" >&2; exit 2 ;;
    esac
done
die() { echo "package: $*" >&2; exit 1; }

# The installed config is deploy/'s with absolute paths: the unit runs in /var/lib/sar.
stage=target/package
mkdir -p "$stage"
sed -e 's|^scenario = "deploy/scenarios/|scenario = "/etc/sar/scenarios/|' \
    -e 's|^model = "models/|model = "/usr/share/sar/models/|' \
    -e 's|^dir = "recordings/runs"|dir = "/var/lib/sar/recordings"|' \
    deploy/sar.toml >"$stage/sar.toml"
sed -e 's|"deploy/sar.toml"|"/etc/sar/sar.toml"|g' deploy/launch.toml >"$stage/launch.toml"
# A rewrite that missed (deploy/sar.toml changed shape) would ship a config naming
# paths of a checkout: refuse to package it.
for want in /etc/sar/scenarios/paper.toml /usr/share/sar/models/yolov8n-sar /var/lib/sar/recordings; do
    grep -q "= \"$want\"" "$stage/sar.toml" || die "the installed sar.toml does not name $want: update tools/package.sh"
done
! grep -q '"deploy/' "$stage/launch.toml" || die "the installed launch.toml still names deploy/: update tools/package.sh"

# The package for a target ("" for this machine's), made from binaries already built.
# $2: the cargo profile the binaries were built with (default release).
make_deb() {
    local args=(-p sar-cli --no-build --output target/debian/ --profile "${2:-release}" "${fast[@]}") deb
    # Cross-built for the vehicle: the base package; for this machine: the `ground`
    # variant, which adds sar-rerun (ground/cli/Cargo.toml).
    if [ -n "$1" ]; then args+=(--target "$1"); else args+=(--variant ground); fi
    deb="$(cargo deb --quiet "${args[@]}" | tail -1)"
    [ -f "$deb" ] || die "cargo deb made no package"
    echo "package: $deb ($(du -h "$deb" | cut -f1))" >&2
    echo "$deb"
}

# The check's packages are thrown away: compress them fast.
fast=()
$check && fast=(--fast)
if ! $check; then
    make_deb "$target" >/dev/null
    exit 0
fi
[ -z "$target" ] || die "--check makes both packages: no --target with it"

# The Pi's package: its architecture, and every binary, the unit, the config and the model in it.
# Its binaries are the emulated profile's (tools/build-pi.sh --test): the same code as the
# release build, compiled at opt-level 1 to keep CI short.
arm="$(make_deb aarch64-unknown-linux-gnu emulated)"
[ "$(dpkg-deb --field "$arm" Architecture)" = arm64 ] || die "$arm: not an arm64 package"
contents="$(dpkg-deb --contents "$arm")"
for f in $(sed -n 's|^ *\["target/release/\([^"]*\)".*|usr/bin/\1|p' ground/cli/Cargo.toml) \
    etc/sar/sar.toml etc/sar/launch.toml etc/sar/scenarios/paper.toml \
    usr/share/sar/models/yolov8n-sar/model.ncnn.param usr/share/sar/models/yolov8n-sar/model.ncnn.bin \
    usr/share/sar/models/yolov8n-sar/metadata.yaml usr/lib/systemd/system/sar.service; do
    grep -q " \./$f\$" <<<"$contents" || die "$arm has no /$f"
done
dpkg-deb --ctrl-tarfile "$arm" | tar -t | grep -q postinst || die "$arm has no postinst"
sar_arm="$(mktemp -d)"
dpkg-deb --extract "$arm" "$sar_arm"
head -c 20 "$sar_arm/usr/bin/sar-inference" | od -An -tx1 | grep -q "7f 45 4c 46 02 01 01 00" \
    || die "sar-inference in $arm is not a 64-bit ELF"
[ "$(od -An -j18 -N2 -tu2 "$sar_arm/usr/bin/sar-inference" | tr -d ' ')" = 183 ] \
    || die "sar-inference in $arm is not for aarch64 (ELF machine 183)"
rm -rf "$sar_arm"
echo "package: $arm holds $(grep -c '^-' <<<"$contents") files, binaries for aarch64"

deb="$(make_deb "")"
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
if dpkg -s sar >/dev/null 2>&1; then die "a sar package is already installed here: --check will not replace it"; fi
echo "package: installing $deb"
$SUDO dpkg -i "$deb"
trap '$SUDO dpkg -P sar >/dev/null 2>&1 || true' EXIT
# What a Pi user relies on after `dpkg -i`:
/usr/bin/sar config check /etc/sar/sar.toml
id -nG sar | tr ' ' '\n' | grep -qx dialout || die "the sar user is not in dialout"
id -nG sar | tr ' ' '\n' | grep -qx video || die "the sar user is not in video"
[ "$(stat -c %U /var/lib/sar)" = sar ] || die "/var/lib/sar is not the sar user's"
unit="$(dpkg -L sar | grep '/systemd/system/sar.service$')" || die "no systemd unit in the package"
grep -q '^ExecStart=/usr/bin/sar-supervisor --manifest /etc/sar/launch.toml' "$unit" || die "$unit: unexpected ExecStart"
dpkg-query -W -f='${Conffiles}\n' sar | grep -q /etc/sar/sar.toml || die "/etc/sar/sar.toml is not a conffile"
/usr/bin/sar detect --model /usr/share/sar/models/yolov8n-sar tests/fixtures/ultralytics/000006.png | head -3
# An edited config survives removal; purging removes it and every installed file.
echo "# edited by the operator" | $SUDO tee -a /etc/sar/sar.toml >/dev/null
$SUDO dpkg -r sar
grep -q "edited by the operator" /etc/sar/sar.toml || die "dpkg -r lost the edited /etc/sar/sar.toml"
for f in /usr/bin/sar /usr/bin/sar-supervisor /usr/share/sar "$unit"; do
    [ ! -e "$f" ] || die "$f is left after dpkg -r"
done
$SUDO dpkg -P sar
[ ! -e /etc/sar/sar.toml ] || die "/etc/sar/sar.toml is left after dpkg -P"
trap - EXIT
echo "package: installed, checked and removed cleanly"
