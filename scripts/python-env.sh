#!/usr/bin/env bash
# Set up (once) and locate a cached Python venv; by default the one used by
# tests/python/ (pinned lock scripts/requirements-test.txt: LeRobot, pyarrow,
# polars).
#
#   PY=$(scripts/python-env.sh | tail -1)
#   "$PY" -m pytest tests/python
#
# Other venvs (e.g. bench/python-env.sh) set, before calling it:
#   BRICKLAY_PY_REQUIREMENTS  requirements file (default scripts/requirements-test.txt)
#   BRICKLAY_PY_VERSIONS      acceptable minor versions, preferred first ("3.12 3.13 3.14")
#   BRICKLAY_PY_NAME          venv folder prefix in the cache ("venv")
#   BRICKLAY_PY_SMOKE         Python statements that must run in the finished venv
#   BRICKLAY_PY_FFMPEG        1 to make sure Debian's FFmpeg libraries are there (1)
#   BRICKLAY_PY_SDIST         1 to build wheels from sdists where none exist (0)
#   BRICKLAY_PY_PACKAGE       1 to build and install bricklay's own package
#                             (python/) into the venv (1 for the test venv, else 0)
#
# * Finds a Python of the accepted versions (>= 3.12 by default: lerobot 0.6
#   needs it): $BRICKLAY_PYTHON, then pythonX.Y / python3 on PATH, then pyenv's.
# * The venv lives in ${BRICKLAY_CACHE:-$HOME/.cache/bricklay}/venv-<hash>,
#   keyed by the requirements, the Python version and uv's, and is
#   only marked ready once fully installed, so a second run takes ~1 s.
# * Installs Debian's FFmpeg shared libraries (needed by torchcodec, LeRobot's
#   video decoder) with apt-get when they are missing.
# * The venv is made and filled by uv (pinned below, installed once from its
#   PyPI wheel into the cache); its download cache (uv/) is in the same cache
#   dir, so a venv for changed requirements only downloads what changed. Cold
#   (nothing cached), the test venv took 41 s with uv where pip took 166 s
#   (same machine, same lock, one after the other).
#
# Progress goes to stderr; the venv's python path is the last line of stdout.
set -euo pipefail

log() { printf 'python-env: %s\n' "$*" >&2; }
die() { log "error: $*"; exit 1; }

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
req="${BRICKLAY_PY_REQUIREMENTS:-$here/requirements-test.txt}"
[[ -f $req ]] || die "missing $req"
versions=(${BRICKLAY_PY_VERSIONS:-3.12 3.13 3.14})
name="${BRICKLAY_PY_NAME:-venv}"
smoke="${BRICKLAY_PY_SMOKE:-import torch, torchcodec.decoders, pyarrow, polars, lerobot.datasets.lerobot_dataset}"

cache="${BRICKLAY_CACHE:-$HOME/.cache/bricklay}"
mkdir -p "$cache"

# ---------------------------------------------------------------- FFmpeg libs
# torchcodec dlopens libav* (FFmpeg 4..8); Debian names them libavcodecNN etc.
ffmpeg_libs=(libavutil libavcodec libavformat libavdevice libavfilter libswscale libswresample)

missing_ffmpeg_libs() {
    local lib out=()
    local have
    have=$(ldconfig -p 2>/dev/null || /sbin/ldconfig -p 2>/dev/null || true)
    for lib in "${ffmpeg_libs[@]}"; do
        grep -q "${lib}\.so\.[0-9]" <<<"$have" || out+=("$lib")
    done
    echo "${out[@]:-}"
}

ensure_ffmpeg() {
    local missing
    missing=$(missing_ffmpeg_libs)
    [[ -z $missing ]] && return 0
    log "FFmpeg libraries missing ($missing); installing with apt-get"
    command -v apt-get >/dev/null || die "no apt-get; install FFmpeg 4-8 shared libraries ($missing) by hand"
    local sudo=()
    if [[ $(id -u) -ne 0 ]]; then
        command -v sudo >/dev/null || die "need root (or sudo) to apt-get install FFmpeg libraries"
        sudo=(sudo)
    fi
    export DEBIAN_FRONTEND=noninteractive
    local try
    for try in 1 2 3; do
        "${sudo[@]}" apt-get update -q >&2 && break
        log "apt-get update failed (try $try); retrying"; sleep $((try * 5))
    done
    # Pick the versioned package for each library (libavcodec59 on Debian 12,
    # libavcodec61 on Debian 13, ...): the highest one the archive offers.
    local pkgs=() lib pkg
    for lib in $missing; do
        pkg=$(apt-cache pkgnames "$lib" 2>/dev/null | grep -E "^${lib}[0-9]+$" | sort -V | tail -1 || true)
        [[ -n $pkg ]] || die "apt has no package for $lib"
        pkgs+=("$pkg")
    done
    for try in 1 2 3; do
        "${sudo[@]}" apt-get install -y -q --no-install-recommends "${pkgs[@]}" >&2 && break
        [[ $try -eq 3 ]] && die "apt-get install ${pkgs[*]} failed"
        log "apt-get install failed (try $try); retrying"; sleep $((try * 5))
    done
    missing=$(missing_ffmpeg_libs)
    [[ -z $missing ]] || die "still missing after install: $missing"
}

# -------------------------------------------------------------- find a Python
py_ok() { # usable if it runs, is one of the accepted versions and has pip (to install uv)
    local v
    v=$("$1" -c 'import sys, pip; print("%d.%d" % sys.version_info[:2])' 2>/dev/null) || return 1
    [[ " ${versions[*]} " == *" $v "* ]]
}

find_python() {
    local c v
    local cands=()
    [[ -n ${BRICKLAY_PYTHON:-} ]] && cands+=("$BRICKLAY_PYTHON")
    for v in "${versions[@]}"; do cands+=("python$v"); done
    cands+=(python3)
    if command -v pyenv >/dev/null 2>&1 || [[ -d ${PYENV_ROOT:-$HOME/.pyenv} ]]; then
        local proot
        proot=$(pyenv root 2>/dev/null || echo "${PYENV_ROOT:-$HOME/.pyenv}")
        # newest patch release of the preferred version first
        for v in "${versions[@]}"; do
            while IFS= read -r c; do cands+=("$c"); done < <(
                ls -d "$proot"/versions/"$v".*/bin/python3 2>/dev/null | sort -rV)
        done
    fi
    for v in "${versions[@]}"; do cands+=("/usr/bin/python$v" "/usr/local/bin/python$v"); done
    for c in "${cands[@]}"; do
        if [[ $c != */* ]]; then
            c=$(command -v "$c" 2>/dev/null) || continue
        fi
        [[ -x $c ]] || continue
        if py_ok "$c"; then
            # resolve pyenv shims etc. to the real interpreter
            "$c" -c 'import sys; print(sys.executable)'
            return 0
        fi
    done
    return 1
}

# --------------------------------------------------------------------- uv
# The venv is made and filled by uv (Astral's installer, from its PyPI wheel),
# pinned here and installed once into the cache with the base Python's pip.
uv_version=0.13.15

ensure_uv() {
    local dir="$cache/uv-$uv_version"
    if [[ ! -x $dir/bin/uv ]]; then
        log "installing uv $uv_version into $dir"
        rm -rf "$dir.partial"
        "$base_py" -m pip install -q --no-input --disable-pip-version-check --root-user-action ignore --retries 10 --timeout 60 \
            --only-binary=:all: --no-deps --target "$dir.partial" "uv==$uv_version" >&2 ||
            die "pip install uv==$uv_version failed"
        rm -rf "$dir"
        mv "$dir.partial" "$dir"
    fi
    echo "$dir/bin/uv"
}

# ----------------------------------------------------------------------- main
[[ ${BRICKLAY_PY_FFMPEG:-1} == 1 ]] && ensure_ffmpeg

base_py=$(find_python) || die "no Python ${versions[*]} with pip found (set BRICKLAY_PYTHON)"
py_ver=$("$base_py" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
key=$( { cat "$req"; echo "python=$py_ver"; echo "uv=$uv_version"; } | sha256sum | cut -c1-16)
venv="$cache/$name-$key-py$py_ver"
stamp="$venv/.bricklay-ready"

if [[ ! -f $stamp ]]; then
    # serialise concurrent set-ups
    exec 9>"$cache/.$name.lock"
    command -v flock >/dev/null && flock 9
fi

if [[ -f $stamp && -x $venv/bin/python ]]; then
    log "using cached venv $venv"
else
    start=$(date +%s)
    uv=$(ensure_uv)
    log "creating venv $venv with $base_py (Python $py_ver) and uv $uv_version"
    rm -rf "$venv"
    # --seed: pip too, for the package's maturin build below.
    "$uv" venv -q --seed --python "$base_py" "$venv" >&2
    # uv keeps every wheel it downloads in its cache, so a venv for changed
    # requirements only downloads what changed. The requirements file is a
    # complete lock: no resolution (--no-deps), wheels only unless sdists may
    # be built. The wheelhouse of earlier pip-built venvs is used when present.
    install=(pip install --python "$venv/bin/python" --no-deps -r "$req")
    [[ ${BRICKLAY_PY_SDIST:-0} == 1 ]] || install+=(--only-binary :all:)
    [[ -d $cache/wheels ]] && install+=(--find-links "$cache/wheels")
    # The system's certificate store (as pip uses), so a TLS-inspecting proxy's CA works.
    UV_SYSTEM_CERTS=${UV_SYSTEM_CERTS:-1} UV_CACHE_DIR="$cache/uv" UV_HTTP_TIMEOUT=120 UV_HTTP_RETRIES=10 \
        "$uv" "${install[@]}" >&2 ||
        die "uv pip install -r $req failed"
    # Smoke test: what the venv is for must actually load.
    "$venv/bin/python" -c "$smoke" >&2 || die "venv built but \`$smoke\` fails"
    touch "$stamp"
    log "venv ready in $(( $(date +%s) - start )) s ($(du -sh "$venv" | cut -f1))"
fi

# --------------------------------------------------- the bricklay package itself
# The test venv also gets bricklay's own Python package (python/: the
# Gymnasium environment, a pyo3 extension built by maturin), rebuilt only when
# its sources or those of the crates it wraps changed. The build goes into the
# shared cargo target folder (not ./target).
install_package() {
    local root key pstamp
    root=$(cd "$here/.." && pwd)
    key=$(cd "$root" && find python/src python/bricklay python/Cargo.toml python/pyproject.toml \
            python/lerobot-plugin/pyproject.toml python/lerobot-plugin/lerobot_env_bricklay \
            sim/src sim/Cargo.toml schema/src schema/Cargo.toml Cargo.toml Cargo.lock \
            -type f ! -name '*.pyc' ! -path '*/__pycache__/*' -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -c1-16)
    pstamp="$venv/.bricklay-package"
    if [[ -f $pstamp && $(cat "$pstamp") == "$key" ]]; then
        log "bricklay package up to date in the venv"
        return 0
    fi
    log "building and installing the bricklay package (python/, maturin + cargo)"
    local start=$(date +%s)
    # maturin's PEP 517 hooks run the `maturin` executable: the venv's bin goes first on PATH.
    PATH="$venv/bin:$PATH" CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$cache/target}" "$venv/bin/python" -m pip install \
        --no-input --no-deps --no-build-isolation --no-index --force-reinstall "$root/python" >&2 ||
        die "pip install ./python failed"
    # The LeRobot plugin (pure Python, setuptools): `lerobot-eval --env.type=bricklay`.
    # Built from a copy, so that setuptools' build/ and egg-info stay out of the checkout.
    local plugin
    plugin=$(mktemp -d)
    cp -r "$root/python/lerobot-plugin/." "$plugin/"
    "$venv/bin/python" -m pip install --no-input --no-deps --no-build-isolation --no-index --force-reinstall \
        "$plugin" >&2 || { rm -rf "$plugin"; die "pip install ./python/lerobot-plugin failed"; }
    rm -rf "$plugin"
    "$venv/bin/python" -c "import bricklay, bricklay.env, lerobot_env_bricklay" >&2 ||
        die "bricklay installed but does not import"
    echo "$key" >"$pstamp"
    log "bricklay package installed in $(( $(date +%s) - start )) s"
}
[[ ${BRICKLAY_PY_PACKAGE:-$([[ $req == "$here/requirements-test.txt" ]] && echo 1 || echo 0)} == 1 ]] && install_package

echo "$venv/bin/python"
