#!/usr/bin/env bash
# System packages the test suite needs that a fresh Debian machine lacks:
# libharfbuzz-subset0 (font subsetting of the PDFs) and chromium (the browser tests of lot-summary.html / trends.html, driven by Playwright
# with executable_path=/usr/bin/chromium; no browser download) and poppler-utils (pdftotext:
# tests/test_plot_lettering.py compares word positions in the rendered certificates).
# Idempotent: installs only what is missing, runs `apt-get update` once, only then.
set -euo pipefail
# --runtime: only what issuing certificates needs (make run / make batch), not the browser
need=()
[ "${1:-}" = "--runtime" ] || [ -x /usr/bin/chromium ] || need+=(chromium)
[ "${1:-}" = "--runtime" ] || command -v pdftotext >/dev/null || need+=(poppler-utils)
# HarfBuzz's subset library: WeasyPrint subsets the certificate fonts with it when it is
# there (with fontTools otherwise): the PDF bytes depend on which, so every machine that
# issues or re-verifies certificates has it (docs/certificates.md, reproducibility)
dpkg-query -W -f='${Status}' libharfbuzz-subset0 2>/dev/null | grep -q "ok installed" \
    || need+=(libharfbuzz-subset0)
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
