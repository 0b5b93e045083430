#!/usr/bin/env bash
# Set up everything robot-runtime and its tests need, in ./.venv. Safe to run again: it only adds what is missing.
#   bash tools/install.sh           # Debian packages (espeak-ng, PortAudio, Chromium, gcc) + venv + pinned packages
#   NO_APT=1 bash tools/install.sh  # skip the Debian packages (no root); the tests that need them skip
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3

if [ -z "${NO_APT:-}" ] && command -v apt-get >/dev/null; then
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  need=()
  for pkg in espeak-ng libportaudio2 chromium chromium-driver gcc libc6-dev; do
    dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
  done
  if [ ${#need[@]} -gt 0 ]; then
    echo "install.sh: apt-get install ${need[*]}" >&2
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "install.sh: creating .venv with $PY" >&2
  "$PY" -m venv .venv
fi
stamp=.venv/.installed-$(cat pyproject.toml requirements.lock | sha256sum | cut -c1-16)
if [ ! -e "$stamp" ]; then
  # torch 2.14.1 is a CUDA build: with its NVIDIA libraries the venv takes ~7.5 GB. Say so up front rather than
  # let pip stop half-way with "No space left on device".
  need_kb=$((8 * 1024 * 1024 - $(du -sk .venv | cut -f1)))
  free_kb=$(df -Pk .venv | awk 'NR==2 {print $4}')
  if [ "$need_kb" -gt "$free_kb" ]; then
    echo "install.sh: .venv needs ~$((need_kb / 1048576 + 1)) GB more disk, only $((free_kb / 1048576)) GB free on $(df -P .venv | awk 'NR==2 {print $6}')" >&2
    exit 1
  fi
  echo "install.sh: installing pinned packages (first time: a few minutes; torch is large)" >&2
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -c requirements.lock -e ".[test]"
  rm -f .venv/.installed-*
  touch "$stamp"
fi
echo "install.sh: ready (.venv)" >&2
