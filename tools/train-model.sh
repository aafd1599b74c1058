#!/usr/bin/env bash
# Regenerates the classifier's default model, classifier/models/default.toml,
# from board-sim's paper motor: `classifier train` on the live pipeline's
# estimates of runs in every class.
#
# Usage (from any directory): bash tools/train-model.sh [OUTPUT]   (default: classifier/models/default.toml)
#
# For each class c (0–4) and each seed (101–104) it runs, in fast mode
# (`fdi demo --fast`): c from the start (the motor settled in c) and, for
# every other class a, a → c at 60 s (c as it looks after a change: the
# winding still hot or cold from a). Each run lasts 360 s of motor time;
# its first 65 s are left out (the start, the change and its first
# seconds), the rest of its diagnosis log is labelled c. Features: R̂₂₀
# normalised by K̂_E (r20_norm_ohm) and the mean motor current (i_mean_a).
# About a minute on two cores. The runs go to target/train-model/.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:-$root/classifier/models/default.toml}"
work="$root/target/train-model"
cd "$root"
cargo build --release --workspace --bins --quiet
bin="$root/target/release"
rm -rf "$work"
mkdir -p "$work"

labeled=()
for c in 0 1 2 3 4; do
    for a in 0 1 2 3 4; do
        for seed in 101 102 103 104; do
            name="c${c}-from${a}-s${seed}"
            scenario="$work/$name.toml"
            {
                echo "duration_s = 360.0"
                echo "[[fault]]"
                echo "at_s = 0.0"
                echo "class = $a"
                echo "[[fault]]"
                echo "at_s = 60.0"
                echo "class = $c"
            } >"$scenario"
            "$bin/fdi" demo --fast --no-plots --screen off --scenario "$scenario" \
                --seed "$seed" --out "$work/$name" >"$work/$name.out" 2>&1 ||
                { echo "train-model.sh: run $name failed; see $work/$name.out" >&2; exit 1; }
            labeled+=(--labeled "$c=$work/$name/diagnosis.csv")
        done
    done
done

"$bin/classifier" train --features r20n,i --skip-s 65 --output "$out.tmp" "${labeled[@]}"
# name the classes as the paper does, and say where the numbers come from
{
    echo "# The default model: trained by tools/train-model.sh (classifier train) on"
    echo "# board-sim's paper motor, 4 seeds x 5 classes x (settled + after a change from each other class)."
    sed -e 's/^description = .*//' "$out.tmp" | awk '
        BEGIN { n = 0; split("fault free|+2 Ω on a phase|+4 Ω on a phase|+1 kg load|+2 kg load", names, "|") }
        /^\[\[class\]\]/ { print; n++; print "name = \"" names[n] "\""; next }
        /^name = / { next }
        { print }'
} >"$out"
rm -f "$out.tmp"
echo "wrote $out"
