#!/usr/bin/env bash
# System packages the test suite needs that a fresh Debian machine lacks:
# chromium (the browser tests of lot-summary.html / trends.html, driven by Playwright
# with executable_path=/usr/bin/chromium; no browser download).
# Idempotent: installs only what is missing, runs `apt-get update` once, only then.
set -euo pipefail
need=()
[ -x /usr/bin/chromium ] || need+=(chromium)
if [ ${#need[@]} -eq 0 ]; then
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "install-system-deps: missing ${need[*]}; run as root (apt-get)" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -q
apt-get install -y -q --no-install-recommends "${need[@]}"
