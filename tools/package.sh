#!/usr/bin/env bash
# Builds the Debian package of the FDI system with cargo-deb and prints the
# path of the .deb on its last line (target/debian/fdi_<version>_<arch>.deb).
#
# Usage (from any directory): bash tools/package.sh [--no-build]
#
#   --no-build   package the release binaries already in target/release
#                (e.g. right after `cargo test --release`); without it they
#                are built first with `cargo build --release --workspace --bins`.
#
# What goes into the package, and where, is [package.metadata.deb] in the
# root Cargo.toml; the units, udev rule, tmpfiles entry, default config and
# maintainer scripts are in packaging/. cargo-deb always runs with
# --no-build, so the binaries packaged are exactly the workspace's release
# binaries (cargo-deb's own build would build only the root package's).
set -euo pipefail

build=1
for arg in "$@"; do
    case "$arg" in
        --no-build) build=0 ;;
        -h | --help)
            sed -n '2,10p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
            exit 0
            ;;
        *)
            echo "package.sh: unknown argument $arg (usage: bash tools/package.sh [--no-build])" >&2
            exit 2
            ;;
    esac
done

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

if ! cargo deb --version >/dev/null 2>&1; then
    echo "package.sh: installing cargo-deb" >&2
    cargo install cargo-deb --locked
fi

if ((build)); then
    cargo build --release --workspace --bins
fi
for b in fdi acquisition estimator classifier board-sim plant-link; do
    if [[ ! -x "target/release/$b" ]]; then
        echo "package.sh: target/release/$b is missing; run without --no-build" >&2
        exit 1
    fi
done

# --strip: the release profile keeps line tables (debug = 1), which cargo-deb
# would otherwise package: 190 MB installed (a 33 MB .deb) instead of 29 MB
# (4.5 MB). Only the packaged copies are stripped, not target/release.
# cargo-deb prints the path of the .deb it wrote as its last line of stdout.
deb="$(cargo deb --no-build --strip | tail -n 1)"
if [[ ! -f "$deb" ]]; then
    echo "package.sh: cargo deb did not report a .deb (got: $deb)" >&2
    exit 1
fi
echo "$deb"
