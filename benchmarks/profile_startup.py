"""Where an eval process's start-up goes: every XLA compile by source site and program.

Usage:
  python benchmarks/profile_startup.py --json out.json -- --trialset large \
      --trialset-dir .trialset_large --split seen,unseen --policy vla:.stage/ckpt --level d \
      --backend native --only-ids 1343 --decoder stepwise --no-media --out /tmp/ev_prof

Runs ``experiments.eval`` (the arguments after ``--``) in this process with JAX's backend
compile and persistent-cache read wrapped (``jax._src.compiler``, private: a diagnostic, pinned
jax). For each compile it records the program name, its seconds and the innermost three frames
of this project's code that asked for it; for each cache read, its seconds and whether it hit.
Writes one JSON file: the process wall, the seconds before the eval started (imports, set-up),
compiles summed by site and by program, cache hits, and the run's ``timings.jsonl`` group
events (their per-row seconds), so a GPU host's first-group time can be split into compiles
and the rest. The eval's own outputs are as without this wrapper.
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib
import runpy
import sys
import time
import traceback

T0 = time.perf_counter()
ROOT = str(pathlib.Path(__file__).resolve().parents[1]) + "/"


def _site() -> str:
    frames = [f for f in traceback.extract_stack()
              if f.filename.startswith(ROOT) and "/.venv/" not in f.filename
              and not f.filename.endswith("profile_startup.py")]
    return " < ".join(f"{f.filename[len(ROOT):]}:{f.lineno}" for f in frames[::-1][:3]) or "?"


def main() -> None:
    argv = sys.argv[1:]
    if "--" not in argv:
        sys.exit("profile_startup.py: put the experiments.eval arguments after `--`")
    cut = argv.index("--")
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", required=True, help="where to write the profile")
    a = ap.parse_args(argv[:cut])
    eval_args = argv[cut + 1:]
    out_json = pathlib.Path(a.json)
    out_json.parent.mkdir(parents=True, exist_ok=True)

    import jax._src.compiler as compiler

    compiles: list[dict] = []
    reads: list[dict] = []
    orig_compile, orig_read = compiler.backend_compile_and_load, compiler._cache_read

    def compile_wrapped(backend, module, *rest, **kw):
        t = time.perf_counter()
        exe = orig_compile(backend, module, *rest, **kw)
        compiles.append({"name": str(module.operation.attributes["sym_name"]).strip('"'),
                         "s": time.perf_counter() - t, "site": _site(),
                         "at": t - T0})
        return exe

    def read_wrapped(*args, **kw):
        t = time.perf_counter()
        got = orig_read(*args, **kw)
        reads.append({"s": time.perf_counter() - t, "hit": got[0] is not None,
                      "name": str(args[0]) if args else ""})
        return got

    compiler.backend_compile_and_load = compile_wrapped
    compiler._cache_read = read_wrapped
    started = time.perf_counter() - T0
    sys.argv = ["experiments.eval", *eval_args]
    rc = 0
    try:
        runpy.run_module("experiments.eval", run_name="__main__")
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    wall = time.perf_counter() - T0

    by_site, by_name = collections.defaultdict(list), collections.defaultdict(list)
    for c in compiles:
        by_site[c["site"]].append(c["s"])
        by_name[c["name"]].append(c["s"])

    def table(d):
        rows = [{"key": k, "n": len(v), "s": round(sum(v), 3)} for k, v in d.items()]
        return sorted(rows, key=lambda r: -r["s"])

    out_dir = None
    if "--out" in eval_args:
        out_dir = pathlib.Path(eval_args[eval_args.index("--out") + 1])
    groups = []
    if out_dir is not None and (out_dir / "timings.jsonl").exists():
        groups = [json.loads(line) for line in (out_dir / "timings.jsonl").read_text().splitlines()
                  if '"group"' in line]
    import jax

    prof = {"argv": eval_args, "rc": rc, "device": str(jax.devices()[0].device_kind),
            "wall_s": round(wall, 2), "before_eval_s": round(started, 2),
            "compiles": len(compiles), "compile_s": round(sum(c["s"] for c in compiles), 2),
            "cache_reads": len(reads), "cache_hits": sum(r["hit"] for r in reads),
            "cache_read_s": round(sum(r["s"] for r in reads), 2),
            "by_site": table(by_site), "by_program": table(by_name)[:40], "groups": groups}
    out_json.write_text(json.dumps(prof, indent=1))
    print(f"profile_startup: {len(compiles)} compiles, {prof['compile_s']} s of {prof['wall_s']} s "
          f"wall; cache {prof['cache_hits']}/{len(reads)} hits; wrote {out_json}", file=sys.stderr)
    for r in prof["by_site"][:15]:
        print(f"  {r['n']:4d} {r['s']:8.2f} s  {r['key']}", file=sys.stderr)
    sys.exit(rc)


if __name__ == "__main__":
    main()
