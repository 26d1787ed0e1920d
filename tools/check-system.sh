#!/usr/bin/env bash
# Check the system libraries that headless rendering needs (DESIGN: EGL + Mesa llvmpipe).
# A missing GL library makes VTK segfault instead of raising, so we check before any Python runs.
# As root, install what is missing; otherwise print the exact apt-get line and fail.
set -euo pipefail
pkgs=(libegl1 libgl1-mesa-dri libgl1 libopengl0)
missing=()
for p in "${pkgs[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
if ((${#missing[@]} == 0)); then
  exit 0
fi
if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null; then
  echo "facevis setup: installing ${missing[*]} (headless OpenGL through EGL and Mesa)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "facevis setup: missing system libraries for headless rendering: ${missing[*]}" >&2
  echo "install them with:  sudo apt-get install -y ${missing[*]}" >&2
  exit 1
fi
