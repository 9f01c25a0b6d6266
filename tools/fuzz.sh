#!/usr/bin/env bash
# Runs every fuzz target in fuzz/ (cargo-fuzz, libFuzzer, AddressSanitizer, nightly) from
# the seed corpora in fuzz/seeds/, and prints executions, executions per second and the
# outcome per target. A crash, a hang (10 s on one input) or a sanitizer finding fails the
# run; the input that did it is kept in fuzz/artifacts/TARGET/ (make it a regression test
# in the normal suite, as fuzz/regressions/ are).
#
#   tools/fuzz.sh [--seconds N | --runs N] [TARGET...]
#
# --seconds N: each target for N seconds (CI: 5, a pass over the seeds and past them). --runs N: each target for N inputs (the
# figures in the README: 1000000). Default: --seconds 60. Needs the nightly toolchain and
# cargo-fuzz (tools/setup.sh installs both); builds into $FUZZ_TARGET_DIR (default
# target/fuzz, a build of its own: other flags than the main one).
set -euo pipefail
cd "$(dirname "$0")/.."

limit=(-max_total_time=60); what="60 s each"
targets=()
while [ $# -gt 0 ]; do
    case "$1" in
        --seconds) limit=(-max_total_time="$2"); what="$2 s each"; shift 2 ;;
        --runs) limit=(-runs="$2"); what="$2 inputs each"; shift 2 ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        -*) echo "tools/fuzz.sh: unknown option $1" >&2; exit 2 ;;
        *) targets+=("$1"); shift ;;
    esac
done
[ ${#targets[@]} -gt 0 ] || mapfile -t targets < <(ls fuzz/fuzz_targets | sed 's/\.rs$//')
export CARGO_TARGET_DIR="${FUZZ_TARGET_DIR:-$PWD/target/fuzz}"

cargo +nightly fuzz --version >/dev/null 2>&1 || {
    echo "tools/fuzz.sh: cargo-fuzz on the nightly toolchain is needed (tools/setup.sh installs it)" >&2; exit 2; }
echo "fuzz: building ${#targets[@]} targets (nightly, AddressSanitizer) into $CARGO_TARGET_DIR"
start=$SECONDS
build_log="$(mktemp)"
(cd fuzz && cargo +nightly fuzz build -O >"$build_log" 2>&1) || { tail -60 "$build_log" >&2; exit 1; }
rm -f "$build_log"
echo "fuzz: built in $((SECONDS - start)) s; running $what"

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
failed=0
printf '%-20s %12s %10s %8s  %s\n' target executions exec/s corpus result
for t in "${targets[@]}"; do
    corpus="$work/corpus-$t"
    mkdir -p "$corpus" "fuzz/artifacts/$t"
    cp -r "fuzz/seeds/$t/." "$corpus/" 2>/dev/null || true
    log="$work/$t.log"
    set +e
    (cd fuzz && cargo +nightly fuzz run -O "$t" "$corpus" -- "${limit[@]}" -timeout=10 -rss_limit_mb=2048 \
        -max_len=65536 -print_final_stats=1 -artifact_prefix="artifacts/$t/" >"$log" 2>&1)
    rc=$?
    set -e
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
    files=$(find "$corpus" -type f | wc -l)
    if [ $rc -eq 0 ]; then
        result=ok
    else
        result="FAILED (exit $rc): $(grep -m1 -E '==ERROR: |panicked at|deadly signal|ERROR: libFuzzer' "$log" || echo see log)"
        failed=1
        tail -40 "$log" >&2
    fi
    printf '%-20s %12s %10s %8s  %s\n' "$t" "${execs:-?}" "${rate:-?}" "$files" "$result"
done
[ $failed -eq 0 ] || { echo "fuzz: a target failed; its input is in fuzz/artifacts/" >&2; exit 1; }
echo "fuzz: every target ran clean"
