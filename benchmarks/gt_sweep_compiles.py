"""Wall time and XLA compile count of a GT sweep (``experiments.gt_partnet``), one checkout
against another, in one run (issue 21: samplers compile once per batch size, not per scene).

    python -m benchmarks.gt_sweep_compiles --baseline /tmp/crayon_base \\
        --ids 7221,3763,40147,10040 --trials 64 --out benchmarks/raw/gt_sweep_compiles_cpu.json

``--baseline`` (and optionally ``--after``) are copies of checkouts (``git archive <rev> |
tar -x -C DIR``), so uncommitted edits of a shared tree stay out. Each checkout runs the same
sweep in a fresh subprocess (imports from its own tree, no persistent compile cache), first
the baseline, then the newer one. Per checkout: total wall time, backend compiles (count,
seconds, and per compiled program name), per-object wall time with the compile count so far,
and the sweep's results (success rate per joint and mode), so a reader can see both
give the same outcomes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from experiments._cli import git_hash

_CHILD = r"""
import collections, json, logging, re, sys, time
sys.path.insert(0, sys.argv[1])
import jax
from jax import monitoring
events = []
monitoring.register_event_duration_secs_listener(
    lambda name, d, **kw: events.append((name, d)))
jax.config.update("jax_log_compiles", True)  # names of the compiled programs
names = collections.Counter()
class _Names(logging.Handler):
    def emit(self, record):
        m = re.search(r"Finished XLA compilation of (\S+)", record.getMessage())
        if m:
            names[m.group(1)] += 1
logging.getLogger("jax").addHandler(_Names())
import tqdm
per_object, t_obj = [], [time.perf_counter()]
_update = tqdm.tqdm.update
def update(self, n=1):  # one object finished: its wall time and compiles so far
    per_object.append(dict(wall_s=round(time.perf_counter() - t_obj[0], 2),
                           compiles=sum(e[0].endswith("backend_compile_duration")
                                        for e in events)))
    t_obj[0] = time.perf_counter()
    return _update(self, n)
tqdm.tqdm.update = update
from experiments import gt_partnet
import crayon_jax
t0 = time.perf_counter()
gt_partnet.main(sys.argv[2:])
wall = time.perf_counter() - t0
comp = [d for n, d in events if n.endswith("backend_compile_duration")]
print("RESULT " + json.dumps(dict(wall_s=round(wall, 2), compiles=len(comp),
                                  compile_s=round(sum(comp), 2), per_object=per_object,
                                  programs=dict(names.most_common()),
                                  package=crayon_jax.__file__)))
"""


def run_checkout(root: Path, assets: Path, ids: str, trials: int, out_dir: Path) -> dict:
    """One sweep in a fresh interpreter importing ``root``'s code; returns its measurements."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", CRAYON_JAX_COMPILE_CACHE="off",
               PYTHONPATH=str(root))
    args = [sys.executable, "-c", _CHILD, str(root), "--assets", str(assets), "--ids", ids,
            "--trials", str(trials), "--out", str(out_dir)]
    p = subprocess.run(args, cwd=root, env=env, capture_output=True, text=True)
    line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
    if p.returncode or not line:
        raise RuntimeError(f"sweep in {root} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    res = json.loads(line[0][len("RESULT "):])
    sweep = json.loads((out_dir / "gt_partnet.json").read_text())
    res["rates"] = {f"{oid}/{r['joint']}/{r['mode']}": r.get("rate", r.get("error"))
                    for oid, rec in sweep.items() for r in rec.get("joints", [])}
    return res


def main(argv=None) -> None:
    """Runs the baseline checkout, then this one; writes both to ``--out``."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", required=True, help="folder of the older checkout")
    p.add_argument("--baseline-rev", default="", help="its git revision (recorded)")
    p.add_argument("--after", default=None,
                   help="folder of the newer checkout (default: this one)")
    p.add_argument("--after-rev", default="", help="its git revision (default: HEAD here)")
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--ids", required=True)
    p.add_argument("--trials", type=int, default=64)
    p.add_argument("--out", required=True, help="raw JSON to write")
    a = p.parse_args(argv)
    here = Path(a.after).resolve() if a.after else Path(__file__).resolve().parents[1]
    rev = a.after_rev or git_hash(here)
    assets = Path(a.assets).resolve()
    out = dict(command=" ".join([Path(sys.executable).name, "-m", "benchmarks.gt_sweep_compiles",
                                 *(argv or sys.argv[1:])]),
               date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), device="cpu-2core",
               code_version=rev, baseline_version=a.baseline_rev, ids=a.ids.split(","),
               trials=a.trials, backend="native", modes=["suction", "grasp"])
    with tempfile.TemporaryDirectory() as tmp:
        for name, root in (("baseline", Path(a.baseline).resolve()), ("after", here)):
            print(f"running {name} ({root})", flush=True)
            out[name] = run_checkout(root, assets, a.ids, a.trials, Path(tmp) / name)
            print(json.dumps({k: v for k, v in out[name].items() if k != "rates"}), flush=True)
    b, n = out["baseline"], out["after"]
    out["same_rates"] = b["rates"] == n["rates"]
    out["speedup"] = round(b["wall_s"] / n["wall_s"], 2)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: out[k] for k in ("speedup", "same_rates")}))


if __name__ == "__main__":
    main()
