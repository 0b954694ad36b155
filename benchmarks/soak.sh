#!/usr/bin/env bash
# Long run of the property and fuzz tests: 10,000 hypothesis examples of random grooms and
# parameters, and 10,000 random or mutated files per reader (CI runs 40 of each).
set -euo pipefail
cd "$(dirname "$0")/.."
WARP_CLUMPS_PROPERTY_EXAMPLES="${EXAMPLES:-10000}" python -m pytest -q -p no:cacheprovider \
  tests/test_reliability.py -k "random_grooms or random_parameters or random_bytes or mutated" \
  --hypothesis-show-statistics
