"""The README's commands work as written: every ``crayon-jax`` line parses (names, flags and
values all known), the no-data block runs (slow) and its gen-data -> train chain runs at
debug size in the default suite."""

import dataclasses
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from experiments import _cli, cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def bash_blocks(text: str) -> list[list[str]]:
    """The commands of each ```bash block: continuation lines joined, ``&&`` chains split,
    comments dropped."""
    blocks, cur = [], None
    for line in text.splitlines():
        if line.strip() == "```bash":
            cur = []
        elif line.strip() == "```" and cur is not None:
            blocks.append(cur)
            cur = None
        elif cur is not None:
            cur.append(line)
    out = []
    for lines in blocks:
        joined = "\n".join(lines).replace("\\\n", " ")
        cmds = []
        for line in joined.splitlines():
            words = shlex.split(line, comments=True)
            cmd = []
            for w in words + ["&&"]:
                if w == "&&":
                    if cmd:
                        cmds.append(cmd)
                    cmd = []
                else:
                    cmd.append(w)
        out.append(cmds)
    return out


def crayon_commands() -> list[list[str]]:
    """Every README command that runs ``crayon-jax``, as argv after the command name."""
    return [c[1:] for block in bash_blocks(README.read_text()) for c in block
            if Path(c[0]).name == "crayon-jax"]


class _Parsed(Exception):
    pass


def test_every_crayon_jax_line_parses(monkeypatch, capsys):
    """Names, flags and values of each README line are known to today's parser (a renamed
    flag or config would break the README silently otherwise)."""
    cmds = crayon_commands()
    assert len(cmds) >= 25 and ["demo"] in cmds
    parse = _cli.Parser.parse_args

    def parse_only(self, args=None, namespace=None):
        parse(self, args, namespace)
        raise _Parsed

    monkeypatch.setattr(_cli.Parser, "parse_args", parse_only)
    for argv in cmds:
        if argv == ["--help"]:
            continue
        try:
            cli.main(argv)
        except _Parsed:
            pass
        except SystemExit as e:
            pytest.fail(f"crayon-jax {' '.join(argv)}: exit {e.code}: {capsys.readouterr().err}")
        finally:
            _cli.PROG = None


def test_no_old_command_forms_in_the_commands_section():
    cmds = [c for block in bash_blocks(README.read_text()) for c in block]
    old = [c for c in cmds if Path(c[0]).name.startswith("crayon-")
           and Path(c[0]).name != "crayon-jax"
           or c[:3] in (["python", "-m", "experiments.train"],
                        [".venv/bin/python", "-m", "experiments.train"])]
    assert not old, old


def test_debug64_is_debug_with_more_views():
    """debug64 (tests' debug_dataset_64, conftest.DEBUG_64) differs from debug only in views
    and samples kept per view, so the chain below tests what gen-data --config debug64 makes."""
    from crayon_jax.data.config import get_config

    d, d64 = get_config("debug"), get_config("debug64")
    diff = {f.name for f in dataclasses.fields(d) if getattr(d, f.name) != getattr(d64, f.name)}
    assert diff == {"name", "doc", "views_per_job", "keep_per_view"}


def test_gen_data_then_train_chain_at_debug_size(debug_dataset_64, tmp_path, monkeypatch,
                                                 capsys):
    """The README's ``gen-data --config debug64`` -> ``train --config debug`` chain (it used
    to stop: 17 samples made, 64 needed) reads its samples; the training itself is
    tests/model/test_overfit.py's (here stubbed, so the chain costs no compile). Its curves
    are plotted as the stream configs' are (``loop.run`` used to leave no curves.png)."""
    from crayon_jax.train import loop

    def run(cfg, data, ckpt_dir, log):
        raw, _ = loop.load_samples(data, cfg)  # raised on the old chain
        history = [{"step": n, "time_s": 0.1 * n, "total": 2.0 / n, "text": 1.0 / n,
                    "proj": 0.5 / n, "ortho": 0.5 / n, "exact": min(n / 30, 1.0)}
                   for n in (10, 20, 30)]  # the records loop.run logs
        return dict(config=cfg.name, batches=len(raw), history=history), None

    monkeypatch.setattr(loop, "run", run)
    root, _ = debug_dataset_64
    out = tmp_path / "train"
    rc = cli.main(["train", "--config", "debug", "--data", str(root), "--out", str(out)])
    _cli.PROG = None
    assert rc == 0 and '"batches": 4' in (out / "summary.json").read_text()  # 64 / 16
    assert (out / "curves.png").stat().st_size > 1000
    capsys.readouterr()


@pytest.mark.slow
def test_no_data_block_runs_as_written(tmp_path):
    """The README's first Commands block, line by line, in a fresh working folder."""
    block = next(b for b in bash_blocks(README.read_text()) if ["crayon-jax", "--help"] in b)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}"
               f"{os.environ.get('PATH', '')}", PYTHONPATH=str(ROOT))
    for cmd in block:
        if cmd[1:2] == ["web"]:  # serves until stopped: tests/test_cli.py starts and stops it
            continue
        r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=900)
        assert r.returncode == 0, f"{' '.join(cmd)}:\n{r.stderr[-3000:]}"
    runs = tmp_path / "runs"  # the pictures a user looks at
    assert list((runs / "eval").glob("rollout_*.gif")) and (runs / "eval" / "grid.png").is_file()
    assert list((runs / "actionability").glob("*.png"))
