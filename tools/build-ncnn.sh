#!/usr/bin/env bash
# Builds NCNN (static, CPU only, only the layers a YOLOv8 export needs) into .ncnn/ from the
# source distribution on PyPI, fetched by name through pip. Idempotent: does nothing when
# .ncnn/ already holds this version.
#
#   tools/build-ncnn.sh                                   # for this machine, into .ncnn/
#   tools/build-ncnn.sh --target aarch64-unknown-linux-gnu  # for the Pi 5, into
#                                                         # .ncnn-aarch64-unknown-linux-gnu/
#
# The aarch64 build uses Debian's cross compiler (g++-aarch64-linux-gnu). Its baseline is
# armv8-a, so the library also runs on a Pi 4; NCNN's ARM82 options (on by default) add
# armv8.2-a kernels (fp16 storage and arithmetic, dot product) that it picks at run time
# on a CPU that has them, as the Pi 5's Cortex-A76 does.
#
# Why this way: Debian has no ncnn package, nothing may be fetched from outside the package
# registries, and the PyPI sdist carries NCNN's full C++ source. Its setup.py stamps the
# current date into the version, so pip refuses the download unless the clock says the
# release day; faketime (Debian) provides that for the one pip call.
set -euo pipefail
cd "$(dirname "$0")/.."

version=20261020
target=""
case "${1:-}" in
    --target) target="${2:?--target needs a Rust target triple}" ;;
    "") ;;
    *) echo "usage: tools/build-ncnn.sh [--target aarch64-unknown-linux-gnu]" >&2; exit 2 ;;
esac
cross_flags=()
case "$target" in
    "") prefix="$PWD/.ncnn" ;;
    aarch64-unknown-linux-gnu)
        prefix="$PWD/.ncnn-$target"
        command -v aarch64-linux-gnu-g++ >/dev/null \
            || { echo "ncnn: aarch64-linux-gnu-g++ is missing (apt install g++-aarch64-linux-gnu)" >&2; exit 1; }
        cross_flags=(-DCMAKE_SYSTEM_NAME=Linux -DCMAKE_SYSTEM_PROCESSOR=aarch64
            -DCMAKE_C_COMPILER=aarch64-linux-gnu-gcc -DCMAKE_CXX_COMPILER=aarch64-linux-gnu-g++
            -DCMAKE_FIND_ROOT_PATH=/usr/aarch64-linux-gnu -DCMAKE_FIND_ROOT_PATH_MODE_PROGRAM=NEVER
            -DCMAKE_FIND_ROOT_PATH_MODE_LIBRARY=ONLY -DCMAKE_FIND_ROOT_PATH_MODE_INCLUDE=ONLY)
        ;;
    *) echo "ncnn: no cross build set up for $target (only aarch64-unknown-linux-gnu)" >&2; exit 2 ;;
esac
# x86-64: NCNN picks its kernels at run time by instruction set. The AVX-512 ones sum in
# another order than the AVX2/FMA ones every x86-64 machine of this kind has (scores
# differ by about 1e-6), and a lock-step mission can amplify that into another flight. They
# are left out (and the VNNI ones, int8 only), so an EPYC with AVX-512 runs the same
# kernels as one without; whether the last bits then agree also depends on the CPU's
# approximate instructions (rcp, rsqrt), which qemu does not model
# (`the_detectors_boxes_differ_by_rounding_only_between_instruction_sets`). A CPU without
# AVX2/FMA still runs, on the SSE kernels.
# aarch64: the Pi 5's Cortex-A76 has fp16 arithmetic and dot product (armv8.2-a) but none
# of fp16fml, bf16, i8mm or SVE. Their kernels are left out: a quarter of the cross build,
# and NCNN then runs the A76's kernels on any aarch64 CPU, qemu's included (the emulated
# tests run as a Cortex-A76 too: .cargo/config.toml).
isa_flags=()
kernels="all"
if [ "$target" = aarch64-unknown-linux-gnu ]; then
    isa_flags=(-DNCNN_ARM82FP16FML=OFF -DNCNN_ARM84BF16=OFF -DNCNN_ARM84I8MM=OFF -DNCNN_ARM86SVE=OFF)
    kernels="a76"
fi
if [ -z "$target" ] && [ "$(uname -m)" = x86_64 ]; then
    isa_flags=(-DNCNN_AVX512=OFF -DNCNN_AVX512VNNI=OFF -DNCNN_AVX512BF16=OFF -DNCNN_AVX512FP16=OFF
        -DNCNN_AVXVNNI=OFF -DNCNN_AVXVNNIINT8=OFF -DNCNN_AVXVNNIINT16=OFF -DNCNN_AVXNECONVERT=OFF)
    kernels="avx2"
fi
stamp="$prefix/.built-$version-$kernels"
[ -f "$stamp" ] && { echo "ncnn: $version already built in $prefix"; exit 0; }

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
echo "ncnn: fetching the source of ncnn==1.0.$version from PyPI"
(cd "$work" && faketime '2026-10-20 12:00:00' python3 -m pip download --quiet --disable-pip-version-check \
    --no-deps --no-binary ncnn "ncnn==1.0.$version" -d .)
tar -xzf "$work/ncnn-1.0.$version.tar.gz" -C "$work"
src="$work/ncnn-1.0.$version"

# The layers an Ultralytics YOLOv8 NCNN export uses, plus the ones NCNN creates inside
# (Packing, Cast, Padding, Flatten, Crop) and Scale/Bias, which substract_mean_normalize
# creates for the input normalisation. Every other layer is switched off to save build time.
keep=" Input Convolution ConvolutionDepthWise Pooling Swish Sigmoid ReLU Split Concat Slice Crop
       Interp Reshape Permute Flatten Softmax BinaryOp UnaryOp Eltwise MemoryData Scale Bias
       Padding Noop Cast Packing Gemm InnerProduct "
layer_flags=()
for name in $(sed -n 's/^ncnn_add_layer(\([A-Za-z0-9_]*\).*/\1/p' "$src/src/CMakeLists.txt"); do
    if [[ "$keep" == *" $name "* ]]; then layer_flags+=("-DWITH_LAYER_${name,,}=ON"); else layer_flags+=("-DWITH_LAYER_${name,,}=OFF"); fi
done

jobs="$(nproc)"
echo "ncnn: building ${target:-for this machine} with $jobs jobs (a few minutes)"
cmake -S "$src" -B "$work/build" "${cross_flags[@]}" -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX="$prefix" \
    -DNCNN_VERSION="$version" -DNCNN_SHARED_LIB=OFF -DNCNN_VULKAN=OFF -DNCNN_BUILD_TOOLS=OFF \
    -DNCNN_BUILD_EXAMPLES=OFF -DNCNN_BUILD_BENCHMARK=OFF -DNCNN_BUILD_TESTS=OFF -DNCNN_PYTHON=OFF \
    -DNCNN_INT8=OFF -DNCNN_BF16=OFF -DNCNN_PIXEL_DRAWING=OFF -DNCNN_PIXEL_ROTATE=OFF \
    -DNCNN_PIXEL_AFFINE=OFF "${isa_flags[@]}" "${layer_flags[@]}" >"$work/cmake.log" 2>&1 \
    || { cat "$work/cmake.log" >&2; exit 1; }
# Progress every 10 %; the compiler's chatter goes to a log shown only on failure.
cmake --build "$work/build" -j "$jobs" 2>&1 | tee "$work/build.log" \
    | awk -F'[][%]' '/^\[ *[0-9]+%\]/ { p = $2 + 0; if (p >= next_p) { print "ncnn: " p " %"; next_p = p - p % 10 + 10 } }' \
    || { tail -40 "$work/build.log" >&2; echo "ncnn: build failed" >&2; exit 1; }
rm -rf "$prefix"
cmake --install "$work/build" >/dev/null
touch "$stamp"
echo "ncnn: installed $version in $prefix"
