#!/usr/bin/env bash
# Regenerates the README's pictures with aobake's own commands, from the example mesh
# (examples/spot, public domain) and the example sky (examples/env/sky.exr):
#   bash docs/pictures/make.sh
# Deterministic: the default seed gives the same bytes on every run.
set -euo pipefail
cd "$(dirname "$0")/../.."
out=docs/pictures
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# The maps as a game engine would import them: 8-bit PNG, linear values (import as non-colour).
# The default bake: 16 rays a texel, denoised by the built-in filter.
aobake examples/spot/spot.obj --res 512 --format png8 --out-dir "$tmp" -q
cp "$tmp/spot_ao.png" "$out/spot_ao.png"
cp "$tmp/spot_bent.png" "$out/spot_bent.png"
# Constant ambient | with AO | bent-normal environment lighting (--size is per panel).
aobake preview examples/spot/spot.obj --env examples/env/sky.exr --res 512 --size 320x320 \
    -o "$out/spot_preview.png"
ls -l "$out"
