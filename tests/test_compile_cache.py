"""experiments._env.enable_compile_cache: a compiled program lands in the folder, "off" is off.

Run in subprocesses: the cache is process-wide JAX config, which the test process must keep.
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_PROG = """
import sys, jax, jax.numpy as jnp
from experiments._env import enable_compile_cache
got = enable_compile_cache(sys.argv[1], min_compile_s=0.0)
print("DIR", got)
print("CFG", jax.config.jax_compilation_cache_dir)
print("MIN", jax.config.jax_persistent_cache_min_compile_time_secs)
print("VAL", float(jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)(jnp.float32(0.5))))
"""


def _proc(arg: str, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", _PROG, arg], cwd=ROOT, capture_output=True,
                          text=True, timeout=120,
                          env={"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin", **env})


def _run(arg: str, **env) -> str:
    res = _proc(arg, **env)
    assert res.returncode == 0, res.stderr
    return res.stdout


def test_cache_stores_program_and_second_process_agrees(tmp_path):
    cache = tmp_path / "xla"
    out1 = _run(str(cache))
    assert f"DIR {cache}" in out1 and f"CFG {cache}" in out1
    stored = [p for p in cache.rglob("*") if p.is_file()]
    assert stored, "no compiled program was written to the cache folder"
    out2 = _run(str(cache))  # loads from the cache; the value must not change
    assert out1.splitlines()[-1] == out2.splitlines()[-1]
    assert abs(float(out1.split("VAL")[1]) - 2.438276615) < 1e-5  # 3 sin(0.5) + 1


def test_off_leaves_cache_disabled():
    for arg in ("off", "0"):
        out = _run(arg)
        assert "DIR None" in out and "CFG None" in out


def test_cache_dir_setting_by_hand():
    from crayon_jax.fileio import cache_dir_setting

    assert [cache_dir_setting(v) for v in (None, "", " OFF ", "0", "Off")] == [None] * 5
    assert cache_dir_setting("/tmp/xla") == "/tmp/xla" and cache_dir_setting("00") == "00"


def test_min_compile_time_from_environment(tmp_path):
    assert "MIN 0.0" in _run(str(tmp_path / "a"))  # the argument when the variable is unset
    assert "MIN 0.5" in _run(str(tmp_path / "b"), CRAYON_JAX_COMPILE_CACHE_MIN_S="0.5")
    bad = _proc(str(tmp_path / "c"), CRAYON_JAX_COMPILE_CACHE_MIN_S="soon")
    assert bad.returncode != 0
    assert "CRAYON_JAX_COMPILE_CACHE_MIN_S='soon' is not a number" in bad.stderr
