#!/usr/bin/env bash
# The package as a user installs it, outside this checkout:
#   1. a copy of the checkout's files (tracked and new, never .cache/.venv/build) -- no prebuilt
#      OSQP/DAQP, so the CMake build fetches and checks the pinned sdists itself;
#   2. `pip wheel` of it, then `pip install` of the wheel into a fresh virtual environment
#      (non-editable, the dependencies from the package index);
#   3. `modemap demo pendulum` in an empty directory, and `modemap plot log` of its log;
#   4. a C++ consumer (tests/cpp/consumer) configured with -Dmodemap_DIR=$(modemap --cmake-dir)
#      against the installed wheel's CMake package, built and run in an empty directory.
# Checks: the source copy gets no build/ directory, the wheel holds the message definitions,
# their bindings and the default map, and the demo writes nothing inside the installed package.
# Slow (a full C++ build): tests/test_packaging.py runs it only with MODEMAP_TEST_WHEEL=1.
#   tools/check_wheel.sh [WORK_DIR]      (default: a new directory under /tmp; kept for inspection)
# The build environment and the dependencies are the tested set (tools/constraints.txt, through
# PIP_CONSTRAINT); MODEMAP_UNPINNED=1 checks the route of a library user instead, who gets the
# newest releases that pyproject.toml's ranges admit.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY=${PYTHON:-python3}
WORK=${1:-$(mktemp -d /tmp/modemap-wheel-XXXXXX)}
log() { echo "[check_wheel] $*" >&2; }
if [ "${MODEMAP_UNPINNED:-0}" = 1 ]; then
  export PIP_CONSTRAINT=
else
  export PIP_CONSTRAINT=$ROOT/tools/constraints.txt
fi
fail() { echo "[check_wheel] FAILED: $*" >&2; exit 1; }

mkdir -p "$WORK"
rm -rf "$WORK/src" "$WORK/venv" "$WORK/dist" "$WORK/run"
mkdir -p "$WORK/src" "$WORK/dist" "$WORK/run"
log "copying the checkout to $WORK/src"
git ls-files -z --cached --others --exclude-standard | while IFS= read -r -d '' f; do
  [ -e "$f" ] && printf '%s\0' "$f"
done | tar -c --null -T - -f - | tar -x -C "$WORK/src"

log "fresh virtual environment $WORK/venv"
"$PY" -m venv "$WORK/venv"
VPY=$WORK/venv/bin/python
"$VPY" -m pip install -q --upgrade pip >/dev/null 2>&1 || true

log "pip wheel (build isolation; CMAKE_BUILD_PARALLEL_LEVEL=${MODEMAP_JOBS:-2})"
t0=$(date +%s)
CMAKE_BUILD_PARALLEL_LEVEL=${MODEMAP_JOBS:-2} MODEMAP_JOBS=${MODEMAP_JOBS:-2} \
  "$VPY" -m pip wheel -q --no-deps -w "$WORK/dist" "$WORK/src" > "$WORK/wheel.log" 2>&1 \
  || { tail -40 "$WORK/wheel.log"; fail "pip wheel"; }
log "wheel built in $(( $(date +%s) - t0 )) s"
[ -e "$WORK/src/build" ] && fail "pip wheel wrote build/ into the source tree"
WHEEL=$(ls "$WORK"/dist/modemap-*.whl)
"$VPY" - "$WHEEL" <<'EOF' || fail "wheel contents"
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["modemap/cli.py", "modemap/lcm_loop/bindings.py", "modemap/maps/pendulum.modemap"]
need += [f"modemap/lcm_types/{t}.lcm" for t in ("state_t", "command_t", "controller_status_t", "push_t")]
need += [f"modemap/lcm_types/python/modemap_lcm/{t}.py" for t in ("state_t", "command_t")]
need += [f"modemap/lcm_types/cpp/modemap_lcm/{t}.hpp" for t in ("state_t", "command_t")]
need += ["modemap/lib/cmake/modemap/modemapConfig.cmake", "modemap/lib/libmodemap_core.a",
         "modemap/lib/modemap/libosqp.a", "modemap/lib/modemap/libdaqp.a",
         "modemap/include/modemap/controller.hpp"]
missing = [n for n in need if n not in names]
core = [n for n in names if n.startswith("modemap/core.") and n.endswith(".so")]
progs = [n for n in names if n.endswith(("/modemap-sim", "/modemap-controller"))]
print(f"[check_wheel] wheel: {len(names)} files, module {core}, programs {sorted(progs)}", file=sys.stderr)
if missing or not core or len(progs) != 2:
    sys.exit(f"[check_wheel] missing from the wheel: {missing or 'the module or the programs'}")
EOF

log "pip install the wheel (dependencies from the index)"
"$VPY" -m pip install -q "$WHEEL" > "$WORK/install.log" 2>&1 || { tail -20 "$WORK/install.log"; fail "pip install"; }
SITE=$("$VPY" -c "import modemap, pathlib; print(pathlib.Path(modemap.__file__).parent)")
case "$SITE" in "$WORK/venv/"*) ;; *) fail "modemap imported from $SITE, not the fresh venv";; esac
before=$(find "$SITE" -type f ! -name '*.pyc' | sort | sha256sum)

log "modemap demo pendulum --lockstep in the empty directory $WORK/run"
(cd "$WORK/run" && PATH="$WORK/venv/bin:$PATH" XDG_CACHE_HOME="$WORK/cache" \
   "$WORK/venv/bin/modemap" demo pendulum --lockstep --json > demo.json 2> demo.err) \
  || { cat "$WORK/run/demo.err"; fail "modemap demo pendulum"; }
"$VPY" - "$WORK/run/demo.json" <<'EOF' || fail "demo summary"
import json, sys
s = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
print(f"[check_wheel] demo: success {s['success']}, {s['steps']} steps, final |x| {s['final_state_norm']:.2e}, "
      f"map {s['map']}", file=sys.stderr)
sys.exit(0 if s["success"] and "site-packages" in s["map"] else 1)
EOF
[ -f "$WORK/run/build/demo/pendulum.lcmlog" ] && [ -f "$WORK/run/build/demo/pendulum.png" ] \
  || fail "the demo's log and plot are not under the current directory"
(cd "$WORK/run" && "$WORK/venv/bin/modemap" plot log build/demo/pendulum.lcmlog -o log.png > /dev/null) \
  || fail "modemap plot log"
log "a user's own lcm-gen -p bindings of the installed .lcm files, beside modemap"
"$WORK/venv/bin/lcm-gen" -p --ppath "$WORK/run/user" "$SITE"/lcm_types/*.lcm > /dev/null || fail "lcm-gen -p"
(cd "$WORK/run" && PYTHONPATH="$WORK/run/user" "$VPY" -c "
import modemap.cli
from modemap_lcm import state_t
from modemap import lcm_loop
s = state_t(); s.n = 1; s.x = [0.5]
assert list(lcm_loop.decode_strict(lcm_loop.lcm_types().state_t, s.encode()).x) == [0.5]
") || fail "user bindings beside modemap"
log "a C++ consumer against the wheel's CMake package (-Dmodemap_DIR=\$(modemap --cmake-dir))"
CMDIR=$("$WORK/venv/bin/modemap" --cmake-dir) || fail "modemap --cmake-dir"
case "$CMDIR" in "$SITE/"*) ;; *) fail "modemap --cmake-dir is $CMDIR, not inside $SITE";; esac
mkdir -p "$WORK/run/consumer"
cp "$ROOT"/tests/cpp/consumer/* "$WORK/run/consumer/"
(cd "$WORK/run/consumer" && cmake -S . -B b -DCMAKE_BUILD_TYPE=Release -Dmodemap_DIR="$CMDIR" \
   > configure.log 2>&1 && cmake --build b > build.log 2>&1) \
  || { tail -30 "$WORK/run/consumer/"*.log; fail "the C++ consumer does not build against the wheel"; }
"$WORK/run/consumer/b/consumer" "$SITE/maps/pendulum.modemap" | grep -q "fallback none" \
  || fail "the C++ consumer's step on the wheel's pendulum map"
[ ! -x "$WORK/run/consumer/b/messages_consumer" ] || "$WORK/run/consumer/b/messages_consumer" > /dev/null \
  || fail "the C++ consumer's message round trip"
after=$(find "$SITE" -type f ! -name '*.pyc' | sort | sha256sum)
[ "$before" = "$after" ] || fail "the demo wrote into the installed package $SITE"
log "OK: $WHEEL installs and runs outside the checkout (work dir $WORK)"
