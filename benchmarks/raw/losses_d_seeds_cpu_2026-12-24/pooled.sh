# Pooled sign tests over the three seeds (0, 1, 2): the one-row-only counts of paired_s{0,1,2}.md
# summed per comparison and split, then metrics.sign_test.
.venv/bin/python - <<'PY'
import json
from pathlib import Path
from crayon_jax.eval.metrics import sign_test
R = Path("benchmarks/raw/losses_d_seeds_cpu_2026-12-24")
for pair in ("lt_vs_lo", "lo_vs_lp", "lt_vs_lp"):
    tot = {}
    for seed in (0, 1, 2):
        for line in (R / f"paired_s{seed}_{pair}.jsonl").read_text().splitlines():
            r = json.loads(line)
            t = tot.setdefault(r["split"], [0, 0, 0])
            t[0] += r["a_only"]; t[1] += r["b_only"]; t[2] += r["trials"]
    for split, (a, b, n) in tot.items():
        print(f"{pair} {split}: trial-rows {n}, A only {a}, B only {b}, sign p {sign_test(a, b):.3g}")
PY
