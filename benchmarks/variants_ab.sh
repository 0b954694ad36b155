#!/usr/bin/env bash
# Time several versions of the package on one GPU in one run: warm resident head-hair calls (best
# of 5, round_ab.py's defaults arm), each version installed into a directory of its own, timed in
# turn so that drift on the machine falls on all of them. Compares code that a runtime setting
# cannot switch (a kernel's registers are set by all of its code); each run's "clump ids equal"
# compares a version with itself (one arm). Make the versions on the host:
#   git archive <commit> warp_clumps kernels pyproject.toml README.md | tar -x -C .device/var/<name>
# then, on the GPU machine, with Warp on PYTHONPATH's $HOME/site (shared/device/README.md):
#   VARIANTS="base new" PASSES=2 bash benchmarks/variants_ab.sh > variants.txt
# VARIANT_SCRIPT runs another benchmark in each version instead (the arguments after the script's
# name, run in benchmarks/), e.g. VARIANT_SCRIPT="neighbours_profile.py --device cuda:0".
set -uo pipefail
VARIANTS=${VARIANTS:?names of directories under .device/var}
PASSES=${PASSES:-1}
[[ "$PASSES" =~ ^[1-9][0-9]*$ ]] || { echo "PASSES must be a whole number from 1, not '$PASSES'"; exit 2; }
root=$(cd "$(dirname "$0")/.." && pwd)
for v in $VARIANTS; do
  python3 -m pip install -q --no-deps --no-build-isolation --no-index --target "$HOME/site_$v" "$root/.device/var/$v" \
    > /dev/null 2>&1 || echo "install $v failed"
done
cd "$root/benchmarks" || exit 2
failed=0
for pass in $(seq "$PASSES"); do
  for v in $VARIANTS; do
    echo "== variant $v pass $pass"
    if [ -n "${VARIANT_SCRIPT:-}" ]; then
      # shellcheck disable=SC2086  # the script's name and its arguments, split on spaces
      PYTHONPATH="$HOME/site_$v:$HOME/site" timeout "${VARIANT_TIMEOUT:-100}" python3 $VARIANT_SCRIPT 2>&1
    else
      PYTHONPATH="$HOME/site_$v:$HOME/site" timeout "${VARIANT_TIMEOUT:-100}" python3 round_ab.py --device cuda:0 \
        --sizes "${SIZES:-100000,1000000}" --turns 1 --repeats 5 --arms defaults 2>&1
    fi
    status=$?
    [ $status -eq 0 ] || { echo "== variant $v pass $pass: exit status $status"; failed=1; }
  done
done
exit $failed
