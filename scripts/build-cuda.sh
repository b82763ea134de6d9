#!/usr/bin/env bash
# Build the trainer with candle's CUDA backend (`--features cuda`) on a machine
# without a GPU or a CUDA installation: the compiler and libraries come from
# NVIDIA's PyPI wheels, installed once into a cached venv.
#
#   scripts/build-cuda.sh                    # compute capability 90 (H100/H200)
#   CUDA_COMPUTE_CAP=80 scripts/build-cuda.sh
#
# * nvcc, its headers and the CUDA libraries the backend links (cudart, nvrtc,
#   cublas, cublasLt, curand) and libcu++'s headers: the CUDA 13.0 wheels (`nvidia-cuda-nvcc` etc.;
#   the CUDA 12 `nvidia-cuda-nvcc-cu12` wheels hold ptxas but no nvcc), pinned below;
# * libcuda, the driver, is not a wheel (it comes with the GPU's driver): the link
#   uses a stub with the driver API's symbols from the wheel's `cuda.h` and the
#   driver's soname `libcuda.so.1`, as the CUDA toolkit's own `lib64/stubs` does;
#   at run time the real driver's library is loaded;
# * CUDA_COMPUTE_CAP is set explicitly: candle's kernel build would otherwise ask
#   a GPU for it.
# Output: $BRICKLAY_CUDA_TARGET (default ~/.cache/bricklay/target-cuda)/release/trainer.
# On the machine that runs it the wheel libraries must be found
# (LD_LIBRARY_PATH=$(scripts/build-cuda.sh --print-lib-dir)) and a driver for CUDA 13 installed.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

cache=${BRICKLAY_CACHE:-$HOME/.cache/bricklay}
venv=$cache/cuda-13.0-venv
toolkit=$cache/cuda-13.0-toolkit # nvcc's tree plus lib/ with the linker names
# nvidia-cuda-cccl: libcu++'s <nv/target>, which cuda_fp16.h includes.
# nvidia-nvvm (cicc) pinned too: pip's newest writes PTX that 13.0's ptxas refuses.
wheels=(nvidia-cuda-nvcc==13.0.88 nvidia-nvvm==13.0.88 nvidia-cuda-crt==13.0.88 nvidia-cuda-runtime==13.0.88
    nvidia-cuda-nvrtc==13.0.88 nvidia-cuda-cccl==13.0.85 "nvidia-cublas==13.0.*" "nvidia-curand==10.4.0.*")

if [ "$(cat "$venv/.complete" 2>/dev/null)" != "${wheels[*]}" ]; then
    echo "== installing the CUDA 13.0 wheels into $venv" >&2
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q --disable-pip-version-check "${wheels[@]}"
    echo "${wheels[*]}" >"$venv/.complete"
fi
cu13=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/nvidia/cu13
[ -x "$cu13/bin/nvcc" ] || { echo "error: $cu13/bin/nvcc: not in the wheels" >&2; exit 1; }
if [ "${1:-}" = --print-lib-dir ]; then
    echo "$toolkit/lib"
    exit 0
fi

if [ ! -f "$toolkit/.complete" ]; then
    rm -rf "$toolkit"
    mkdir -p "$toolkit/lib"
    # The linker wants libX.so; the wheels have libX.so.N.
    for f in "$cu13"/lib/lib*.so.*; do
        base=$(basename "$f")
        ln -sf "$f" "$toolkit/lib/$base"
        ln -sf "$f" "$toolkit/lib/${base%%.so.*}.so"
    done
    # The driver stub: every cu* function cuda.h declares (after the _v2 macros).
    gcc -E -P -I"$cu13/include" -x c "$cu13/include/cuda.h" |
        grep -oE '\bcu[A-Za-z0-9_]+[[:space:]]*\(' | tr -d '( \t' | LC_ALL=C sort -u |
        sed 's/.*/void &(void) {}/' >"$toolkit/libcuda-stub.c"
    gcc -shared -fPIC -Wl,-soname,libcuda.so.1 -o "$toolkit/lib/libcuda.so" "$toolkit/libcuda-stub.c"
    touch "$toolkit/.complete"
fi

export PATH=$cu13/bin:$PATH
export CUDA_ROOT=$cu13 CUDA_PATH=$cu13 CUDA_HOME=$cu13
export CUDA_COMPUTE_CAP=${CUDA_COMPUTE_CAP:-90}
export LIBRARY_PATH=$toolkit/lib${LIBRARY_PATH:+:$LIBRARY_PATH}
export CARGO_TARGET_DIR=${BRICKLAY_CUDA_TARGET:-$cache/target-cuda}
echo "== nvcc $(nvcc --version | grep -oE 'release [0-9.]+'), compute capability $CUDA_COMPUTE_CAP, target $CARGO_TARGET_DIR" >&2
start=$SECONDS
cargo build --release -p bricklay-trainer --features cuda
echo "== built $CARGO_TARGET_DIR/release/trainer in $((SECONDS - start)) s" >&2
