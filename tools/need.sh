#!/usr/bin/env bash
# Installs the distribution's packages named as arguments when their
# command is missing (package:command, or the package's own name), so a
# test on a fresh machine has what it runs. Needs root and apt-get.
#   tools/need.sh strace mosquitto:mosquitto mosquitto-clients:mosquitto_sub
set -euo pipefail
missing=()
for spec in "$@"; do
    pkg=${spec%%:*}
    cmd=${spec#*:}
    command -v "$cmd" >/dev/null 2>&1 || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
    echo "need.sh: ${missing[*]} missing; install them (apt-get install ${missing[*]})" >&2
    exit 1
fi
# One installer at a time: tests run in parallel.
exec 9>/tmp/fdi-need.lock
flock 9
export DEBIAN_FRONTEND=noninteractive
apt-get install -y -qq "${missing[@]}" >/dev/null 2>&1 \
    || { apt-get update -qq >/dev/null && apt-get install -y -qq "${missing[@]}" >/dev/null; }
