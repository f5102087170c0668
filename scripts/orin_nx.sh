#!/usr/bin/env bash
# FastViDAR on a Jetson Orin NX (JetPack 6.x, TensorRT 10.3): from a checkpoint to a row of
# leaderboard/timings.csv.
#
#   scripts/orin_nx.sh --checkpoint runs/base [--out orin-run] [--frames 4 --height 320]
#                      [--set-mode 0] [--lock-clocks] [--precision fp16] [--device "Jetson Orin NX 16GB"]
#   scripts/orin_nx.sh --onnx fastvidar.onnx --model-size base --variant aha ...   # ONNX exported elsewhere
#   scripts/orin_nx.sh --model-size base --variant aha ...                         # random weights (speed only)
#
# Steps: record `nvpmodel -q --verbose`, (optionally `sudo nvpmodel -m ID` and `sudo jetson_clocks`),
# record `jetson_clocks --show`; export the ONNX graph (omnibench export) unless --onnx is given;
# build the engine with `trtexec --fp16`; time it with `--exportTimes` (and a separate profiling
# run); import the log + JSON with `omnibench bench import-trtexec`, labelled with the device and
# power mode. Everything lands in --out; nothing is deleted. See docs/deploy.md.
set -euo pipefail

CHECKPOINT="" ONNX="" PRESET="base" VARIANT="aha" FRAMES=4 HEIGHT=320 OUT="orin-run"
SET_MODE="" LOCK_CLOCKS=0 PRECISION="fp16" DEVICE="Jetson Orin NX 16GB" TIMINGS="leaderboard/timings.csv"
TRTEXEC="${TRTEXEC:-}"
OMNIBENCH="${OMNIBENCH:-omnibench}"   # may be a command line, e.g. "python3 -m omnibench"
read -r -a OMNI <<< "$OMNIBENCH"

usage() { sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-0}"; }

while [[ $# -gt 0 ]]; do
  case "$1" in
    --checkpoint) CHECKPOINT="$2"; shift 2 ;;
    --onnx) ONNX="$2"; shift 2 ;;
    --model-size) PRESET="$2"; shift 2 ;;
    --variant) VARIANT="$2"; shift 2 ;;
    --frames) FRAMES="$2"; shift 2 ;;
    --height) HEIGHT="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --set-mode) SET_MODE="$2"; shift 2 ;;
    --lock-clocks) LOCK_CLOCKS=1; shift ;;
    --precision) PRECISION="$2"; shift 2 ;;
    --device) DEVICE="$2"; shift 2 ;;
    --timings) TIMINGS="$2"; shift 2 ;;
    -h|--help) usage 0 ;;
    *) echo "orin_nx.sh: unknown option $1" >&2; usage 2 ;;
  esac
done

if [[ -z "$TRTEXEC" ]]; then
  if command -v trtexec >/dev/null 2>&1; then TRTEXEC="$(command -v trtexec)"
  elif [[ -x /usr/src/tensorrt/bin/trtexec ]]; then TRTEXEC=/usr/src/tensorrt/bin/trtexec
  else echo "orin_nx.sh: trtexec not found (JetPack puts it in /usr/src/tensorrt/bin); set TRTEXEC=" >&2; exit 2
  fi
fi
command -v nvpmodel >/dev/null 2>&1 || { echo "orin_nx.sh: nvpmodel not found - is this a Jetson?" >&2; exit 2; }
case "$PRECISION" in fp16|fp32|bf16|int8) ;; *) echo "orin_nx.sh: --precision fp16|fp32|bf16|int8" >&2; exit 2 ;; esac

mkdir -p "$OUT"
echo "== power mode and clocks"
if [[ -n "$SET_MODE" ]]; then sudo nvpmodel -m "$SET_MODE"; fi
if [[ "$LOCK_CLOCKS" == 1 ]]; then sudo jetson_clocks; fi
nvpmodel -q --verbose > "$OUT/nvpmodel.txt" 2>&1 || nvpmodel -q > "$OUT/nvpmodel.txt" 2>&1
# "NV Power Mode: MAXN" -> MAXN
POWER_MODE="$(sed -n 's/^NV Power Mode: *//p' "$OUT/nvpmodel.txt" | head -n1)"
POWER_MODE="${POWER_MODE:-unknown}"
(jetson_clocks --show || sudo jetson_clocks --show) > "$OUT/clocks.txt" 2>&1 || echo "(jetson_clocks --show failed)" > "$OUT/clocks.txt"
L4T="$(head -n1 /etc/nv_tegra_release 2>/dev/null || true)"
echo "power mode: $POWER_MODE; $L4T"

echo "== ONNX"
WEIGHTS="random"
if [[ -n "$CHECKPOINT" ]]; then
  CK="$CHECKPOINT"
  if [[ -d "$CK" ]]; then
    if [[ -f "$CK/best.safetensors" ]]; then CK="$CK/best.safetensors"; else CK="$CK/last.safetensors"; fi
  fi
  WEIGHTS="checkpoint:$(sha256sum "$CK" | cut -c1-12)"
fi
if [[ -z "$ONNX" ]]; then
  ONNX="$OUT/fastvidar.onnx"
  if [[ -n "$CHECKPOINT" ]]; then
    "${OMNI[@]}" export --checkpoint "$CHECKPOINT" --onnx "$ONNX" --frames "$FRAMES" --height "$HEIGHT" \
      --engine-precision "$PRECISION"
  else
    "${OMNI[@]}" export --model-size "$PRESET" --variant "$VARIANT" --onnx "$ONNX" --frames "$FRAMES" \
      --height "$HEIGHT" --engine-precision "$PRECISION"
  fi
elif [[ ! -f "$ONNX" ]]; then
  echo "orin_nx.sh: $ONNX does not exist" >&2; exit 2
fi
STEM="$OUT/$(basename "${ONNX%.onnx}")"
FLAG=""; [[ "$PRECISION" != fp32 ]] && FLAG="--$PRECISION"

echo "== build engine ($PRECISION)"
"$TRTEXEC" --onnx="$ONNX" --saveEngine="$STEM.$PRECISION.engine" $FLAG \
  --timingCacheFile="$STEM.timing.cache" --skipInference 2>&1 | tee "$STEM.build.log"

echo "== time engine"
"$TRTEXEC" --loadEngine="$STEM.$PRECISION.engine" --warmUp=500 --iterations=100 --duration=10 \
  --percentile=90,95,99 --useSpinWait --exportTimes="$STEM.times.json" \
  --separateProfileRun --exportProfile="$STEM.profile.json" 2>&1 | tee "$STEM.trtexec.log"

echo "== import into $TIMINGS"
"${OMNI[@]}" bench import-trtexec --log "$STEM.trtexec.log" --times "$STEM.times.json" \
  --profile "$STEM.profile.json" --device "$DEVICE" --power-mode "$POWER_MODE" \
  --nvpmodel "$(cat "$OUT/nvpmodel.txt")" --clocks "$(cat "$OUT/clocks.txt")" --driver "$L4T" \
  --method fastvidar --model-size "$PRESET" --variant "$VARIANT" --weights "$WEIGHTS" \
  --frames "$FRAMES" --height "$HEIGHT" --precision "$PRECISION" --timings "$TIMINGS"
