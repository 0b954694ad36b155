#!/usr/bin/env bash
# Time register caps on one GPU in one run: warm resident head-hair calls (best of 5, round_ab.py's
# defaults arm), each setting of WARP_CLUMPS_MAX_REGISTERS (kernels/registers.py) in a process of
# its own, taken in turn so that drift on the machine falls on all of them. Settings are separated
# by ";" ("default": the package's own caps). List the registers and spills a setting gives first,
# without a GPU: WARP_CLUMPS_MAX_REGISTERS="..." python benchmarks/kernel_registers.py
#   CAPS_SETTINGS="default;relabel_and_finish_clumps=32" PASSES=2 bash benchmarks/caps_ab.sh
set -uo pipefail
SETTINGS=${CAPS_SETTINGS:?settings of WARP_CLUMPS_MAX_REGISTERS, separated by ";"}
cd benchmarks
IFS=';' read -ra settings <<< "$SETTINGS"
for pass in $(seq "${PASSES:-1}"); do
  for setting in "${settings[@]}"; do
    value=$setting
    [ "$setting" = "default" ] && value=""
    echo "== caps $setting pass $pass"
    WARP_CLUMPS_MAX_REGISTERS="$value" timeout "${SETTING_TIMEOUT:-100}" python3 round_ab.py --device cuda:0 \
      --sizes "${SIZES:-100000,1000000}" --turns 1 --repeats 5 --arms defaults 2>&1 | grep -v "^#"
  done
done
