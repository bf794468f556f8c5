#!/usr/bin/env bash
# Install prospect_flow into ./.venv with what it needs from the system.
# usage: bash scripts/setup.sh [--dev]     (--dev adds the test and lint tools)
set -euo pipefail
cd "$(dirname "$0")/.."

extras=""
[ "${1:-}" = "--dev" ] && extras="[dev]"

python=${PYTHON:-python3}
"$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || { echo "setup: prospect_flow needs Python >= 3.11 (found $("$python" --version))" >&2; exit 1; }

# system packages: libusb-1.0 (open3d loads it at import); with --dev, iproute2 (the multi-host
# test makes network namespaces) and Node.js with npm (Foxglove's TypeScript MCAP reader in tests)
need=()
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || need+=(libusb-1.0-0)
[ -n "$extras" ] && ! command -v ip >/dev/null && need+=(iproute2)
[ -n "$extras" ] && ! command -v npm >/dev/null && need+=(nodejs npm)
if [ ${#need[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null; then
    sudo=""; [ "$(id -u)" -ne 0 ] && sudo="sudo"
    echo "setup: installing ${need[*]}" >&2
    $sudo apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "setup: install ${need[*]} with your system's package manager" >&2
    exit 1
  fi
fi

[ -x .venv/bin/python ] || "$python" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
.venv/bin/python -m pip install -q -e ".${extras}"
if [ -n "$extras" ]; then  # the pinned TypeScript reader (tests/ts_reader/package-lock.json)
  (cd tests/ts_reader && npm ci --silent --no-audit --no-fund)
fi
