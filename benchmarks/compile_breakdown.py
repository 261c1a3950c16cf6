"""Where an object scene's MJX compile time goes: one vmapped ``mjx.step`` under variants.

Usage:
  python benchmarks/compile_breakdown.py --assets mjcf_assets --ids 7221 --batch 64
  XLA_FLAGS=--xla_gpu_autotune_level=0 python benchmarks/compile_breakdown.py ...  # GPU flags

For each object's first movable joint (finger grasp, default pair budget) it lowers and
compiles ``jit(vmap(mjx.step))`` cold, once per variant: ``buckets=K`` (``SimConfig.hull_buckets``
K, everything on), then with contacts disabled (``mjDSBL_CONTACT``: no collision, no contact
rows) and with constraints disabled (``mjDSBL_CONSTRAINT``: collision runs, no solver), both at
the preset's bucket count. The differences estimate what collision and the constraint solver
add to the compile. Diagnostic only: the disabled variants are not the protocol's physics.
Prints one JSON line per (object, variant): lower (trace) and compile seconds, wall and CPU.
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import jax
import mujoco
from mujoco import mjx

from crayon_jax.sim import config, mjx_patch, partnet

_DISABLE = {"no_contact": mujoco.mjtDisableBit.mjDSBL_CONTACT,
            "no_constraint": mujoco.mjtDisableBit.mjDSBL_CONSTRAINT}


def compile_step(mj_model: mujoco.MjModel, buckets: int, batch: int) -> dict:
    """Cold lower + compile of ``jit(vmap(mjx.step))`` for ``batch`` states of one model."""
    m = mjx.put_model(mj_model)

    def step(d):
        with mjx_patch.shared_hull_kernels(buckets > 0, max(buckets, 1)):
            return mjx.step(m, d)

    data = jax.vmap(lambda _: mjx.make_data(m))(jax.numpy.arange(batch))
    t0, c0 = time.perf_counter(), time.process_time()
    lowered = jax.jit(jax.vmap(step)).lower(data)
    t1, c1 = time.perf_counter(), time.process_time()
    lowered.compile()
    t2, c2 = time.perf_counter(), time.process_time()
    return dict(lower_s=round(t1 - t0, 2), compile_s=round(t2 - t1, 2),
                lower_cpu_s=round(c1 - c0, 2), compile_cpu_s=round(c2 - c1, 2))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--ids", default="7221")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--buckets", default="3,1", help="hull_buckets values for the full step")
    a = p.parse_args(argv)
    proto = config.get_preset("strict")
    dev = jax.devices()[0]
    device = dev.device_kind if dev.platform != "cpu" else "cpu"
    for oid in a.ids.split(","):
        asset = partnet.load_asset(a.assets, oid)
        sc = partnet.object_scene(asset, asset.joints[0]["name"], sim=proto.sim)
        variants = [(f"buckets={k}", int(k), 0) for k in a.buckets.split(",")]
        variants += [(name, proto.sim.hull_buckets, bit) for name, bit in _DISABLE.items()]
        for name, buckets, bit in variants:
            mj = copy.copy(sc.mj_model)
            mj.opt.disableflags |= bit
            rec = dict(object=oid, variant=name, n_pairs=sc.n_pairs, batch=a.batch,
                       device=device, jax=jax.__version__,
                       **compile_step(mj, buckets, a.batch))
            print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main()
