#!/usr/bin/env bash
# Runs every fuzz target (or those named) for SECONDS each:
#   fuzz/run.sh 600            # all targets, 10 minutes each
#   fuzz/run.sh 60 bvh ply     # two targets, a minute each
# A crash leaves its input in fuzz/artifacts/<target>/ and stops the script
# with a non-zero status; add that input as a regression test.
set -euo pipefail
cd "$(dirname "$0")"
secs="${1:-60}"; shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(ply bvh calib_toml easymocap_yaml middlebury mask_png ffi_buffers)
[ -d corpus ] || ./seed.sh
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "artifacts/$t"
  # Every crash found so far is replayed first (its root cause also has a
  # unit test in the main crate).
  if [ -d "regressions/$t" ]; then
    echo "== $t: replaying $(ls "regressions/$t" | wc -l) past crashes"
    cargo +nightly fuzz run -O "$t" regressions/"$t"/* -- -runs=1 >/dev/null 2>&1 \
      || { echo "a past crash of $t is back"; exit 1; }
  fi
  echo "== $t for ${secs}s"
  cargo +nightly fuzz run -O "$t" "corpus/$t" -- \
    -max_total_time="$secs" -rss_limit_mb=4096 -max_len=65536 -timeout=20 \
    -artifact_prefix="artifacts/$t/" -print_final_stats=1 2>&1 | tail -n 14
done
