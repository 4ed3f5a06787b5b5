#!/usr/bin/env bash
# Fetch the OSQP 0.6 and DAQP C sources from their PyPI sdists (never committed) and build static,
# position-independent libraries into .cache/deps/install. Idempotent; a no-op when done.
# CMake finds the result through MODEMAP_DEPS_PREFIX (default: .cache/deps/install).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
CACHE=$ROOT/.cache/deps
PREFIX=$CACHE/install
log() { echo "[build_deps] $*" >&2; }

# name version sha256 (pinned; the URL is read from the PyPI simple index)
OSQP_SDIST=(osqp 0.6.7.post3 b0c5e0a721f21c9724097a4fd50108304d296468d124e16f34ac67046f7020e1)
DAQP_SDIST=(daqp 0.11.0 2f27baf18d2acca14186498e651b34e0bed455627e777d3fd8ba655e7e40f920)
STAMP_WANT="osqp=${OSQP_SDIST[1]} daqp=${DAQP_SDIST[1]} v2"
if [ "$(cat "$PREFIX/.stamp" 2>/dev/null)" = "$STAMP_WANT" ]; then
  exit 0
fi
mkdir -p "$CACHE/src"

fetch() {  # name version sha256 -> path of the verified tarball
  local name=$1 version=$2 sha=$3
  local file=$CACHE/$name-$version.tar.gz
  if [ -f "$file" ] && echo "$sha  $file" | sha256sum -c --status; then echo "$file"; return; fi
  log "fetching $name $version from the PyPI simple index"
  local url
  url=$(curl -fsSL "https://pypi.org/simple/$name/" | grep -o "href=\"[^\"]*/$name-$version\.tar\.gz#sha256=$sha\"" \
        | head -1 | sed -e 's/^href="//' -e 's/#sha256=.*//')
  if [ -z "$url" ]; then log "no sdist $name-$version.tar.gz with sha256 $sha on the index"; exit 1; fi
  curl -fsSL -o "$file.part" "$url"
  if ! echo "$sha  $file.part" | sha256sum -c --status; then
    log "sha256 mismatch for $url"; rm -f "$file.part"; exit 1
  fi
  mv "$file.part" "$file"
  echo "$file"
}

JOBS=${MODEMAP_JOBS:-2}

# OSQP 0.6.3 C sources (osqp_sources/ of the sdist)
osqp_tar=$(fetch "${OSQP_SDIST[@]}")
rm -rf "$CACHE/src/osqp" && mkdir -p "$CACHE/src/osqp"
tar -xzf "$osqp_tar" -C "$CACHE/src/osqp" --strip-components=1
OSQP_SRC=$CACHE/src/osqp/osqp_sources
mkdir -p "$OSQP_SRC/examples"
# The sdist lacks the demo its CMakeLists always builds.
[ -f "$OSQP_SRC/examples/osqp_demo.c" ] || echo 'int main(void) { return 0; }' > "$OSQP_SRC/examples/osqp_demo.c"
log "building OSQP"
cmake -S "$OSQP_SRC" -B "$CACHE/build/osqp" -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_POSITION_INDEPENDENT_CODE=ON -DCMAKE_INSTALL_PREFIX="$PREFIX" -DCMAKE_INSTALL_LIBDIR=lib \
  -DENABLE_MKL_PARDISO=OFF -DCTRLC=OFF -DPRINTING=OFF -DPROFILING=ON -DDLONG=ON -DUNITTESTS=OFF \
  -DCMAKE_C_FLAGS="-O2 -fPIC" >/dev/null
cmake --build "$CACHE/build/osqp" --target osqpstatic -j"$JOBS" >/dev/null
cmake --install "$CACHE/build/osqp" >/dev/null 2>&1 || {
  # install() also wants the shared lib and demo; install what we need by hand.
  mkdir -p "$PREFIX/lib" "$PREFIX/include/osqp"
  cp "$CACHE/build/osqp/out/libosqp.a" "$PREFIX/lib/" 2>/dev/null || cp "$(find "$CACHE/build/osqp" -name libosqp.a | head -1)" "$PREFIX/lib/"
  cp "$OSQP_SRC"/include/*.h "$PREFIX/include/osqp/"
  cp "$CACHE/build/osqp/include"/*.h "$PREFIX/include/osqp/" 2>/dev/null || true
}

# DAQP C sources (csrc/ of the sdist), built with the flags of its own CMake (PROFILING for the
# solve timer), as a static PIC library.
daqp_tar=$(fetch "${DAQP_SDIST[@]}")
rm -rf "$CACHE/src/daqp" && mkdir -p "$CACHE/src/daqp"
tar -xzf "$daqp_tar" -C "$CACHE/src/daqp" --strip-components=1
DAQP_SRC=$CACHE/src/daqp/csrc
log "building DAQP"
mkdir -p "$CACHE/build/daqp" "$PREFIX/lib" "$PREFIX/include/daqp"
objs=()
for c in "$DAQP_SRC"/src/*.c; do
  o=$CACHE/build/daqp/$(basename "${c%.c}").o
  cc -O2 -fPIC -DPROFILING -I"$DAQP_SRC/include" -c "$c" -o "$o"
  objs+=("$o")
done
rm -f "$PREFIX/lib/libdaqp.a"
ar rcs "$PREFIX/lib/libdaqp.a" "${objs[@]}"
cp "$DAQP_SRC"/include/*.h "$PREFIX/include/daqp/"
cp "$CACHE/src/daqp/LICENSE" "$PREFIX/include/daqp/LICENSE"

echo "$STAMP_WANT" > "$PREFIX/.stamp"
log "installed into $PREFIX"
