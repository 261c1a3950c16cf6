"""Where the policy's GPU time goes: a device trace of the jitted policy, summed per kernel.

Usage (one GPU): ``python benchmarks/profile_policy.py --config small --batch 4096 --out DIR``.
Compiles the policy, runs it warm, then traces ``--runs`` calls with ``jax.profiler`` and sums
the device-side events of the trace by kernel name (with the HLO op each kernel came from,
where the trace names it). Writes ``DIR/profile_summary.json`` (top kernels, totals, XLA cost
analysis) and ``DIR/policy_hlo.txt.gz`` (the optimised HLO, to look fusions up by name).
Prints the top of the table last.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import glob
import gzip
import json
import os
import tempfile
import time

import jax
from _timing import cost_of, tile_batch

from crayon_jax.model.config import get_config
from crayon_jax.model.policy import make_policy_fn


def device_events(trace_path: str) -> list[dict]:
    """Complete events (``ph == "X"``) of device processes in a perfetto trace JSON."""
    with gzip.open(trace_path) as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    names = {e["pid"]: e["args"]["name"] for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    dev = {pid for pid, n in names.items() if "/device:" in n}
    return [e for e in events if e.get("ph") == "X" and e.get("pid") in dev]


def summarize(events: list[dict], runs: int, top: int = 40) -> dict:
    """Per-kernel totals (ms per policy call), largest first."""
    per = collections.defaultdict(lambda: [0.0, 0, ""])
    for e in events:
        args = e.get("args") or {}
        key = e["name"]
        per[key][0] += e.get("dur", 0.0) / 1e3 / runs
        per[key][1] += 1
        per[key][2] = per[key][2] or str(args.get("hlo_op", args.get("long_name", "")))[:160]
    rows = sorted(per.items(), key=lambda kv: -kv[1][0])
    total = sum(v[0] for v in per.values())
    return dict(total_ms_per_call=total, n_kernels=len(rows), top=[
        dict(name=k[:120], ms=round(v[0], 3), frac=round(v[0] / max(total, 1e-9), 4),
             launches_per_call=v[1] / runs, hlo=v[2]) for k, v in rows[:top]])


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--config", default="small")
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--attn", default=None, help="ModelConfig.attn_impl (default: the preset's)")
    p.add_argument("--out", default="profile_policy")
    a = p.parse_args()
    os.makedirs(a.out, exist_ok=True)
    cfg = get_config(a.config)
    if a.attn:
        cfg = dataclasses.replace(cfg, attn_impl=a.attn)
    # attn=None: the kernel is the config's (--attn), as recorded below, not the policy's
    # "auto" choice.
    policy = make_policy_fn(cfg.create(jax.random.key(0)), cfg, attn=None)
    obs = jax.device_put(tile_batch(cfg.fake_obs(64), a.batch))
    compiled = policy.jitted.lower(policy.state, obs).compile()
    with gzip.open(os.path.join(a.out, "policy_hlo.txt.gz"), "wt") as f:
        f.write(compiled.as_text())
    cost = cost_of(compiled)
    jax.block_until_ready(compiled(policy.state, obs))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(policy.state, obs))
    wall = time.perf_counter() - t0
    trace_dir = tempfile.mkdtemp(prefix="policy_trace_")
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
        for _ in range(a.runs):
            jax.block_until_ready(compiled(policy.state, obs))
    path, = glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True)
    summary = summarize(device_events(path), a.runs)
    summary.update(config=a.config, attn_impl=cfg.attn_impl, batch=a.batch, wall_s=wall,
                   predictions_per_s=a.batch / wall, device=jax.devices()[0].device_kind,
                   xla_flops_per_pred=float(cost.get("flops", 0)) / a.batch,
                   xla_bytes_per_pred=float(cost.get("bytes accessed", 0)) / a.batch)
    with open(os.path.join(a.out, "profile_summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(json.dumps({k: v for k, v in summary.items() if k != "top"}))
    for r in summary["top"][:25]:
        print(f"{r['ms']:9.3f} ms {100 * r['frac']:5.1f}% x{r['launches_per_call']:<4g} "
              f"{r['name'][:60]}  {r['hlo'][:60]}")


if __name__ == "__main__":
    main()
