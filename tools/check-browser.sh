#!/usr/bin/env bash
# The browser the viewer's end-to-end tests drive: Debian's chromium (Playwright's own download does not
# work offline). As root, install it when missing; otherwise print the apt-get line (those tests then skip).
set -euo pipefail
if command -v chromium >/dev/null || command -v chromium-browser >/dev/null; then
  exit 0
fi
if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null; then
  echo "facevis setup: installing chromium (the viewer's browser tests run in headless Chromium)"
  export DEBIAN_FRONTEND=noninteractive
  if ! { apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium; }; then
    echo "facevis setup: could not install chromium: the viewer's browser tests will be skipped" >&2
  fi
else
  echo "facevis setup: no chromium: the viewer's browser tests will be skipped" >&2
  echo "install it with:  sudo apt-get install -y chromium" >&2
fi
