"""experiments.gt_partnet isolates a bad (object, joint): the others still run (issue 21)."""

import json

from synth_assets import BOX, write_hinge_asset

from experiments import gt_partnet


def test_bad_joint_does_not_take_down_its_object(tmp_path, capsys):
    root = tmp_path / "assets"
    write_hinge_asset(root, dict(panel=BOX + [0, 0, 0.1]), oid="9001", bare_joint="slider")
    out = tmp_path / "gt"
    gt_partnet.main(["--assets", str(root), "--ids", "9001", "--trials", "4", "--out", str(out)])
    rec = json.loads((out / "gt_partnet.json").read_text())["9001"]
    assert "error" not in rec and rec["category"] == "Door"
    rows = {(r["joint"], r["mode"]): r for r in rec["joints"]}
    assert set(rows) == {(j, m) for j in ("hinge", "slider") for m in ("suction", "grasp")}
    for mode in ("suction", "grasp"):
        good, bad = rows[("hinge", mode)], rows[("slider", mode)]
        assert "error" not in good and sum(good["reasons"].values()) == 4
        assert good["hull_repairs"] == []
        assert "object 9001" in bad["error"] and "joint 'slider'" in bad["error"]
        assert "no collision hulls" in bad["error"]
    printed = capsys.readouterr().out
    assert "failed (object, joint, mode) runs: 2" in printed


def test_cache_is_keyed_by_settings_and_force_clears_errors(tmp_path):
    """A rerun with other settings recomputes (it used to return the old numbers), and
    ``--force`` recomputes a cached error (it used to stick)."""
    root, out = tmp_path / "assets", tmp_path / "gt"
    write_hinge_asset(root, dict(panel=BOX + [0, 0, 0.1]), oid="9002")
    path = out / "gt_partnet.json"

    def run(*extra):
        gt_partnet.main(["--assets", str(root), "--ids", "9002", "--out", str(out), *extra])
        return json.loads(path.read_text())["9002"]["joints"]

    def plant_error(trials):  # a finished object whose first row failed, made by `trials`
        row = dict(joint="hinge", type="revolute", mode="suction", label=None, rate=0.0,
                   any=False, reasons={"ok": trials})
        out.mkdir(exist_ok=True)
        path.write_text(json.dumps({"9002": dict(category="Door", joints=[
            row | dict(error="RuntimeError: planted"), row | dict(mode="grasp")])}))
        (out / "gt_partnet.settings.json").write_text(json.dumps(dict(
            trials=trials, seed=0, link_hulls=None, parent_hulls=None)))

    plant_error(2)
    assert "error" in run("--trials", "2")[0]  # same settings: the cached rows are kept
    rows = run("--trials", "3")  # other settings: recomputed
    assert all("error" not in r and sum(r["reasons"].values()) == 3 for r in rows)
    plant_error(3)
    assert all("error" not in r for r in run("--trials", "3", "--force"))
    assert "| Door | 1 |" in (out / "gt_partnet.md").read_text()  # table with intervals
    assert (out / "gt_partnet.png").stat().st_size > 1000  # and its plot
