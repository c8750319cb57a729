#!/usr/bin/env bash
# setup.sh: idempotent install of everything Shearwater needs, then the build.
#
#   bash scripts/setup.sh [--with-browser]
#
# 1. Debian packages (checked with dpkg-query; `apt-get update` only when one is missing).
# 2. Python venv at .venv/ with server/requirements.txt (reinstalled only when that file
#    or the base interpreter changed; the stamp lives in .venv/.shearwater-stamp).
# 3. CMake build of mpi_backend/ into build/ (binaries in build/bin).
# When everything is present this takes a few seconds. Exits non-zero on any failure.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

WITH_BROWSER=0
for arg in "$@"; do
  case "$arg" in
    --with-browser) WITH_BROWSER=1 ;;
    -h|--help) sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "setup: unknown argument: $arg (try --help)" >&2; exit 2 ;;
  esac
done

START_NS=$(date +%s%N)
log() { printf 'setup: %s\n' "$*"; }
die() { printf '\nsetup: FAILED: %s\n' "$*" >&2; exit 1; }

# --- 1. Debian packages --------------------------------------------------------------
APT_PACKAGES=(
  libopenmpi-dev openmpi-bin cppzmq-dev libzmq3-dev libopenimageio-dev nlohmann-json3-dev
  libgtest-dev pkg-config libcli11-dev zlib1g-dev libvolpack1-dev libbenchmark-dev
  libdeflate-dev libspng-dev libturbojpeg0-dev libwebp-dev
  iproute2 util-linux  # ip, tc, unshare: the pool's own network namespace, scripts/two_hosts.py
)
if [[ $WITH_BROWSER == 1 ]]; then APT_PACKAGES+=(chromium); fi

as_root() {
  if [[ $EUID -eq 0 ]]; then "$@"
  elif command -v sudo >/dev/null 2>&1; then sudo "$@"
  else die "need root (or sudo) to run: $*"
  fi
}

missing_apt() {  # prints the packages among "$@" that are not installed
  local p status
  for p in "$@"; do
    status=$(dpkg-query -W -f='${db:Status-Status}' "$p" 2>/dev/null || true)
    [[ $status == installed ]] || echo "$p"
  done
}

APT_UPDATED=0
apt_install() {  # installs the missing ones among "$@"
  local missing=()
  mapfile -t missing < <(missing_apt "$@")
  if [[ ${#missing[@]} -eq 0 ]]; then return 0; fi
  log "installing Debian packages: ${missing[*]}"
  if [[ $APT_UPDATED == 0 ]]; then
    as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq || die "apt-get update"
    APT_UPDATED=1
  fi
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    -o DPkg::Lock::Timeout=300 "${missing[@]}" </dev/null || die "apt-get install ${missing[*]}"
}

apt_install "${APT_PACKAGES[@]}"
log "Debian packages present (${#APT_PACKAGES[@]})"

# --- 2. Python venv ------------------------------------------------------------------
# python3 may be a pyenv shim here; a fresh Debian machine has /usr/bin/python3. Prefer the
# system one (same interpreter on every machine), else whatever python3 is on PATH.
# SW_PYTHON=/path/to/python overrides.
pick_python() {
  if [[ -n ${SW_PYTHON:-} ]]; then echo "$SW_PYTHON"
  elif [[ -x /usr/bin/python3 ]]; then echo /usr/bin/python3
  elif command -v python3 >/dev/null 2>&1; then command -v python3
  else return 1
  fi
}
PY=$(pick_python) || die "no python3 found (install Debian's python3)"
if ! "$PY" -c 'import venv, ensurepip' >/dev/null 2>&1; then
  if [[ $PY == /usr/bin/python3 ]]; then apt_install python3-venv
  else die "$PY has no venv/ensurepip module (set SW_PYTHON to another interpreter)"
  fi
fi

VENV=.venv
REQ=server/requirements.txt
STAMP=$VENV/.shearwater-stamp
[[ -f $REQ ]] || die "$REQ is missing"
want_base="base $PY $("$PY" -c 'import sys; print(sys.version.split()[0])')"
want_req="req $(sha256sum "$REQ" | cut -d' ' -f1)"
have_base=$(sed -n 1p "$STAMP" 2>/dev/null || true)
have_req=$(sed -n 2p "$STAMP" 2>/dev/null || true)

if [[ $have_base != "$want_base" ]] || ! "$VENV/bin/python" -c '' >/dev/null 2>&1; then
  log "creating $VENV with $PY"
  "$PY" -m venv --clear "$VENV" || die "python venv creation ($PY -m venv $VENV)"
  have_req=""
fi
if [[ $have_req != "$want_req" ]]; then
  log "installing Python packages from $REQ"
  rm -f "$STAMP"
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --progress-bar off \
    -r "$REQ" </dev/null || die "pip install -r $REQ"
  printf '%s\n%s\n' "$want_base" "$want_req" >"$STAMP"
fi
log "python venv up to date ($VENV, $("$VENV/bin/python" -c 'import sys; print(sys.version.split()[0])'))"

# --- 3. CMake build ------------------------------------------------------------------
BUILD=build
cache=$BUILD/CMakeCache.txt
if [[ -f $cache ]] && ! grep -qx 'CMAKE_GENERATOR:INTERNAL=Ninja' "$cache"; then
  log "$BUILD/ was configured with another generator; reconfiguring with Ninja"
  rm -rf "$cache" "$BUILD/CMakeFiles"
fi
# Ninja re-runs cmake by itself when a CMakeLists.txt changes; configure only when needed.
if [[ ! -f $cache || ! -f $BUILD/build.ninja ]] || ! grep -qx 'CMAKE_BUILD_TYPE:STRING=Release' "$cache"; then
  log "configuring $BUILD/"
  cmake -S mpi_backend -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release \
    || die "CMake configure (cmake -S mpi_backend -B $BUILD -G Ninja -DCMAKE_BUILD_TYPE=Release)"
fi
log "building $BUILD/"
cmake --build "$BUILD" -j"$(nproc)" || die "BUILD FAILED (cmake --build $BUILD); see the compiler errors above"

elapsed=$(( ($(date +%s%N) - START_NS) / 1000000 ))
log "done in $((elapsed / 1000)).$(printf '%03d' $((elapsed % 1000)))s; binaries in $BUILD/bin: $(ls "$BUILD/bin" 2>/dev/null | tr '\n' ' ')"
