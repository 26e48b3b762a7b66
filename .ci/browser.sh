#!/bin/sh
# Install Debian's chromium for tests/test_browser.py (the leaderboard page in a headless
# browser). Does nothing when chromium is already there. Needs root (apt-get).
set -eu
if command -v chromium >/dev/null 2>&1; then
    echo "chromium present: $(chromium --version 2>/dev/null || echo unknown version)"
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update
apt-get install -y chromium
chromium --version
