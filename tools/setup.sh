#!/usr/bin/env bash
# Install everything modemap needs on a fresh Debian 12 machine (as root), idempotently:
# Debian packages, the virtual environment .venv with the project installed (editable), and the
# C dependencies built from their PyPI sdists (tools/build_deps.sh). Fast when already done.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
log() { echo "[setup] $*" >&2; }

APT_PACKAGES=(build-essential cmake pkg-config libeigen3-dev liblcm-dev liblcm-bin libglib2.0-dev
              libgtest-dev iproute2 python3-venv python3-dev curl nlohmann-json3-dev
              clang libclang-rt-14-dev clang-format)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    log "missing Debian packages: ${missing[*]}; run this script as root (or install them)"; exit 1
  fi
  log "installing Debian packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  log "creating virtual environment .venv"
  "$PY" -m venv .venv
fi
VPY=$ROOT/.venv/bin/python
stamp=.venv/.modemap-deps
want=$(sha256sum pyproject.toml | cut -c1-16)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  log "installing Python dependencies"
  "$VPY" -m pip install -q --upgrade pip >/dev/null
  "$VPY" -m pip install -q numpy scipy cvxpy clarabel highspy PySCIPOpt daqp matplotlib pillow tqdm pytest lcm \
      "dask>=2024.1" "distributed>=2024.1" \
      "scikit-build-core>=0.10" "pybind11>=2.10"
  echo "$want" > "$stamp"
fi

# atheris (the Python fuzz target, tools/fuzz.py): optional, a wheel from PyPI.
if ! "$VPY" -c "import atheris" 2>/dev/null; then
  "$VPY" -m pip install -q atheris >/dev/null 2>&1 || log "atheris not installable: tools/fuzz.py python is unavailable"
fi

if [ -x tools/build_deps.sh ]; then
  tools/build_deps.sh
fi

# Editable install (re-run when the C++ sources or the build description change, or a Python
# module is added or removed: the editable finder knows the files it was installed with).
src_hash=$( (cat pyproject.toml CMakeLists.txt; find cpp lcm_types cmake -type f \( -name '*.cpp' -o -name '*.hpp' -o -name '*.h' -o -name '*.lcm' -o -name 'CMakeLists.txt' -o -name '*.cmake' -o -name '*.in' \) -print0 2>/dev/null | sort -z | xargs -0 -r cat; find python maps -type f \( -name '*.py' -o -name '*.modemap' \) | sort) | sha256sum | cut -c1-16)
istamp=.venv/.modemap-install
if [ "$(cat "$istamp" 2>/dev/null)" != "$src_hash" ] || ! "$VPY" -c "import modemap" 2>/dev/null; then
  log "building and installing modemap (editable)"
  "$VPY" -m pip install -q --no-build-isolation --no-deps -e . >/dev/null
  echo "$src_hash" > "$istamp"
fi
log "ready: $ROOT/.venv/bin/modemap"
