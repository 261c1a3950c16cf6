"""The parts every crayon-jax command shares: its parser, flag forms, one-line user errors and
the code version it records (``git_hash``).

A *user error* (a bad flag or value, an unknown name, a missing input, an unwritable output)
prints one ``<prog>: error: ...`` line naming the input and what to do, and exits with code 2,
without a traceback (``fail``). Anything else is an internal error and keeps its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import subprocess
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import NoReturn

from crayon_jax.names import did_you_mean  # noqa: F401 - also for the commands
from experiments._env import setup_gl

# Set by ``experiments.cli`` to ``crayon-jax <sub>`` while it runs a subcommand, so help and
# errors name the command the user typed.
PROG: str | None = None
_current_prog: str | None = None


def prog_name() -> str:
    """The name of the command running now (for messages)."""
    return _current_prog or PROG or Path(sys.argv[0]).name


def fail(msg: str) -> NoReturn:
    """Prints ``<prog>: error: msg`` on stderr and exits with code 2 (a user error)."""
    print(f"{prog_name()}: error: {msg}", file=sys.stderr)
    raise SystemExit(2)


@contextlib.contextmanager
def user_errors(what: str, *kinds: type[BaseException]) -> Iterator[None]:
    """Turns the library's ``kinds`` exceptions (default ``KeyError``, ``ValueError``) raised
    for user input into ``fail(f"{what}: {message}")``."""
    kinds = kinds or (KeyError, ValueError)
    try:
        yield
    except kinds as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        fail(f"{what}: {msg}" if what else str(msg))


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown in ``--help`` (where there is one to show); descriptions and epilogs keep
    their line breaks."""

    def _get_help_string(self, action):
        if action.default in (None, False, [], "", argparse.SUPPRESS):
            return action.help
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with the crayon-jax conventions.

    Defaults appear in ``--help``; a mistyped flag gets a did-you-mean; every parse error is
    one line and exit code 2. Making one picks an offscreen GL backend (``setup_gl``) and
    imports MJX quietly (``quiet_imports``), so make it before importing ``crayon_jax``.
    """

    def __init__(self, prog: str | None = None, **kwargs):
        global _current_prog
        setup_gl()  # before anything imports mujoco
        quiet_imports()
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(prog=PROG or prog or _module_prog(), **kwargs)
        _current_prog = self.prog

    def error(self, message: str) -> NoReturn:
        """One line: ``<prog>: error: <message> (see <prog> --help)``, exit code 2."""
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)

    def parse_args(self, args=None, namespace=None):
        """Parses like argparse; an unknown flag is named with the closest known one."""
        ns, extra = self.parse_known_args(args, namespace)
        if extra:
            bad = extra[0]
            flags = [s for a in self._actions for s in a.option_strings]
            hint = did_you_mean(bad.split("=")[0], flags) if bad.startswith("-") else ""
            self.error(f"unrecognized argument {bad!r}{hint}")
        return ns


def _module_prog() -> str | None:
    """``crayon-jax <sub>`` when this process is ``python -m experiments.<module>`` of a
    subcommand (argparse would say ``<module>.py``), else None."""
    from experiments.cli import COMMANDS

    stem = Path(sys.argv[0]).stem
    return next((f"crayon-jax {name}" for name, (mod, _) in COMMANDS.items() if mod == stem),
                None)


def quiet_imports() -> None:
    """Imports ``mujoco.mjx`` with its "Failed to import warp" lines swallowed (MJX prints them
    on every import where the optional Warp backend is not installed; we never use it)."""
    if "mujoco.mjx" in sys.modules:
        return
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            import mujoco.mjx  # noqa: F401
        except ImportError:
            pass
    for line in buf.getvalue().splitlines():
        if not line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
            print(line)


def check_mjx_quietly(xml_path, record) -> dict:
    """``crayon_jax.sim.partnet.check_mjx`` with MJX imported quietly first: the converter runs
    it in spawned workers, each of which imports MJX afresh (a module-level function, so it
    pickles)."""
    quiet_imports()
    from crayon_jax.sim.partnet import check_mjx

    return check_mjx(xml_path, record)


# -- shared flag forms ----------------------------------------------------------------------


def split_list(values: str | Iterable[str] | None) -> list[str]:
    """Items of a comma and/or space separated list (``"a,b c"`` or ``["a,b", "c"]``)."""
    if values is None:
        return []
    if isinstance(values, str):
        values = [values]
    return [x for v in values for x in v.replace(",", " ").split() if x]


def add_list(p: argparse.ArgumentParser, flag: str, default: Iterable[str] = (),
             help: str = "", names: Iterable[str] | None = None, what: str = "") -> None:
    """A list-valued flag (ids, policies, levels, ...), stored as one list: a comma list
    (``--ids 1,2``), or the old space-separated form (``--ids 1 2``).

    Args:
      names: the allowed items (checked with a did-you-mean; listed in ``--help``).
      what: what an item is, for messages (``"prompt level"``).
    """
    names = tuple(names) if names is not None else None
    what = what or flag.lstrip("-")

    class Action(argparse.Action):
        def __call__(self, parser, namespace, values, option_string=None):
            items = split_list(values)
            for x in items if names is not None else ():
                if x not in names:
                    parser.error(f"{option_string} {x!r}: unknown {what}"
                                 f"{did_you_mean(x, names)} (known: {', '.join(names)})")
            setattr(namespace, self.dest, items)

    extra = f" (comma list of {', '.join(names)})" if names else " (comma list)"
    p.add_argument(flag, nargs="+", action=Action, default=list(default), metavar="A,B",
                   help=(help + extra).strip())


def choice(names: Iterable[str], what: str):
    """An argparse ``type`` accepting only ``names``; anything else gets a did-you-mean."""
    names = tuple(names)

    def parse(text: str) -> str:
        if text not in names:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {text!r}{did_you_mean(text, names)} (known: {', '.join(names)})")
        return text

    parse.__name__ = what
    return parse


def add_choice(p: argparse.ArgumentParser, flag: str, names: Iterable[str], default=None,
               help: str = "", what: str = "", **kwargs) -> None:
    """An enum flag: ``{a,b,c}`` in ``--help`` and a did-you-mean for a typo."""
    names = tuple(names)
    p.add_argument(flag, type=choice(names, what or flag.lstrip("-")), default=default,
                   metavar="{" + ",".join(names) + "}", help=help, **kwargs)


def add_second(p: argparse.ArgumentParser, candidates: int) -> None:
    """``--second {search,carried}`` and ``--second-candidates N``: how the long-horizon
    task's key-frame 2 GT is made (``sim/task_gt.py``; gt-tasks and eval-tasks)."""
    from crayon_jax.constants import SECOND_MODES

    add_choice(p, "--second", SECOND_MODES, SECOND_MODES[0],
               help="pull_regrasp_push's key-frame 2 GT: carried = stage 1's GT grasp carried "
                    "by the part to the stage boundary; search = that grasp if it pushes the "
                    "part back as a primitive from the boundary state, else the first of "
                    "--second-candidates surface samples there that does",
               what="key-frame 2 GT mode")
    p.add_argument("--second-candidates", type=int, default=candidates,
                   help="surface samples tried per trial by --second search")


def add_config(p: argparse.ArgumentParser, configs: dict, default: str, what: str,
               flag: str = "--config") -> None:
    """``--config NAME`` over a dict of named configs, each listed with its doc in ``--help``."""
    add_choice(p, flag, sorted(configs), default, help=f"named {what} (listed below)",
               what=what)
    lines = [f"named {what}s:"]
    for name in sorted(configs):
        lines.append(f"  {name:18s} {_summary(getattr(configs[name], 'doc', ''))}")
    p.epilog = "\n".join(filter(None, [p.epilog, "\n".join(lines)]))


def _summary(doc: str, width: int = 78) -> str:
    """A config doc's gist: its text after the command (``python -m ... : gist``), cut short."""
    text = " ".join(doc.split())
    if text.startswith(("python ", "nice ", "crayon")) and ": " in text:
        text = text.split(": ", 1)[1]
    return text if len(text) <= width else text[:width - 3].rstrip() + "..."


def add_set(p: argparse.ArgumentParser, what: str, example: str) -> None:
    """``--set FIELD=VALUE [FIELD=VALUE ...]`` (repeatable): typed overrides of ``what``'s
    fields, read by ``overrides``; ``example`` shows two."""
    p.add_argument("--set", action="extend", nargs="+", default=[], metavar="FIELD=VALUE",
                   help=f"override any {what} field (typed: ints, floats, true/false, comma "
                   f"lists), e.g. --set {example}")


def overrides(cls, items: Iterable[str], what: str, **flags) -> dict:
    """``--set`` items read as ``cls``'s field types, after the non-None ``flags`` (old
    per-field flags such as ``--steps``); a bad field or value is a user error."""
    from crayon_jax import overrides as ov

    out = {k: v for k, v in flags.items() if v is not None}
    with user_errors("--set"):
        out.update(ov.parse_overrides(cls, list(items), what))
    return out


def check_writable(out: str | Path, flag: str = "--out") -> Path:
    """Fails (exit 2) unless ``out`` can be made and written, before any compute.

    Probes ``out`` if it exists, else its nearest existing ancestor (nothing is created), by
    writing and removing a file: this works where permission bits do not tell (root, a
    read-only mount).
    """
    out = Path(out)
    try:
        where = next(p for p in (out, *out.absolute().parents) if p.exists())
        if not where.is_dir():
            raise NotADirectoryError(20, "a file is in the way" if where != out
                                     else "it is a file")
        probe = where / f".write_probe_{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        fail(f"{flag} {out} is not writable ({e.strerror}); pick another folder")
    return out


def check_dir(path: str | Path, flag: str, hint: str) -> Path:
    """Fails (exit 2) unless ``path`` is a folder; ``hint`` says how to make one."""
    path = Path(path)
    if not path.is_dir():
        fail(f"{flag} {path}: no such folder; {hint}")
    return path


def check_assets(assets: str | Path, ids: Iterable[str], flag: str = "--ids") -> list[str]:
    """Fails (exit 2) unless every id is a converted object (status ok) under ``assets``;
    returns the ids. The message names the missing ids and the command that converts them."""
    from crayon_jax.sim import partnet

    ids = list(ids)
    have = partnet.list_assets(assets) if Path(assets).is_dir() else []
    missing = [i for i in ids if i not in have]
    if missing:
        where = (f"{assets} holds {len(have)} converted objects" if have
                 else f"{assets} holds no converted object")
        fail(f"{flag}: {', '.join(missing)} not converted ({where}"
             f"{did_you_mean(missing[0], have) if have else ''}); convert them with "
             f"crayon-jax convert ../shared/partnet_mobility --out {assets} "
             f"--ids {','.join(missing)}")
    return ids


def git_hash(cwd: str | os.PathLike | None = None) -> str:
    """The short commit hash of the checkout at ``cwd`` (default: the working directory), or
    ``"unknown"`` outside git; read it when a run starts (HEAD may move during the run)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=cwd,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
