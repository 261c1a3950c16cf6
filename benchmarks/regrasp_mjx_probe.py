"""Where MJX and native MuJoCo part on pull_regrasp_push trials: the re-grasp push replayed
as a plain primitive from the stage-boundary state.

Selects the object joint's kept trials as ``experiments/gt_tasks.py`` does (surface pulls
that the native primitive and the task's stage 1 validate, held grasps, the first 16), runs
the task on both engines, and for the trials where success differs replays stage 2 alone:
the push primitive from the boundary state (each engine's own stage-1 motion, or native's),
with the carried key-frame 2, on both engines, printing each one's reason, joint motion and
first hand-object contact (body, step).

  python benchmarks/regrasp_mjx_probe.py --assets mjcf_assets --id 23511 --joint joint_0 \\
      > benchmarks/raw/regrasp_mjx_probe_cpu_DATE.log
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from crayon_jax.sim import rollout
from experiments._cli import git_hash


def main(argv=None) -> None:
    from crayon_jax.constants import REASONS
    from crayon_jax.sim import config, native, partnet, task_gt, tasks

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--id", required=True)
    p.add_argument("--joint", required=True)
    p.add_argument("--preset", default="strict")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--keep", type=int, default=16)
    p.add_argument("--mjx-line-contacts", action="store_true",
                   help="MJX with SimConfig.mjx_line_contacts (mjx_patch.edge_as_points)")
    a = p.parse_args(argv)
    git = git_hash()
    print(f"code {git}; object {a.id} {a.joint}; preset {a.preset}; "
          f"mjx_line_contacts {a.mjx_line_contacts}")
    proto = config.get_preset(a.preset).with_sim(mjx_line_contacts=a.mjx_line_contacts)
    sc = partnet.object_scene(partnet.load_asset(a.assets, a.id), a.joint, sim=proto.sim)
    samples = partnet.link_surface_samples(sc, seed=a.seed)
    prim = native.make_native_rollout_fn(sc, proto)
    # gt_tasks' key for the first row of a run
    cand = partnet.surface_trials(jax.random.PRNGKey(a.seed + int(a.id) % 100003), sc,
                                  samples, 64, task="pull")
    nat_fn = native.make_native_task_rollout_fn(sc, proto, "pull_regrasp_push")
    s1 = task_gt.first_stage(nat_fn, cand)
    ok = (np.asarray(prim(cand).success) & np.asarray(s1.success)
          & task_gt.held_grasp(cand.pose, task_gt.MAX_APPROACH_COS))
    idx = np.nonzero(ok)[0][: a.keep]
    first = jax.tree_util.tree_map(lambda x: x[idx], cand)
    fd = np.asarray(s1.joint_delta)[idx]
    mj_fn = tasks.make_task_rollout_fn(sc, proto, "pull_regrasp_push")
    fd_m = np.asarray(task_gt.boundary_delta(mj_fn, first))
    print("stage-1 joint change, native:", fd.round(4).tolist())
    print("stage-1 joint change, MJX:   ", fd_m.round(4).tolist())
    tt = task_gt.task_trials(sc, proto.sim, first, "pull_regrasp_push", first_delta=fd)
    bad = np.nonzero(np.asarray(nat_fn(tt).success) != np.asarray(mj_fn(tt).success))[0]
    print(f"task success differs on trials {bad.tolist()} of {len(idx)}")
    mj_prim = rollout.make_rollout_fn(sc, proto)
    signs = jax.numpy.asarray(-np.asarray(first.task_sign, np.float32))
    carry = jax.jit(jax.vmap(lambda t, d: task_gt.regrasp_pose(sc, t, d)))
    for name, delta in (("native's boundary", fd), ("MJX's boundary", fd_m)):
        qb = task_gt.boundary_qpos(sc, first.object_qpos, delta)
        tr = first.replace(object_qpos=jax.numpy.asarray(qb),
                           pose=carry(first, jax.numpy.asarray(delta)), task_sign=signs)
        on, om = prim(tr), mj_prim(tr)
        agree = int((np.asarray(on.success) == np.asarray(om.success)).sum())
        print(f"push primitive from {name}: engines agree on {agree}/{len(idx)}")
        for i in bad:
            print(f"  trial {i}: native {_one(on, i, REASONS)} | MJX {_one(om, i, REASONS)}")
    # the same pulls started further out: where does each engine's part stop?
    some = jax.tree_util.tree_map(lambda x: x[:4], cand)
    for d in (0.0, 0.05, 0.10):
        qs = task_gt.boundary_qpos(sc, some.object_qpos, np.full(4, d))
        tr = some.replace(object_qpos=jax.numpy.asarray(qs))
        on, om = prim(tr), mj_prim(tr)
        end = lambda o: (np.asarray(o.joint_init) + np.asarray(o.joint_delta)).round(4)  # noqa: E731
        start = np.asarray(on.joint_init).round(4)
        print(f"candidates 0-3 pulled from initial + {d}: start {start} end native {end(on)} "
              f"MJX {end(om)}")
    _static_contacts(sc, proto.sim)
    _grip(sc, proto.sim, jax.tree_util.tree_map(lambda x: x[2], cand), 0.05)


def _grip(sc, sim, trial, dq: float) -> None:
    """One pull (``trial``, started ``dq`` further out) stepped on both engines with the same
    controls: the target joint every 20 steps, and at step 150 the hand-object contacts of
    each finger pad (how many penetrate, and MJX's contact slots' distances)."""
    import collections

    import mujoco
    from mujoco import mjx

    from crayon_jax.sim import mjx_patch
    from crayon_jax.sim.plan import control_sequence, initial_qpos, make_plan

    trial = trial.replace(object_qpos=trial.object_qpos + dq)
    plan = make_plan(sc, sim, trial)
    ctrl = np.asarray(control_sequence(sc, sim, plan), np.float64)
    q0 = np.asarray(initial_qpos(sc, plan), np.float64)
    m = sc.native_model
    name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g))  # noqa: E731
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    with rollout.simulation_context(sim):
        step = jax.jit(lambda dd, u: mjx.step(sc.mjx_model, dd.replace(ctrl=u)))
        dx = mjx.put_data(m, d)
        for k in range(ctrl.shape[0]):
            d.ctrl[:] = ctrl[k]
            mujoco.mj_step(m, d)
            dx = step(dx, jax.numpy.asarray(ctrl[k]))
            if k % 20 == 0 or k == ctrl.shape[0] - 1:
                print(f"grip step {k}: joint native {d.qpos[sc.target_qadr]:.4f} MJX "
                      f"{float(dx.qpos[sc.target_qadr]):.4f}")
            if k == 150:
                nat = collections.Counter((name(c.geom1), name(c.geom2))
                                          for c in d.contact[: d.ncon] if c.dist < 0)
                con = mjx_patch.contacts(dx)
                dist, geom = np.asarray(con.dist), np.asarray(con.geom)
                pads = collections.defaultdict(list)
                for g, x in zip(geom, dist, strict=True):
                    if "pad" in name(g[0]) + name(g[1]):
                        pads[(name(g[0]), name(g[1]))].append(round(float(x), 4))
                print(f"grip step 150: penetrating contacts native {dict(nat)}")
                print(f"grip step 150: MJX pad contact slots (dist, m) {dict(pads)}")
                for pad in ("finger_left_pad", "finger_right_pad"):
                    both = [_pad_hull(sc, dx, pad, "link_0_linkhull0", e) for e in (True, False)]
                    print(f"grip step 150: MJX {pad} vs link_0_linkhull0 narrow phase: "
                          f"with edge axes {both[0]}, face axes only {both[1]}")


def _static_contacts(sc, sim) -> None:
    """Penetrating contacts (dist < 0) of the object alone (hand parked) at target-joint values
    0.10-0.30, on both engines: a part that collides with its own body shows here."""
    import mujoco
    from mujoco import mjx

    from crayon_jax.sim import mjx_patch
    from crayon_jax.sim.native import PARK

    m = sc.native_model
    name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g))  # noqa: E731
    with rollout.simulation_context(sim):
        fwd = jax.jit(lambda d: mjx.forward(sc.mjx_model, d))
        for q in (0.10, 0.14, 0.155, 0.16, 0.18, 0.22, 0.30):
            d = mujoco.MjData(m)
            d.qpos[:] = m.qpos0
            d.qpos[sc.target_qadr] = q
            d.qpos[sc.hand_qadr[:3]] = PARK * sc.scale
            mujoco.mj_forward(m, d)
            nat = sorted({(name(c.geom1), name(c.geom2)) for c in d.contact[: d.ncon]
                          if c.dist < 0})
            con = mjx_patch.contacts(fwd(mjx.put_data(m, d)))
            dist, geom = np.asarray(con.dist), np.asarray(con.geom)
            mj = sorted({(name(g[0]), name(g[1])) for g, x in zip(geom, dist, strict=True)
                         if x < 0})
            print(f"object alone at q = {q}: penetrating pairs native {nat} MJX {mj}")


def _pad_hull(sc, dx, pad: str, hull: str, edge_axes: bool) -> list[float]:
    """MJX's box-hull narrow phase (``collision_convex._convex_convex``, as the batched
    kernels of ``sim/mjx_patch.py`` call it) for one pad and one hull at state ``dx``: its 4
    contact slots' distances (1.0 = empty). ``edge_axes=False`` gives both shapes one
    degenerate edge, so no edge axis can win: the face-clipping manifold alone."""
    from mujoco.mjx._src import collision_convex as cc
    from mujoco.mjx._src.collision_types import ConvexInfo

    from crayon_jax.sim import mjx_patch

    m = sc.native_model
    gb, gh = m.geom(pad).id, m.geom(hull).id
    impl = sc.mjx_model._impl
    box = mjx_patch.box_info(dx.geom_xpos[gb], dx.geom_xmat[gb], sc.mjx_model.geom_size[gb])
    mesh = impl.mesh_convex[int(m.geom_dataid[gh])]
    cvx = ConvexInfo(dx.geom_xpos[gh], dx.geom_xmat[gh], sc.mjx_model.geom_size[gh],
                     **vars(mesh))
    if not edge_axes:
        one = lambda c: c.replace(edge=np.zeros((1, 2), np.int32),  # noqa: E731
                                  edge_face_normal=np.zeros((1, 2, 3), np.float32))
        box, cvx = one(box), one(cvx)
    dist, _, _ = cc._convex_convex(box, cvx)  # noqa: SLF001
    return [round(float(x), 4) for x in np.asarray(dist)]


def _one(out, i: int, reasons) -> str:
    """Trial ``i`` of an Outcome: reason, joint motion, first hand-object contact."""
    return (f"{reasons[int(out.reason[i])]} dq {float(out.joint_delta[i]):.4f} first contact "
            f"body {int(out.first_contact_body[i])} step {int(out.first_contact_step[i])}")


if __name__ == "__main__":
    main()
