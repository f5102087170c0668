#!/usr/bin/env bash
# GPU checks in one prepared script (<= 8 minutes on a CUDA machine):
#   1. Mitsuba cuda_ad_rgb renders the same content as llvm_ad_rgb on the same poses (depth within
#      1e-5 relative, same valid mask, identical colour) and its groups/s against llvm's;
#   2. FastViDAR base latency at 4 x 640x320 under the timing protocol (omnibench bench), fp16 and
#      bf16, variants full and aha (the paper: 36 ms on an RTX 4090 for base).
# Usage: benchmarks/gpu_check.sh [--cpu] [OUT_DIR]
#   --cpu runs the same steps on the CPU paths (llvm vs llvm, tiny preset, fp32, 64x32, a few
#   calls): what the test suite runs on a machine without a GPU.
# Environment: PYTHON (default: python), GPU_CHECK_GROUPS (default 16).
# Exit status: 0 when every step ran and the render comparison passed, 1 otherwise.
set -uo pipefail

mode=gpu
if [[ "${1:-}" == "--cpu" ]]; then mode=cpu; shift; fi
out="${1:-gpu_check_out}"
py="${PYTHON:-python}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
mkdir -p "$out" || exit 1

if [[ "$mode" == gpu ]]; then
  ref=llvm_ad_rgb test=cuda_ad_rgb height=320 groups="${GPU_CHECK_GROUPS:-16}"
  device=cuda preset=base precisions="fp16 bf16" bench_height=320
  timing=(--min-runs 100 --min-seconds 10)
  step_timeout=150
else
  ref=llvm_ad_rgb test=llvm_ad_rgb height=16 groups="${GPU_CHECK_GROUPS:-2}"
  device=cpu preset=tiny precisions="fp32" bench_height=32
  timing=(--warmup 1 --iters 2)
  step_timeout=120
fi

status=0
step() {  # step NAME CMD...: run with a time limit, log to OUT/NAME.log, remember failures
  local name="$1"; shift
  echo "== $name: $*"
  local t0=$SECONDS
  timeout "$step_timeout" "$@" 2>&1 | tee "$out/$name.log"
  local rc=${PIPESTATUS[0]}
  echo "   ($name: exit $rc, $((SECONDS - t0)) s)"
  [[ $rc -eq 0 ]] || status=1
  return 0
}

echo "gpu_check ($mode) $(date -u '+%Y-%m-%d %H:%M:%S UTC') on $(hostname); output in $out"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader

step poses env OMNIBENCH_MITSUBA_VARIANT="$ref" "$py" "$here/gpu_check.py" poses --groups "$groups" \
  --height "$height" --out "$out/poses.npz"
step "render-$ref" env OMNIBENCH_MITSUBA_VARIANT="$ref" "$py" "$here/gpu_check.py" render \
  --poses "$out/poses.npz" --out "$out/ref.npz"
step "render-$test" env OMNIBENCH_MITSUBA_VARIANT="$test" "$py" "$here/gpu_check.py" render \
  --poses "$out/poses.npz" --out "$out/test.npz"
step compare "$py" "$here/gpu_check.py" compare "$out/ref.npz" "$out/test.npz" --rtol 1e-5

for variant in full aha; do
  for precision in $precisions; do
    step "bench-$preset-$variant-$precision" "$py" -m omnibench bench --method fastvidar --model-size "$preset" \
      --variant "$variant" --device "$device" --precision "$precision" --frames 4 --height "$bench_height" \
      "${timing[@]}" --no-write
  done
done

echo "gpu_check ($mode): $([[ $status -eq 0 ]] && echo all steps passed || echo SOME STEPS FAILED, see $out/*.log)"
exit $status
