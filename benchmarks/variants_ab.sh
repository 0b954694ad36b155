#!/usr/bin/env bash
# Time several versions of the package on one GPU in one run: warm resident head-hair calls (best
# of 5, round_ab.py's defaults arm), each version installed into a directory of its own, timed in
# turn so that drift on the machine falls on all of them. Compares code that a runtime setting
# cannot switch (a kernel's registers are set by all of its code). Make the versions on the host:
#   git archive <commit> warp_clumps kernels pyproject.toml README.md | tar -x -C .device/var/<name>
# then, on the GPU machine, with Warp on PYTHONPATH's $HOME/site (shared/device/README.md):
#   VARIANTS="base new" PASSES=2 bash benchmarks/variants_ab.sh > variants.txt
set -uo pipefail
VARIANTS=${VARIANTS:?names of directories under .device/var}
root=$PWD
for v in $VARIANTS; do
  python3 -m pip install -q --no-deps --no-build-isolation --no-index --target "$HOME/site_$v" "$root/.device/var/$v" \
    > /dev/null 2>&1 || echo "install $v failed"
done
cd benchmarks
for pass in $(seq "${PASSES:-1}"); do
  for v in $VARIANTS; do
    echo "== variant $v pass $pass"
    PYTHONPATH="$HOME/site_$v:$HOME/site" timeout "${VARIANT_TIMEOUT:-100}" python3 round_ab.py --device cuda:0 \
      --sizes "${SIZES:-100000,1000000}" --turns 1 --repeats 5 --arms defaults 2>&1 | grep -v "^#"
  done
done
