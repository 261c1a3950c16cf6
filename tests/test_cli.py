"""The ``crayon-jax`` command: help everywhere, one-line user errors, outputs checked first."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from experiments import _cli, cli

ROOT = Path(__file__).resolve().parents[1]


def _run(*argv, env=None, timeout=120):
    """``crayon-jax ARGV`` in a subprocess (as ``python -m experiments.cli``)."""
    return subprocess.run([sys.executable, "-m", "experiments.cli", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, **(env or {})))


def _in_process(capsys, *argv):
    """``crayon-jax ARGV`` in this process: (exit code, stdout, stderr)."""
    try:
        rc = cli.main(list(argv))
    except SystemExit as e:
        rc = e.code
    finally:
        _cli.PROG = None
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_top_level_help_lists_every_subcommand():
    r = _run("--help", timeout=60)
    assert r.returncode == 0, r.stderr
    for name in ("convert", "gt", "gen-data", "train", "eval", "studies", "actionability",
                 "web", "bench", "demo", "extract-eval", "auto-prompt-eval", "answer-baselines",
                 "mjx-cost", "hull-check"):  # the research scripts are subcommands too
        assert f"  {name} " in r.stdout
    assert r.stderr == ""
    script = Path(sys.executable).with_name("crayon-jax")  # the installed console script
    if script.exists():
        r2 = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
        assert r2.returncode == 0 and r2.stdout == r.stdout
    text = (ROOT / "pyproject.toml").read_text()
    assert 'crayon-jax = "experiments.cli:main"' in text


@pytest.mark.parametrize("name", list(cli.COMMANDS))
def test_every_subcommand_help(name, capsys):
    rc, out, err = _in_process(capsys, name, "--help")
    assert rc == 0, err
    assert out.startswith(f"usage: crayon-jax {name}"), out[:200]
    assert "Failed to import warp" not in out + err


def test_help_lists_named_configs_and_defaults(capsys):
    from crayon_jax.data.config import CONFIGS as DATA
    from crayon_jax.train.config import CONFIGS as TRAIN

    _, out, _ = _in_process(capsys, "train", "--help")
    assert "named train configs:" in out and all(f"  {n} " in out for n in TRAIN)
    assert "(default: debug)" in out and "--set FIELD=VALUE" in out
    _, out, _ = _in_process(capsys, "gen-data", "--help")
    assert all(f"  {n} " in out for n in DATA) and "{auto,mjx,native}" in out


def test_user_errors_are_one_line_with_a_suggestion(capsys, tmp_path):
    cases = [
        (("trian",), "unknown subcommand 'trian'; did you mean 'train'?"),
        (("train", "--config", "debgu", "--data", "x"), "did you mean 'debug'?"),
        (("train", "--data", "x", "--stpes", "3"), "did you mean '--steps'?"),
        (("train", "--data", "x", "--set", "stpes=3"), "did you mean 'steps'?"),
        (("train", "--data", "x", "--set", "steps=many"), "steps takes int"),
        (("gen-data", "--set", "views_per_job=x"), "views_per_job takes int"),
        (("train", "--data", "x", "--level", "mixd"), "did you mean 'mixed'?"),
        (("gen-data", "--backend", "mjc"), "did you mean 'mjx'?"),
        (("eval", "--level", "e"), "--level 'e': unknown prompt level"),
        (("gt-tasks", "--set", "mjx_line_contact=true"), "did you mean 'mjx_line_contacts'?"),
        (("eval", "--trialset", "debgu"), "did you mean 'debug'?"),
        (("studies", "nosie"), "did you mean 'noise'?"),
        (("train", "--data", str(tmp_path / "nodata")), "nodata: no such folder"),
        (("web", "--assets", str(tmp_path), "--ids", "7221"), "7221 not converted"),
        (("actionability", "--object", "cabinet", "--joint", "drawer"), "drawer_slide"),
        (("actionability", "--object", "99999", "--assets", str(tmp_path)),
         "no converted object '99999'"),
        (("gen-data", "--config", "cpu", "--assets", str(tmp_path)), "none of the 82 objects"),
        (("gen-data", "--config", "paper", "--assets", str(tmp_path)), "no converted object"),
        (("gen-data", "--set", "objects=cabinet,chset"), "fixture 'chset'"),
    ]
    for argv, want in cases:
        rc, out, err = _in_process(capsys, *argv)
        assert rc == 2, (argv, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and want in lines[0], (argv, err)
        assert "error:" in lines[0] and "Traceback" not in err


def test_train_names_a_dataset_that_does_not_fit_its_config(tmp_path, capsys):
    """Too few samples (debug data for the debug config: 17 < 64) and fixture data for a
    streamed PartNet config were tracebacks from inside the loop."""
    data = tmp_path / "data"
    data.mkdir()
    for name, n, config, want in (("debug", 17, "debug", "has 17 samples"),
                                  ("debug64", 74, "cpu", "made from the fixtures")):
        (data / "summary.json").write_text(f'{{"config": "{name}", "samples": {n}}}')
        rc, _, err = _in_process(capsys, "train", "--config", config, "--data", str(data),
                                 "--out", str(tmp_path / "out"))
        assert rc == 2 and want in err and len(err.strip().splitlines()) == 1, err


def test_quiet_start_and_no_traceback_in_a_fresh_process():
    """A user error from a fresh process: one stderr line, nothing on stdout (MJX's "Failed
    to import warp" lines used to come first on every command)."""
    r = _run("train", "--config", "debgu", "--data", "x", timeout=60)
    assert r.returncode == 2
    assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, (r.stdout, r.stderr)
    assert r.stderr.startswith("crayon-jax train: error:")


def test_old_command_names_are_aliases():
    text = (ROOT / "pyproject.toml").read_text()
    for old in ("crayon-eval", "crayon-convert", "crayon-gen-data", "crayon-actionability",
                "crayon-sweep"):
        assert f'{old} = "experiments.cli:' in text


def test_lists_take_commas_or_spaces():
    p = _cli.Parser(prog="t")
    _cli.add_list(p, "--ids")
    assert p.parse_args(["--ids", "1,2", "3"]).ids == ["1", "2", "3"]
    assert p.parse_args(["--ids", "1", "2"]).ids == ["1", "2"]
    assert p.parse_args([]).ids == []


def test_overrides_are_typed_and_validated():
    from crayon_jax import overrides
    from crayon_jax.data.config import DataConfig
    from crayon_jax.eval.trialset import TrialSetConfig

    got = overrides.parse_overrides(DataConfig, ["objects=cabinet,chest", "scale_range=0.8,1",
                                                 "workers=2", "tasks=[\"pull\"]"])
    assert got == dict(objects=("cabinet", "chest"), scale_range=(0.8, 1.0), workers=2,
                       tasks=("pull",))
    assert overrides.parse_overrides(TrialSetConfig, ["objects="]) == dict(objects=())
    with pytest.raises(ValueError, match="expected 2 values"):
        overrides.parse_overrides(DataConfig, ["scale_range=1"])
    with pytest.raises(KeyError, match="did you mean 'workers'"):
        overrides.parse_overrides(DataConfig, ["worker=2"])


@pytest.mark.parametrize("argv", [
    ("bench", "--trials", "4", "--batch", "4"),
    ("train", "--data", "DATA"),
    ("gen-data", "--config", "debug"),
    ("eval", "--trialset", "debug"),
    ("actionability", "--object", "cabinet"),
    ("gt", "--assets", "ASSETS"),
    ("studies", "noise", "--policy", "geometric", "--trialset", "debug"),
    ("demo", "--no-vla"),
    ("extract-eval", "--assets", "ASSETS"),
    ("auto-prompt-eval", "--assets", "ASSETS"),  # --out is a file here: its folder is checked
    ("mjx-cost", "--assets", "ASSETS"),
    ("hull-check", "--assets", "ASSETS"),
], ids=lambda a: a[0])
def test_unwritable_out_fails_before_any_compute(argv, tmp_path, capsys):
    """An --out under a file (unwritable even for root) is refused at once: it used to be
    found only when the results were written, after the compute (sweep, train, ...)."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    data = tmp_path / "data"
    data.mkdir()
    argv = [str(data) if x in ("DATA", "ASSETS") else x for x in argv]
    rc, _, err = _in_process(capsys, *argv, "--out", str(blocker / "out"))
    assert rc == 2 and "not writable" in err, err
    assert len(err.strip().splitlines()) == 1


def test_outputs_get_the_users_default_mode(tmp_path):
    """The sweep's plot and a converted object's folder get 0644 / 0755 under umask 022
    (a temp file's 0600 / a temp folder's 0700 before)."""
    from crayon_jax import fileio
    from experiments import sweep

    old = os.umask(0o022)
    try:
        rows = [dict(scene="cabinet@drawer", policy="gt", rate=1.0, ci95=(0.9, 1.0),
                     preset="strict", backend="native")]
        sweep._plot(rows, tmp_path / "success.png")
        assert (tmp_path / "success.png").stat().st_mode & 0o777 == 0o644
        assert fileio.make_temp_dir(tmp_path, ".tmp_x_").stat().st_mode & 0o777 == 0o755
    finally:
        os.umask(old)


def test_web_serves_without_mujoco_gl():
    """``crayon-jax web`` with MUJOCO_GL unset (it used to crash in the GL set-up) and no
    converted objects (the fixture cabinet): renders, then serves (port 0: any free port)."""
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    proc = subprocess.Popen([sys.executable, "-m", "experiments.cli", "web", "--ids",
                             "cabinet", "--views", "1", "--port", "0"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # blocks until the first line (or the process ends)
        assert line.startswith("serving 2 renders on http://127.0.0.1:"), (
            line, proc.stderr.read() if proc.poll() is not None else "")
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_git_hash_names_the_checkout_or_says_unknown(tmp_path):
    """Runs record their code version: a short hex hash inside the checkout (git present),
    ``unknown`` in a folder outside any git repository."""
    import re

    from experiments._cli import git_hash

    assert git_hash(tmp_path) == "unknown"
    if (ROOT / ".git").exists():  # a clone (CI); a source tarball has no version to read
        assert re.fullmatch(r"[0-9a-f]{7,40}", git_hash(ROOT))
