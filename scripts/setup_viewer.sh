#!/usr/bin/env bash
# What the viewer and its test need (viewer/, tests/test_viewer.py): Debian's Chromium, and
# viewer/node_modules from the lockfile (`npm ci`: three and playwright-core, no browser download).
#
#   bash scripts/setup_viewer.sh           # apt-get chromium when missing and root; npm ci when needed
#   bash scripts/setup_viewer.sh --no-apt  # only npm ci (what `make test` and `make viewer` run)
#
# It never fails the caller: what it cannot install it names in one line, and the viewer test
# then skips with its reason.
set -uo pipefail
cd "$(dirname "$0")/.."
apt=1
[ "${1:-}" = "--no-apt" ] && apt=0

if [ "$apt" = 1 ] && [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup_viewer: installing Debian's chromium"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } >/dev/null 2>&1 \
      || echo "setup_viewer: apt-get install chromium failed; the viewer test will be skipped"
  else
    echo "setup_viewer: /usr/bin/chromium is missing and this is not root with apt-get; the viewer test will be skipped"
  fi
fi

if ! command -v npm >/dev/null 2>&1; then
  echo "setup_viewer: npm is not installed; the viewer test will be skipped"
elif [ ! -d viewer/node_modules/three ] || [ ! -d viewer/node_modules/playwright-core ] \
     || [ viewer/package-lock.json -nt viewer/node_modules/.package-lock.json ]; then
  (cd viewer && npm ci --no-audit --no-fund --loglevel=error) || echo "setup_viewer: npm ci failed in viewer/"
fi
exit 0
