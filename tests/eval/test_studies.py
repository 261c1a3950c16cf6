"""The paper's studies: rows, interval comparisons (hand-worked) and the command on fixtures."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from crayon_jax.eval import studies
from crayon_jax.eval.metrics import wilson_interval

ROOT = Path(__file__).resolve().parents[2]


def _cell(k, n):
    return dict(successes=k, n=n, rate=k / n, ci95=list(wilson_interval(k, n)))


def test_plan_rows_and_bad_inputs():
    rows = studies.plan("level", "vla:runs/m", no_prompt="runs/np")
    assert [(r.label, r.spec, r.level) for r in rows[:5]] == [
        ("Ex1 (a)", "vla:runs/m", "a"), ("Ex2 (b)", "vla:runs/m", "b"),
        ("Ex3 (c)", "vla:runs/m", "c"), ("Ours (d)", "vla:runs/m", "d"),
        ("w/o v.", "no-prompt:runs/np", "d")]
    assert rows[4].paper == (0.69, 0.68) and len(rows) == 9  # + geometric at a-d
    noise = studies.plan("noise", "vla:runs/m", noise=(0, 20))
    assert [r.spec for r in noise] == ["vla:runs/m", "noise-20:vla:runs/m", "geometric",
                                       "noise-20:geometric"]
    grip = studies.sweeps(studies.plan("gripper", "vla:runs/m"))
    assert grip == {"finger": {"vla:runs/m": {"d"}, "oracle": {"-"}},
                    "suction": {"vla:runs/m": {"d"}, "oracle": {"-"}}}
    assert studies.plan("auto", "vla:runs/m")[1].spec == "auto:runs/m"
    with pytest.raises(ValueError, match="did you mean 'noise'"):
        studies.plan("noize", "geometric")
    for bad in (("level", "oracle"), ("noise", "noise-10:geometric"), ("auto", "geometric"),
                ("level", None), ("losses", None)):
        with pytest.raises(ValueError):
            studies.plan(*bad)


def test_compare_calls_differences_only_where_intervals_part():
    """30/100 vs 60/100: Wilson [0.219, 0.396] and [0.502, 0.691] are apart (reproduced when
    the paper also rises); 40/100 [0.309, 0.498] is apart from 60/100 but overlaps 45/100
    [0.356, 0.548] (within CI)."""
    row = lambda label, k, paper: dict(label=label, paper=paper, seen=_cell(k, 100),
                                       unseen=_cell(k, 100))
    table = [row("A", 30, (0.4, 0.5)), row("B", 60, (0.5, 0.5)), row("C", 40, (0.6, 0.4)),
             row("D", 45, (0.7, 0.3))]
    table.insert(1, dict(label="ref", paper=None, seen=_cell(1, 100), unseen=_cell(1, 100)))
    got = {(c["a"], c["b"], c["split"]): c["verdict"] for c in studies.compare(table)}
    assert got == {("A", "B", "seen"): "reproduced", ("A", "B", "unseen"): "no change",
                   ("B", "C", "seen"): "reversed", ("B", "C", "unseen"): "reproduced",
                   ("C", "D", "seen"): "same sign, within CI",
                   ("C", "D", "unseen"): "opposite, within CI"}
    same = studies.compare([row("A", 30, (0.4, 0.5)), row("B", 30, (0.5, 0.6))])
    assert {c["verdict"] for c in same} == {"equal, within CI"}
    empty = dict(label="E", paper=(0.5, 0.5), seen=dict(successes=0, n=0, rate=float("nan"),
                                                          ci95=[0.0, 1.0]), unseen=_cell(3, 9))
    assert studies.compare([row("A", 30, (0.4, 0.4)), empty])[0]["verdict"] == "no trials"
    assert not studies.differs(_cell(30, 100), _cell(40, 100))
    assert studies.differs(_cell(30, 100), _cell(60, 100))


def test_noise_study_command_on_fixtures(debug_trialset, tmp_path, capsys):
    """The noise study runs end to end on the debug trial set (geometric reader) and writes
    its table, JSON and curve; a second call reuses the records. The first call is a fresh
    process as a user starts it; the second and a typo run in this process (~8 s less)."""
    root, _ = debug_trialset
    cmd = [sys.executable, "-m", "experiments.studies", "noise", "--policy", "geometric",
           "--noise", "0,40", "--trialset", "debug", "--trialset-dir", str(root),
           "--backend", "native", "--out", str(tmp_path), "--no-progress"]
    # as a user types it: no MUJOCO_GL (the command picks the offscreen backend itself)
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    data = json.loads((tmp_path / "study_noise.json").read_text())
    assert [row["spec"] for row in data["rows"]] == ["geometric", "noise-40:geometric"]
    n = data["rows"][0]["seen"]["n"] + data["rows"][0]["unseen"]["n"]
    assert n > 0 and all(row["seen"]["n"] + row["unseen"]["n"] == n for row in data["rows"])
    assert (tmp_path / "study_noise.png").stat().st_size > 0
    assert "| geometric 40 % |" in (tmp_path / "study_noise.md").read_text()
    from experiments import _cli, cli

    def in_process(argv):
        try:
            code = cli.main(["studies", *argv])
        except SystemExit as e:
            code = e.code
        finally:
            _cli.PROG = None
        return code, *capsys.readouterr()

    code, out, _ = in_process(cmd[3:])
    assert code == 0 and "0 trials run" in out
    # two shards into a fresh folder write no table; --report-only then tables their records,
    # which equal the unsharded study's
    sharded = [*cmd[3:-3], "--out", str(tmp_path / "sharded"), "--no-progress"]
    for i in (0, 1):
        code, out, _ = in_process([*sharded, "--shard", f"{i}/2"])
        assert code == 0 and f"shard {i}/2 swept" in out
        assert not (tmp_path / "sharded" / "study_noise.json").exists()
    code, _, err = in_process([*sharded, "--report-only", "--shard", "0/2"])
    assert code == 2 and "drop --shard" in err
    # a call cut by a timeout writes no summary.json: the table still names device and
    # backend, from the shards' start lines in timings.jsonl
    (tmp_path / "sharded" / "summary.json").unlink()
    assert in_process([*sharded, "--report-only"])[0] == 0
    head = (tmp_path / "sharded" / "study_noise.md").read_text().splitlines()[0]
    assert f"device cpu-{os.cpu_count()}core, backend native," in head, head
    got = json.loads((tmp_path / "sharded" / "study_noise.json").read_text())
    assert [(r["seen"], r["unseen"]) for r in got["rows"]] == [
        (r["seen"], r["unseen"]) for r in data["rows"]]
    code, _, err = in_process(["levle", "--policy", "geometric"])
    assert code == 2 and "did you mean 'level'" in err
