#!/usr/bin/env bash
# Runs every cargo-fuzz target in fuzz/ for SECONDS each (default 60), one
# after the other, and prints one line per target:
#
#   target  executions  exec/s  corpus  result (ok, or the crash artifact)
#
# Exits non-zero if any target crashed (or timed out, or ran out of memory).
# Usage (from any directory): bash tools/fuzz.sh [SECONDS]
#
# All targets are built once (`cargo fuzz build`), then each built binary is
# run directly: `cargo fuzz run` would rebuild whenever a source changed in
# between, and rebuild again after a crash to print the input.
#
# Each target fuzzes a working copy of its seeds in fuzz/target/corpus/<t>
# (kept between runs, ignored by git), so the checked-in seeds in
# fuzz/corpus/<t> stay small. Crash inputs land in fuzz/artifacts/<t>/;
# reproduce one with
#   cd fuzz && cargo +nightly fuzz run -O -a <t> artifacts/<t>/<file>
# and shrink it with `cargo +nightly fuzz tmin -O -a <t> artifacts/<t>/<file>`.
#
# Environment: FUZZ_TOOLCHAIN (default nightly), FUZZ_TIMEOUT (seconds one
# input may take before it counts as a hang, default 10).
set -euo pipefail

secs="${1:-60}"
if ! [[ "$secs" =~ ^[0-9]+$ ]] || (( secs == 0 )); then
    echo "usage: bash tools/fuzz.sh [SECONDS]   (a positive whole number, default 60)" >&2
    exit 2
fi
toolchain="${FUZZ_TOOLCHAIN:-nightly}"
timeout_s="${FUZZ_TIMEOUT:-10}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
fuzz_dir="$root/fuzz"
# Release build with debug assertions and overflow checks: an overflowing
# counter is a crash here, as it is in the crates' debug tests.
build_flags=(-O -a)

if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "fuzz.sh: installing cargo-fuzz" >&2
    cargo install --locked cargo-fuzz
fi

cd "$fuzz_dir"
mapfile -t targets < <(cargo "+$toolchain" fuzz list)
if (( ${#targets[@]} == 0 )); then
    echo "fuzz.sh: no fuzz targets in $fuzz_dir" >&2
    exit 1
fi

echo "fuzz.sh: building ${#targets[@]} targets" >&2
cargo "+$toolchain" fuzz build "${build_flags[@]}"

# Where cargo fuzz build put the binaries: <target dir>/<host triple>/release.
target_dir="$(cargo metadata --format-version 1 --no-deps --manifest-path "$fuzz_dir/Cargo.toml" |
    sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')"
host="$(rustc "+$toolchain" -vV | sed -n 's/^host: //p')"
bin_dir="${target_dir:-$fuzz_dir/target}/$host/release"
# cargo fuzz run sets this too: ODR reports are false positives for Rust code.
export ASAN_OPTIONS="${ASAN_OPTIONS:+$ASAN_OPTIONS:}detect_odr_violation=0"

work="$fuzz_dir/target/corpus"
logs="$fuzz_dir/target/fuzz-logs"
mkdir -p "$work" "$logs"

rows=()
failed=0
for t in "${targets[@]}"; do
    mkdir -p "$work/$t" "$fuzz_dir/artifacts/$t"
    if [[ -d "$fuzz_dir/corpus/$t" ]]; then
        find "$fuzz_dir/corpus/$t" -maxdepth 1 -type f -exec cp -f {} "$work/$t/" \;
    fi
    log="$logs/$t.log"
    echo "fuzz.sh: $t for ${secs}s (log: $log)" >&2
    rc=0
    if [[ ! -x "$bin_dir/$t" ]]; then
        echo "fuzz.sh: $bin_dir/$t was not built" >&2
        exit 1
    fi
    "$bin_dir/$t" -artifact_prefix="$fuzz_dir/artifacts/$t/" -max_total_time="$secs" \
        -timeout="$timeout_s" -print_final_stats=1 "$work/$t" >"$log" 2>&1 || rc=$?

    execs="$(sed -n 's/^stat::number_of_executed_units: *\([0-9]*\).*/\1/p' "$log" | tail -n 1)"
    if [[ -z "$execs" ]]; then
        # No final stats (killed hard): the last status line's count.
        execs="$(sed -n 's/^#\([0-9][0-9]*\).*/\1/p' "$log" | tail -n 1)"
    fi
    execs="${execs:-0}"
    rate="$(sed -n 's/^stat::average_exec_per_sec: *\([0-9]*\).*/\1/p' "$log" | tail -n 1)"
    rate="${rate:-0}"
    corpus="$(find "$work/$t" -maxdepth 1 -type f | wc -l | tr -d ' ')"

    if (( rc == 0 )); then
        result="ok"
    else
        failed=1
        artifact="$(sed -n 's/.*Test unit written to \([^ ]*\).*/\1/p' "$log" | tail -n 1)"
        if [[ -n "$artifact" ]]; then
            case "$artifact" in
                /*) ;;
                *) artifact="$fuzz_dir/$artifact" ;;
            esac
            result="CRASH $artifact"
        else
            result="FAILED (exit $rc, no artifact; see $log)"
        fi
    fi
    rows+=("$(printf '%-16s %12s %8s %7s  %s' "$t" "$execs" "$rate" "$corpus" "$result")")
done

printf '%-16s %12s %8s %7s  %s\n' target executions exec/s corpus result
printf '%s\n' "${rows[@]}"
if (( failed )); then
    echo "fuzz.sh: at least one target failed; logs in $logs" >&2
    exit 1
fi
