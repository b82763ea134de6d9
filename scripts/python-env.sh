#!/usr/bin/env bash
# Set up (once) and locate the Python venv used by tests/python/.
#
#   PY=$(scripts/python-env.sh | tail -1)
#   "$PY" -m pytest tests/python
#
# * Finds a Python >= 3.12 (lerobot 0.6 needs it): $BRICKLAY_PYTHON, then
#   python3.12 / python3.13 / python3 on PATH, then pyenv's versions.
# * The venv lives in ${BRICKLAY_CACHE:-$HOME/.cache/bricklay}/venv-<hash>,
#   keyed by scripts/requirements-test.txt and the Python version, and is
#   only marked ready once fully installed, so a second run takes ~1 s.
# * Installs Debian's FFmpeg shared libraries (needed by torchcodec, LeRobot's
#   video decoder) with apt-get when they are missing.
# * Downloaded wheels are kept in the same cache dir (wheels/), so a venv for
#   changed requirements only downloads what changed.
#
# Progress goes to stderr; the venv's python path is the last line of stdout.
set -euo pipefail

log() { printf 'python-env: %s\n' "$*" >&2; }
die() { log "error: $*"; exit 1; }

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
req="$here/requirements-test.txt"
[[ -f $req ]] || die "missing $req"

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
py_ok() { # usable if it runs, is >= 3.12 and can make venvs
    "$1" -c 'import sys, venv, ensurepip; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1
}

find_python() {
    local c
    local cands=()
    [[ -n ${BRICKLAY_PYTHON:-} ]] && cands+=("$BRICKLAY_PYTHON")
    cands+=(python3.12 python3.13 python3.14 python3)
    if command -v pyenv >/dev/null 2>&1 || [[ -d ${PYENV_ROOT:-$HOME/.pyenv} ]]; then
        local proot
        proot=$(pyenv root 2>/dev/null || echo "${PYENV_ROOT:-$HOME/.pyenv}")
        # newest patch release of 3.12 first, then 3.13, 3.14
        local v
        for v in 3.12 3.13 3.14; do
            while IFS= read -r c; do cands+=("$c"); done < <(
                ls -d "$proot"/versions/"$v".*/bin/python3 2>/dev/null | sort -rV)
        done
    fi
    cands+=(/usr/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.13 /usr/local/bin/python3.13)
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

# ----------------------------------------------------------------------- main
ensure_ffmpeg

base_py=$(find_python) || die "no Python >= 3.12 with venv support found (set BRICKLAY_PYTHON)"
py_ver=$("$base_py" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
key=$( { cat "$req"; echo "python=$py_ver"; } | sha256sum | cut -c1-16)
venv="$cache/venv-$key-py$py_ver"
stamp="$venv/.bricklay-ready"

if [[ ! -f $stamp ]]; then
    # serialise concurrent set-ups
    exec 9>"$cache/.python-env.lock"
    command -v flock >/dev/null && flock 9
fi

if [[ -f $stamp && -x $venv/bin/python ]]; then
    log "using cached venv $venv"
else
    start=$(date +%s)
    log "creating venv $venv with $base_py (Python $py_ver)"
    rm -rf "$venv"
    "$base_py" -m venv "$venv"
    # pip's HTTP cache is not reliably reused (some indexes answer no-store),
    # so keep an explicit wheelhouse: `pip download` skips files already there.
    wheels="$cache/wheels"
    mkdir -p "$wheels"
    common=(--no-input --retries 10 --timeout 60 --cache-dir "$cache/pip" --no-deps --only-binary=:all:)
    ok=0
    for try in 1 2 3; do
        if "$venv/bin/python" -m pip download "${common[@]}" -d "$wheels" -r "$req" >&2; then ok=1; break; fi
        log "pip download failed (try $try); retrying"; sleep $((try * 10))
    done
    [[ $ok -eq 1 ]] || die "pip download -r $req failed"
    "$venv/bin/python" -m pip install "${common[@]}" --no-index --find-links "$wheels" -r "$req" >&2 \
        || die "pip install -r $req failed"
    # Smoke test: torch + the video decoder LeRobot uses must actually load.
    "$venv/bin/python" -c 'import torch, torchcodec.decoders, pyarrow, polars, lerobot.datasets.lerobot_dataset' >&2 \
        || die "venv built but imports fail"
    touch "$stamp"
    log "venv ready in $(( $(date +%s) - start )) s ($(du -sh "$venv" | cut -f1))"
fi

echo "$venv/bin/python"
