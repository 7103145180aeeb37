#!/usr/bin/env bash
# Set up everything the app and the tests need on a fresh Debian 12 / Python 3.11 machine:
# Debian packages (espeak-ng for speech synthesis, chromium for browser tests), then a
# project-local virtual environment .venv/ with torch==2.13.0 pinned first (the CPU wheel), and
# .venv-blender/ holding Blender as a Python module for the BVH and glTF import tests, and the Khronos
# glTF validator (npm) in .gltf-validator/.
# Re-running is cheap: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
command -v espeak-ng >/dev/null || need_apt+=(espeak-ng)
command -v chromium >/dev/null || need_apt+=(chromium)
command -v npm >/dev/null || need_apt+=(npm)  # node and npm: the Khronos glTF validator below
if ((${#need_apt[@]})); then
  SUDO=""; [[ $(id -u) -eq 0 ]] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}"
fi

PY=${PYTHON:-python3}
[[ -x .venv/bin/python ]] || "$PY" -m venv .venv
stamp=.venv/.cgvu-setup-$(cat constraints.txt pyproject.toml | sha1sum | cut -c1-12)
if [[ ! -f $stamp ]]; then
  .venv/bin/pip install -q --upgrade pip
  # torch first (the CPU wheel, ../shared/docs/STACK.md), then the package with the app and test
  # extras; every version as constraints.txt holds it (what the tests passed with)
  .venv/bin/pip install -q -c constraints.txt torch==2.13.0
  .venv/bin/pip install -q -c constraints.txt -e ".[app,test]"
  rm -f .venv/.cgvu-setup-*
  touch "$stamp"
fi

# The Khronos glTF validator (npm, run with Debian's node) for the GLB output tests, in the
# git-ignored .gltf-validator/; skipped when it is there.
GLTF_VALIDATOR=2.0.0-dev.3.10
if [[ ! -f .gltf-validator/node_modules/gltf-validator/package.json ]]; then
  npm install --prefix .gltf-validator --no-audit --no-fund --silent "gltf-validator@$GLTF_VALIDATOR"
fi

# Blender (PyPI bpy 4.5, Python 3.11) in its own venv: it pins numpy 1.x, which the main stack
# cannot share. Only the BVH- and glTF-in-Blender tests use it.
if [[ ! -f .venv-blender/.cgvu-bpy ]]; then
  [[ -x .venv-blender/bin/python ]] || "$PY" -m venv .venv-blender
  .venv-blender/bin/pip install -q "bpy==4.5.*"
  touch .venv-blender/.cgvu-bpy
fi
