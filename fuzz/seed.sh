#!/usr/bin/env bash
# Seeds fuzz/corpus/<target>/ from ../shared/data (real motions, calibrations,
# masks) and from `voxkin synth` volumes. Inputs of targets that take an
# `arbitrary` enum start with four zero bytes, which pick its Raw variant.
set -euo pipefail
cd "$(dirname "$0")"
shared="${VOXKIN_SHARED:-../../shared/data}"
corpus=corpus
mkdir -p "$corpus"/{ply,bvh,calib_toml,easymocap_yaml,middlebury,mask_png,ffi_buffers}
raw() { { printf '\0\0\0\0'; cat; } > "$1"; }
if [ -d "$shared" ]; then
  for f in "$shared"/motions/*.bvh; do
    # The hierarchy and five frames, with the frame count made to match.
    awk 'BEGIN{m=0} /^Frames:/{print "Frames: 5"; next} {print} /^Frame Time/{m=1; n=0; next} m{n++; if(n>=5) exit}' "$f" \
      | raw "$corpus/bvh/$(basename "$f").in"
  done
  for f in "$shared"/calib/*/*.toml; do
    cp "$f" "$corpus/calib_toml/$(basename "$(dirname "$f")")-$(basename "$f")"
  done
  { cat "$shared/calib/easymocap/intri.yml"; printf '\n===\n'; cat "$shared/calib/easymocap/extri.yml"; } \
    | raw "$corpus/easymocap_yaml/a-nerf.in"
  cp "$shared"/multiview/middlebury_dinoSparseRing/*_par.txt "$corpus/middlebury/" 2>/dev/null || true
  i=0
  for f in "$shared"/multiview/middlebury_dinoSparseRing/*.png; do
    i=$((i + 1)); [ "$i" -le 4 ] || break
    cp "$f" "$corpus/mask_png/"
  done
else
  echo "seed.sh: $shared not found; seeding from synthetic data only" >&2
fi
bin=../target/release/voxkin
[ -x "$bin" ] || (cd .. && cargo build --release --quiet)
tmp="$(mktemp -d)"; trap 'rm -rf "$tmp"' EXIT
"$bin" synth --preset chain5 --voxel-size 60 --frames 2 --out "$tmp/s" --quiet
for f in "$tmp"/s/*.ply; do raw "$corpus/ply/$(basename "$f").in" < "$f"; done
printf 'ply\nformat ascii 1.0\ncomment voxel_size 10\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n10 0 0\n' \
  | raw "$corpus/ply/ascii.in"
echo "seeded: $(find "$corpus" -type f | wc -l) files in fuzz/$corpus"
