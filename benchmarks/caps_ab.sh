#!/usr/bin/env bash
# Time register caps on one GPU in one run: warm resident head-hair calls (best of 5, round_ab.py's
# defaults arm), each setting of WARP_CLUMPS_MAX_REGISTERS (kernels/registers.py: caps on top of
# the package's DEFAULT_CAPS; "name=0" leaves a kernel to the compiler) in a process of its own,
# taken in turn so that drift on the machine falls on all of them. Settings are separated by ";"
# ("default": the package's own caps; "slab_sums=0,sum_listed_slice_costs=0": none). List the
# registers and spills a setting gives first, without a GPU:
#   WARP_CLUMPS_MAX_REGISTERS="..." python benchmarks/kernel_registers.py
# then, on the GPU machine, with the package installed and Warp importable:
#   CAPS_SETTINGS="default;relabel_and_finish_clumps=40" PASSES=2 bash benchmarks/caps_ab.sh
# Also: SIZES (curves, comma-separated; default 100000,1000000), SETTING_TIMEOUT (seconds a run,
# default 100), PYTHON (default python3). Exits 1 if any run failed or timed out.
set -uo pipefail
SETTINGS=${CAPS_SETTINGS:?settings of WARP_CLUMPS_MAX_REGISTERS, separated by ";"}
PASSES=${PASSES:-1}
[[ "$PASSES" =~ ^[1-9][0-9]*$ ]] || { echo "PASSES must be a whole number from 1, not '$PASSES'"; exit 2; }
cd "$(dirname "$0")" || exit 2
IFS=';' read -ra fields <<< "$SETTINGS"
settings=()
for field in "${fields[@]}"; do
  field=$(echo "$field" | xargs)  # trimmed
  [ -n "$field" ] && settings+=("$field")
done
[ ${#settings[@]} -gt 0 ] || { echo "CAPS_SETTINGS names no setting"; exit 2; }
failed=0
for pass in $(seq "$PASSES"); do
  for setting in "${settings[@]}"; do
    value=$setting
    [ "$setting" = "default" ] && value=""
    echo "== caps $setting pass $pass"
    WARP_CLUMPS_MAX_REGISTERS="$value" timeout "${SETTING_TIMEOUT:-100}" "${PYTHON:-python3}" round_ab.py \
      --device cuda:0 --sizes "${SIZES:-100000,1000000}" --turns 1 --repeats 5 --arms defaults 2>&1
    status=$?
    [ $status -eq 0 ] || { echo "== caps $setting pass $pass: exit status $status"; failed=1; }
  done
done
exit $failed
