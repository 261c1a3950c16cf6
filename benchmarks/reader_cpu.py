"""CPU cost of reading drawn prompts (``extract_prompt``) in many processes at once, with
OpenCV's thread pool on (its default: one thread a core) and off (``cv2.setNumThreads(1)``).

The eval sweep reads the geometric policy's images in ``SHARDS x EXTRACT_WORKERS`` spawned
processes (24 on the GPU host) beside the shards' own work; this times that load alone. Each
of ``--procs`` spawned processes reads the same images (``--select sweep``: the corpus's GT
prompts on renders at levels a-d, as the sweep's geometric rows read them) ``--repeats``
times and reports its wall and CPU seconds (``time.process_time``: all its threads). Per
setting: CPU ms a read (mean over processes), wall ms a read, and reads/s of all processes
together (reads / the slowest process's wall). With ``--ref`` (an ``extract_speed.py --save``
file) each setting's outputs are first compared with it in one process (the same outputs
whatever the threads).

Usage (repository root; the corpus as built by ``benchmarks/extract_speed.py``):
  python benchmarks/reader_cpu.py --corpus /tmp/extract_corpus.npz --ref /tmp/extract_ref.json \
      --procs 1,2 --threads default,1 [--repeats 2] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("JAX_PLATFORMS", "cpu")
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _select(labels: list[str], which: str) -> np.ndarray:
    """Indices of the corpus images to read: ``sweep`` (render/ID/GROUP/VIEW/LEVEL) or
    ``all``."""
    if which == "all":
        return np.arange(len(labels))
    return np.array([i for i, lb in enumerate(labels)
                     if lb.startswith("render/") and len(lb.split("/")) == 5])


def _reader(corpus: str, which: str, threads: str, repeats: int, ready, start, queue
            ) -> None:
    """One process: warms up, puts a token on ``ready``, reads the images ``repeats`` times
    once ``start`` is set, then puts (wall s, CPU s, reads, OpenCV threads) on ``queue``."""
    import cv2
    from extract_speed import _time_one, load_corpus

    from crayon_jax.prompts import extract

    _set_threads(threads)
    labels, images = load_corpus(corpus)
    images = images[_select(labels, which)]
    for img in images[:3]:  # warm-up: numba's cache, first calls
        _time_one(extract, img)
    ready.put(0)
    start.wait()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        for img in images:
            _time_one(extract, img)
    queue.put((time.perf_counter() - t0, time.process_time() - c0, repeats * len(images),
               cv2.getNumThreads()))


def _set_threads(threads: str) -> None:
    """OpenCV's threads: ``default`` (its own: one a core) or a number."""
    import cv2

    cv2.setNumThreads(-1 if threads == "default" else int(threads))  # (< 0: the default)


def run_setting(corpus: str, which: str, threads: str, procs: int, repeats: int) -> dict:
    """``procs`` reader processes at once with OpenCV threads ``threads``; their summary."""
    ctx = multiprocessing.get_context("spawn")
    ready, start, queue = ctx.Queue(), ctx.Event(), ctx.Queue()
    ps = [ctx.Process(target=_reader, args=(corpus, which, threads, repeats, ready, start,
                                            queue)) for _ in range(procs)]
    for p in ps:
        p.start()
    for _ in ps:  # every process has imported and warmed up before any clock starts
        ready.get()
    start.set()
    res = [queue.get() for _ in ps]
    for p in ps:
        p.join()
    wall = np.array([r[0] for r in res])
    cpu = np.array([r[1] for r in res])
    reads = np.array([r[2] for r in res])
    return dict(threads=threads, cv2_threads=int(res[0][3]), procs=procs, reads=int(reads.sum()),
                cpu_ms_per_read=float(1e3 * (cpu / reads).mean()),
                wall_ms_per_read=float(1e3 * (wall / reads).mean()),
                reads_per_s=float(reads.sum() / wall.max()))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--corpus", required=True, help="extract_speed.py corpus (.npz)")
    p.add_argument("--ref", help="extract_speed.py --save outputs: checked per setting first")
    p.add_argument("--select", choices=("sweep", "all"), default="sweep",
                   help="images read (module doc)")
    p.add_argument("--procs", default="1,2", help="comma list of process counts")
    p.add_argument("--threads", default="default,1",
                   help="comma list of OpenCV thread settings (default: OpenCV's own)")
    p.add_argument("--repeats", type=int, default=1, help="passes over the images a process")
    p.add_argument("--out", help="write the results (JSON)")
    a = p.parse_args(argv)
    if not Path(a.corpus).is_file():
        raise SystemExit(f"reader_cpu: --corpus {a.corpus}: no such file; build it with "
                         "benchmarks/extract_speed.py --corpus FILE --trialset-dir DIR")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text("")  # writable before the runs
    threads = a.threads.split(",")
    result = dict(corpus=a.corpus, select=a.select, cpu=platform.processor() or
                  platform.machine(), cores=os.cpu_count(), runs=[], checks={})
    if a.ref:
        import extract_speed

        from crayon_jax.prompts import extract

        ref = json.loads(Path(a.ref).read_text())
        labels, images = extract_speed.load_corpus(a.corpus)
        for t in threads:
            _set_threads(t)
            print(f"check, OpenCV threads {t}:", end=" ", flush=True)
            result["checks"][t] = extract_speed.check(ref, labels, images, extract, 1e-6)
    for n in (int(x) for x in a.procs.split(",")):
        for t in threads:
            r = run_setting(a.corpus, a.select, t, n, a.repeats)
            print(json.dumps(r), flush=True)
            result["runs"].append(r)
    if a.out:
        Path(a.out).write_text(json.dumps(result, indent=1))
    if any(c["differing"] for c in result["checks"].values()):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
