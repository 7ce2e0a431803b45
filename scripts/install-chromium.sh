#!/usr/bin/env bash
# Debian's Chromium, for the browser tests of the replay pages and the report (headless, driven
# over the DevTools protocol). Installs it when missing and this user can (root, apt-get); exits
# non-zero when no Chromium is there afterwards. COLMIN_CHROMIUM names another binary.
set -euo pipefail
found() {
  if [ -n "${COLMIN_CHROMIUM:-}" ]; then [ -x "$COLMIN_CHROMIUM" ]; return; fi
  command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 \
    || command -v google-chrome >/dev/null 2>&1 || [ -x /usr/bin/chromium ]
}
if found; then
  exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null
  apt-get install -y -qq --no-install-recommends chromium >/dev/null
fi
found
