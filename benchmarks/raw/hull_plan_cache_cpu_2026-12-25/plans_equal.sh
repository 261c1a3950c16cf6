#!/usr/bin/env bash
# On the GPU host (after `gpu_eval.sh setup` unpacked the carried objects): the hull plans of
# the groups whose objects were carried, worked out there in an empty folder, against the plans
# made on the CPU machine and carried in .stage/cache/hull_budget (same file names = same keys;
# same bytes = the same plan).
M=benchmarks/raw/hull_plan_cache_cpu_2026-12-25
rm -rf /tmp/p && PYTHONPATH=/tmp/site:$PWD MUJOCO_GL=egl CRAYON_JAX_CACHE=$PWD/.stage/cache \
  CRAYON_JAX_HULL_CACHE=/tmp/p python3 $M/scenes_equal.py gpuhost "$OUT" /tmp/assets/mjcf_assets \
  2>&1 | grep -v -i warp
same=0; differ=0; missing=0
for f in /tmp/p/*.json; do
  b=.stage/cache/hull_budget/$(basename "$f")
  if [ ! -f "$b" ]; then missing=$((missing + 1)); elif cmp -s "$f" "$b"; then same=$((same + 1));
  else differ=$((differ + 1)); echo "differs: $(basename "$f")"; fi
done
echo "plans made on the GPU host: $(ls /tmp/p | wc -l); equal to the CPU's: $same; other bytes: $differ; no CPU plan of that key: $missing"
