"""``extract_prompt`` per image on real renders: a fixed corpus, its outputs saved and compared,
and the time of this checkout's extractor against one of an earlier git revision.

The corpus (built once, kept outside the repository): views of a trial set's groups rendered
as in the eval sweep (``harness.scene_of`` / ``render_group``, nominal lights), each view's GT
prompt (``draw.prompt_from_pose``) drawn at levels a-d, the same prompt with its strokes turned
by 10-40 % (``noise.perturb_prompt``, perp) at levels b-d, one hand-drawn-style drawing
(``extraction.draw_hand_style``) per view, random prompts on a gray image (dots hidden under
their strokes among them), and the hand-made cases of ``tests/prompts/test_extract.py``
(the extractor's errors are outputs too).

Usage (from the repository root; MUJOCO_GL=egl as in .ci/run):
  python benchmarks/extract_speed.py --corpus /tmp/extract_corpus.npz \
      --trialset-dir .trialset_large --assets mjcf_assets --groups 10 --views 5 \
      [--save /tmp/extract_ref.json] [--check /tmp/extract_ref.json] \
      [--time [--baseline-rev REV | --baseline-file FILE] [--repeats 1] [--out FILE.json]]
--corpus is built if the file does not exist (renders: --trialset-dir, --assets). --save writes
every image's Prompt and ExtractionReport (or error) as JSON; --check compares this checkout's
outputs with such a file (floats to --tol px, the rest exactly) and exits 1 on a difference;
--time prints per-image ms, with --baseline-rev of ``crayon_jax/prompts/extract.py`` at that
revision (loaded from git as a separate module) timed on the same images, interleaved.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")
GRAY = (128, 128, 128)


def _prompt(contact, up, fwd, move, valid=(True, True, True, True)):
    from crayon_jax.types import Prompt

    return Prompt(contact_px=np.asarray(contact, np.float64), up_px=np.asarray(up, np.float64),
                  forward_px=np.asarray(fwd, np.float64), move_px=np.asarray(move, np.float64),
                  valid=np.asarray(valid))


def _edge_cases() -> list[tuple[str, np.ndarray]]:
    """The hand-made images of ``tests/prompts/test_extract.py``: (label, ``[H, W, 3]``)."""
    import jax.numpy as jnp

    from crayon_jax import constants, geometry
    from crayon_jax.prompts import draw
    from crayon_jax.types import Camera, Pose

    gray = np.full((336, 336, 3), 128, np.uint8)
    out = []
    f = constants.FOCAL_PX
    p = jnp.array([0.5 / f * 5.0, 0.5 / f * 5.0, 5.0])
    pose = Pose(contact=p, up=jnp.array([-1.0, 0, 0]), forward=jnp.array([0, -1.0, 0]),
                move_dir=jnp.array([-1.0, 0, 0]))
    pr = draw.prompt_from_pose(pose, Camera(K=geometry.intrinsics(), world_from_cam=jnp.eye(4)))
    out.append(("edge/hand_worked", draw.draw_prompt(gray, pr, "d")))
    pr = _prompt([120.3, 200.7], [-9.0, 8.0], [7.0, 9.5], [-2.0, -9.8])
    out += [(f"edge/levels_{lv}", draw.draw_prompt(gray, pr, lv)) for lv in "abcd"]
    pr = _prompt([142.55783, 128.41934], [-0.47195, -8.38741], [-9.00681, 8.54695],
                 [9.08857, 4.17108])
    out.append(("edge/hidden_dot", draw.draw_prompt(gray, pr, "d")))
    pr = _prompt([150.5, 150.5], [0.0, 8.0], [9.0, 0.0], [0.0, 10.0])
    out.append(("edge/red_under_yellow", draw.draw_prompt(gray, pr, "d")))
    pr = _prompt([100.5, 100.5], [-10.0, 3.0], [4.0, 10.0], [0.0, -10.0])
    img = draw.draw_prompt(gray, pr, "b")
    draw.draw_stroke(img, np.array([100.5, 100.5]), np.array([10.0, 6.0]), (255, 0, 255), 5)
    out.append(("edge/unknown_colour", img))
    pr = _prompt([200.5, 90.5], [-11.0, 4.0], [3.0, 12.0], [9.0, -4.0])
    img = draw.draw_prompt(gray, pr, "b").astype(np.int16)
    red = np.all(img == (255, 0, 0), axis=-1)
    for label, col in (("tol20", (235, 20, 20)), ("tol55", (200, 60, 60))):
        shifted = img.copy()
        shifted[red] = col
        out.append((f"edge/colour_{label}", shifted.astype(np.uint8)))
    pr = _prompt([100.5, 100.5], [-10.0, 3.0], [4.0, 10.0], [0.0, -10.0])
    img = draw.draw_prompt(gray, pr, "d")
    speck = img.copy()
    speck[300, 300] = (0, 0, 255)
    out.append(("edge/speck", speck))
    brown = np.full((336, 336, 3), (130, 110, 90), np.uint8)
    out.append(("edge/no_dot", brown))
    out.append(("edge/one_stroke_no_dot", draw.draw_prompt(
        brown, pr.replace(valid=np.array([False, True, False, False])), "d")))
    out.append(("edge/two_dots", draw.draw_prompt(
        img, _prompt([250.5, 60.5], [0, 0], [0, 0], [0, 0]), "a")))
    out.append(("edge/gray", gray))
    # axis-aligned strokes on pixel centres and corners (symmetric: ties in the fits)
    for j, c in enumerate(([60.5, 60.5], [61.0, 61.0], [80.5, 81.0])):
        for k, (u, f_, m) in enumerate((([0, 12.0], [12.0, 0], [0, -10.0]),
                                        ([-9.0, 9.0], [9.0, 9.0], [7.07, -7.07]))):
            pr = _prompt(c, u, f_, m)
            out.append((f"edge/aligned_{j}{k}", draw.draw_prompt(gray, pr, "d")))
    return out


def _random_gray(n: int, rng: np.random.Generator) -> list[tuple[str, np.ndarray]]:
    """Random prompts (8-16 px strokes, 10 px yellow) on a gray image at random levels."""
    from crayon_jax.prompts import draw

    gray = np.full((336, 336, 3), 128, np.uint8)
    out = []
    for i in range(n):
        c = rng.uniform(40, 296, 2)
        vs = []
        for length in (rng.uniform(8, 16), rng.uniform(8, 16), 10.0):
            a = rng.uniform(0, 2 * np.pi)
            vs.append(length * np.array([np.cos(a), np.sin(a)]))
        lv = "abcd"[i % 4] if i % 3 else "d"
        out.append((f"gray/{i}/{lv}", draw.draw_prompt(gray, _prompt(c, *vs), lv)))
    return out


def _render_cases(trialset_dir: str, assets: str, n_groups: int, n_views: int,
                  rng: np.random.Generator) -> list[tuple[str, np.ndarray]]:
    """Renders of ``n_groups`` groups spread over the trial set, ``n_views`` views each, drawn
    at levels a-d, with noise at b-d, and hand-drawn style at d (module docstring)."""
    import jax
    import jax.numpy as jnp

    from crayon_jax.eval import extraction, harness, trialset
    from crayon_jax.prompts import draw, noise
    from crayon_jax.types import Camera, tree_index

    groups = [g for g in trialset.load(trialset_dir) if g.n > 0]
    pick = np.unique(np.linspace(0, len(groups) - 1, n_groups).round().astype(int))
    out = []
    for gi in pick:
        g = groups[gi]
        t0 = time.perf_counter()
        renders = harness.render_group(harness.scene_of(g, assets), g)
        t = g.trials
        cam = Camera(K=np.asarray(t.camera.K), world_from_cam=np.asarray(t.camera.world_from_cam))
        prompts = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(t.pose, cam))
        noisy = jax.tree_util.tree_map(np.asarray, noise.perturb_prompt(
            jax.random.PRNGKey(int(g.index)), jax.tree_util.tree_map(jnp.asarray, prompts),
            0.1, 0.4, "perp"))
        views = np.unique(np.linspace(0, g.n - 1, min(n_views, g.n)).round().astype(int))
        for i in views:
            rgb = renders["rgb"][i]
            pr, pn = tree_index(prompts, int(i)), tree_index(noisy, int(i))
            tag = f"render/{g.object_id}/{g.index}/{i}"
            out += [(f"{tag}/{lv}", draw.draw_prompt(rgb, pr, lv)) for lv in "abcd"]
            out += [(f"{tag}/noise/{lv}", draw.draw_prompt(rgb, pn, lv)) for lv in "bcd"]
            out.append((f"{tag}/hand/d", extraction.draw_hand_style(rgb, pr, "d", rng)))
        print(f"group {g.index} ({g.object_id}): {len(views)} views, "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
    return out


def build_corpus(path: Path, a) -> tuple[list[str], np.ndarray]:
    """Builds and writes the corpus (module docstring); returns (labels, images ``[N, H, W,
    3]``)."""
    rng = np.random.default_rng(a.seed)
    cases = _edge_cases() + _random_gray(a.gray, rng)
    if a.groups > 0:
        if not (a.trialset_dir and Path(a.assets).is_dir()):
            raise SystemExit("extract_speed: building the corpus needs --trialset-dir and "
                             "--assets (or --groups 0)")
        cases += _render_cases(a.trialset_dir, a.assets, a.groups, a.views, rng)
    labels = [c[0] for c in cases]
    images = np.stack([c[1] for c in cases])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, images=images, labels=np.array(labels))
    print(f"corpus: {len(labels)} images -> {path}")
    return labels, images


def load_corpus(path: str | Path) -> tuple[list[str], np.ndarray]:
    """A corpus written by ``build_corpus``: (labels, images ``[N, H, W, 3]``)."""
    with np.load(path) as f:
        return [str(s) for s in f["labels"]], f["images"]


def outputs(extract_mod, img: np.ndarray) -> dict:
    """Everything ``extract_prompt`` returns for one image, as JSON-ready values."""
    try:
        pr, rep = extract_mod.extract_prompt(img)
    except extract_mod.PromptExtractionError as e:
        return {"error": f"{type(e).__name__}: {e}"}
    out = {k: np.asarray(getattr(pr, k), np.float64).tolist()
           for k in ("contact_px", "up_px", "forward_px", "move_px")}
    out["valid"] = np.asarray(pr.valid).tolist()
    out.update(level=rep.level, contact_source=rep.contact_source, dot_pixels=rep.dot_pixels,
               dot_radius=int(rep.dot_radius), notes=list(rep.notes),
               ignored_specks=[list(s) for s in rep.ignored_specks],
               unknown_colors=[[list(c), n, list(p)] for c, n, p in rep.unknown_colors])
    for name, s in rep.strokes.items():
        out[f"stroke_{name}"] = dict(found=s.found, n_pixels=s.n_pixels,
                                     length_px=float(s.length_px), width_px=float(s.width_px),
                                     angle_deg=float(s.angle_deg),
                                     inlier_fraction=float(s.inlier_fraction), reason=s.reason)
    return out


def _diff(a, b, tol: float, path: str = "") -> list[tuple[str, float]]:
    """(path, deviation) of every leaf that differs: floats by more than ``tol`` (deviation
    reported for every float leaf pair, 0 if equal), anything else when not equal (inf)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [(path + "/keys", float("inf"))]
        return [d for k in a for d in _diff(a[k], b[k], tol, f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [(path + "/len", float("inf"))]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True))
                for d in _diff(x, y, tol, f"{path}/{i}")]
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, bool) or isinstance(b, bool):
            return [] if a == b else [(path, float("inf"))]
        return [(path, abs(float(a) - float(b)))]
    return [] if a == b else [(path, float("inf"))]


def check(ref: dict, labels: list[str], images: np.ndarray, extract_mod, tol: float) -> dict:
    """Compares this checkout's outputs with saved ones; prints and returns a summary."""
    bad, max_dev, worst = [], 0.0, ""
    n = 0
    for label, img in zip(labels, images, strict=True):
        if label not in ref["outputs"]:
            continue
        n += 1
        devs = _diff(ref["outputs"][label], outputs(extract_mod, img), tol)
        for path, d in devs:
            if d > max_dev:
                max_dev, worst = d, f"{label}{path}"
        wrong = [(p, d) for p, d in devs if d > tol]
        if wrong:
            bad.append((label, wrong[:4]))
            print(f"DIFF {label}: {wrong[:4]}", flush=True)
    summary = dict(images=n, differing=len(bad), max_deviation=max_dev, worst=worst, tol=tol,
                   errors_in_ref=sum("error" in v for v in ref["outputs"].values()))
    print(json.dumps(summary))
    return summary


def revision_source(rev: str) -> str:
    """The text of ``crayon_jax/prompts/extract.py`` at git revision ``rev``."""
    root = Path(__file__).resolve().parents[1]
    return subprocess.run(["git", "-C", str(root), "show", f"{rev}:crayon_jax/prompts/extract.py"],
                          check=True, capture_output=True, text=True).stdout


def load_baseline(src: str):
    """An ``extract.py`` source text loaded as a module of its own."""
    path = Path(tempfile.mkdtemp(prefix="extract_rev_")) / "extract_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("extract_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["extract_baseline"] = mod
    spec.loader.exec_module(mod)
    return mod


def _time_one(mod, img) -> float:
    """Seconds of one ``mod.extract_prompt(img)`` (an extraction error counts as an output)."""
    t0 = time.perf_counter()
    try:
        mod.extract_prompt(img)
    except mod.PromptExtractionError:
        pass
    return time.perf_counter() - t0


def timing(labels, images, mods: dict, repeats: int) -> dict:
    """Per-image seconds of each module's ``extract_prompt`` (interleaved per image, best of
    ``repeats``); prints per-image ms (mean, median, p95) per corpus part."""
    for m in mods.values():  # warm-up (imports, first calls)
        _time_one(m, images[0])
    t = {name: np.zeros(len(images)) for name in mods}
    for i, img in enumerate(images):
        for name, m in mods.items():
            t[name][i] = min(_time_one(m, img) for _ in range(repeats))
    parts = sorted({lb.split("/")[0] for lb in labels})
    rows = {}
    for part in ["all", *parts]:
        sel = np.array([part in ("all", lb.split("/")[0]) for lb in labels])
        row = {name: dict(mean_ms=1e3 * float(v[sel].mean()),
                          median_ms=1e3 * float(np.median(v[sel])),
                          p95_ms=1e3 * float(np.percentile(v[sel], 95))) for name, v in t.items()}
        if "baseline" in t:
            row["speedup_mean"] = float(t["baseline"][sel].mean() / t["new"][sel].mean())
        rows[part] = dict(n=int(sel.sum()), **row)
        print(part, json.dumps(rows[part]), flush=True)
    return dict(parts=rows, per_image_s={k: v.tolist() for k, v in t.items()})


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--corpus", required=True, help="corpus .npz (built if missing)")
    p.add_argument("--trialset-dir", help="trial set whose groups are rendered (corpus build)")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects (corpus build)")
    p.add_argument("--groups", type=int, default=10, help="groups rendered (corpus build)")
    p.add_argument("--views", type=int, default=5, help="views per group (corpus build)")
    p.add_argument("--gray", type=int, default=40, help="random gray-image prompts (build)")
    p.add_argument("--seed", type=int, default=0, help="corpus seed (build)")
    p.add_argument("--save", help="write this checkout's outputs (JSON)")
    p.add_argument("--check", help="compare this checkout's outputs with a --save file")
    p.add_argument("--tol", type=float, default=1e-6, help="float tolerance of --check (px)")
    p.add_argument("--time", action="store_true", help="time extract_prompt per image")
    p.add_argument("--baseline-rev", help="also time extract.py of this git revision")
    p.add_argument("--baseline-file", help="also time this copy of an extract.py (a machine "
                   "without the git history: write it with `git show REV:crayon_jax/prompts/"
                   "extract.py > FILE`)")
    p.add_argument("--repeats", type=int, default=1, help="timing: best of N per image")
    p.add_argument("--limit", type=int, default=0, help="use only the first N images")
    p.add_argument("--out", help="write the timing / check summary (JSON)")
    a = p.parse_args(argv)

    from crayon_jax.prompts import extract

    corpus = Path(a.corpus)
    if corpus.is_file():
        labels, images = load_corpus(corpus)
    else:
        labels, images = build_corpus(corpus, a)
    if a.limit:
        labels, images = labels[:a.limit], images[:a.limit]
    print(f"{len(labels)} images, extract from {extract.__file__}", flush=True)
    result = dict(corpus=str(corpus), images=len(labels), cpu=platform.processor() or
                  platform.machine(), cores=os.cpu_count(), numpy=np.__version__)
    if a.save:
        outs = {lb: outputs(extract, img) for lb, img in zip(labels, images, strict=True)}
        Path(a.save).write_text(json.dumps(dict(source=extract.__file__, outputs=outs)))
        print(f"saved {len(outs)} outputs -> {a.save}")
    if a.check:
        result["check"] = check(json.loads(Path(a.check).read_text()), labels, images, extract,
                                a.tol)
    if a.time:
        mods = {"new": extract}
        if a.baseline_rev or a.baseline_file:
            src = (Path(a.baseline_file).read_text() if a.baseline_file
                   else revision_source(a.baseline_rev))
            mods = {"baseline": load_baseline(src), "new": extract}
            result["baseline"] = a.baseline_file or a.baseline_rev
        result["timing"] = timing(labels, images, mods, a.repeats)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(result, indent=1))
    if a.check and result["check"]["differing"]:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
