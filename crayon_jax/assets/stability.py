"""Plain-MuJoCo stability check of a converted object (host-only, no MJX).

1. Settle: all joints start at their value nearest 0 inside the range, gravity on, at least
   `settle_s` and at most `settle_max_s` seconds; pass if every state stays finite, no MuJoCo
   warning fires, every joint stays within its range (plus a tolerance) and all joint speeds
   stay below `settle_qvel` for `quiet_s` before the end. Parts heavy enough to beat the joint
   friction fall to a limit first (e.g. a toaster lever); `drift` records how far each moved.
2. Drive: for each movable joint, from its lower limit, a generalised force
   qfrc_applied = bias (gravity/Coriolis compensation) + (frictionloss * `friction_margin` +
   damping * range / `drive_time_s`) pushes it to the upper limit, then the opposite force pulls
   it back. Pass if it gets within `reach_frac` of each end before `max_drive_s`, stays finite,
   never exceeds `max_qvel`, and stays within range (plus tolerance). Records the time each way
   and the peak force.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class StabilityConfig:
    """Stability-check settings (times in simulated seconds).

    Attributes:
      timestep: integrator step (s); matches the sim core's 0.004.
      settle_s: minimum settle duration.
      settle_max_s: maximum settle duration.
      quiet_s: the speeds must stay below `settle_qvel` this long to count as settled.
      settle_qvel: max |qvel| of a settled object (rad/s or m/s).
      drive_time_s: nominal traverse time used to size the driving force.
      friction_margin: driving force exceeds frictionloss by this factor.
      max_drive_s: give up traversing after this long.
      reach_frac: a traverse ends within this fraction of the range from the target limit.
      max_qvel: any |qvel| above this is a blow-up.
      range_tol: allowed limit overshoot, as a fraction of the range (plus 0.01 absolute).
    """

    timestep: float = 0.004
    settle_s: float = 1.0
    settle_max_s: float = 10.0
    quiet_s: float = 0.2
    settle_qvel: float = 0.05
    drive_time_s: float = 1.0
    friction_margin: float = 1.5
    max_drive_s: float = 8.0
    reach_frac: float = 0.02
    max_qvel: float = 50.0
    range_tol: float = 0.05


def _movable(model: mujoco.MjModel) -> list[int]:
    types = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    return [j for j in range(model.njnt) if int(model.jnt_type[j]) in types]


def _start_qpos(model: mujoco.MjModel) -> np.ndarray:
    q = model.qpos0.copy()
    for j in _movable(model):
        a = model.jnt_qposadr[j]
        if model.jnt_limited[j]:
            q[a] = np.clip(q[a], *model.jnt_range[j])
    return q


def _in_range(model, data, cfg: StabilityConfig) -> bool:
    for j in _movable(model):
        if not model.jnt_limited[j]:
            continue
        lo, hi = model.jnt_range[j]
        tol = cfg.range_tol * (hi - lo) + 0.01
        q = data.qpos[model.jnt_qposadr[j]]
        if q < lo - tol or q > hi + tol:
            return False
    return True


def _bad(model, data, cfg) -> str | None:
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
        return "non-finite state"
    if data.warning.number.sum() > 0:
        w = [mujoco.mjtWarning(i).name for i in np.flatnonzero(data.warning.number)]
        return f"MuJoCo warnings {w}"
    if np.abs(data.qvel).max(initial=0.0) > cfg.max_qvel:
        return f"|qvel| {np.abs(data.qvel).max():.3g} > {cfg.max_qvel}"
    if not _in_range(model, data, cfg):
        return "joint left its range"
    return None


def check_stability(model: mujoco.MjModel, cfg: StabilityConfig = StabilityConfig()) -> dict:
    """Run the settle and drive checks on `model` (modified: its timestep is set to cfg's).

    Returns:
      {"ok": bool, "settle": {"ok", "reason", "settled_s", "max_qvel_end",
                              "drift": {joint: q_end - q_start}},
       "joints": {name: {"ok", "reason", "open_s", "close_s", "peak_force", "max_qvel"}},
       "timestep": float}. Times are simulated seconds, None if the end was not reached.
    """
    model.opt.timestep = cfg.timestep
    data = mujoco.MjData(model)
    out: dict = {"timestep": cfg.timestep, "joints": {}}

    q0 = _start_qpos(model)
    data.qpos[:] = q0
    mujoco.mj_forward(model, data)
    reason, quiet, settled_at = None, 0.0, None
    for _ in range(int(round(cfg.settle_max_s / cfg.timestep))):
        mujoco.mj_step(model, data)
        reason = _bad(model, data, cfg)
        if reason:
            break
        moving = np.abs(data.qvel).max(initial=0.0) > cfg.settle_qvel
        quiet = 0.0 if moving else quiet + cfg.timestep
        if quiet >= cfg.quiet_s - 1e-9 and data.time >= cfg.settle_s - 1e-9:
            settled_at = round(float(data.time), 4)
            break
    finite = bool(np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all())
    end_qvel = float(np.abs(data.qvel).max(initial=0.0)) if finite else math.inf
    if reason is None and settled_at is None:
        reason = f"still moving after {cfg.settle_max_s} s (|qvel| {end_qvel:.3g})"
    drift = {}
    for j in _movable(model):
        a = model.jnt_qposadr[j]
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        drift[name] = round(float(data.qpos[a] - q0[a]), 6) if finite else None
    out["settle"] = {
        "ok": reason is None,
        "reason": reason,
        "settled_s": settled_at,
        "max_qvel_end": end_qvel,
        "drift": drift,
    }

    for j in _movable(model):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        out["joints"][name] = _drive(model, j, q0, cfg)
    out["ok"] = out["settle"]["ok"] and all(r["ok"] for r in out["joints"].values())
    return out


def _drive(model: mujoco.MjModel, j: int, q0: np.ndarray, cfg: StabilityConfig) -> dict:
    data = mujoco.MjData(model)
    adr, dof = model.jnt_qposadr[j], model.jnt_dofadr[j]
    lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-math.pi, math.pi)
    span = hi - lo
    data.qpos[:] = q0
    data.qpos[adr] = lo
    mujoco.mj_forward(model, data)
    push = (
        model.dof_frictionloss[dof] * cfg.friction_margin
        + model.dof_damping[dof] * span / cfg.drive_time_s
    )
    res = {
        "ok": False,
        "reason": None,
        "open_s": None,
        "close_s": None,
        "peak_force": 0.0,
        "max_qvel": 0.0,
    }
    n_max = int(round(cfg.max_drive_s / cfg.timestep))
    for key, sign, target in (("open_s", 1.0, hi), ("close_s", -1.0, lo)):
        t0 = data.time
        for _ in range(n_max):
            data.qfrc_applied[:] = 0.0
            data.qfrc_applied[dof] = data.qfrc_bias[dof] + sign * push
            res["peak_force"] = max(res["peak_force"], abs(float(data.qfrc_applied[dof])))
            mujoco.mj_step(model, data)
            bad = _bad(model, data, cfg)
            if bad:
                res["reason"] = f"{key[:-2]}: {bad}"
                return res
            res["max_qvel"] = max(res["max_qvel"], float(np.abs(data.qvel).max(initial=0.0)))
            if sign * (data.qpos[adr] - target) >= -cfg.reach_frac * span:
                res[key] = round(float(data.time - t0), 4)
                break
        else:
            res["reason"] = (
                f"{key[:-2]}: did not reach {target:.3g} in {cfg.max_drive_s} s "
                f"(at {data.qpos[adr]:.3g})"
            )
            return res
    res["ok"] = True
    return res


def unstable_reason(rec: dict) -> str:
    """Why a manifest record's stability checks failed, one ``; ``-joined line ("" if none).

    Args:
      rec: a manifest record whose ``stability`` holds ``check_stability``'s result and,
        where run, the MJX scene check (``stability.mjx``).
    """
    st = rec.get("stability") or {}
    bad = [f"settle: {st['settle']['reason']}"] if not st.get("settle", {}).get("ok", True) else []
    bad += [f"{j}: {r['reason']}" for j, r in st.get("joints", {}).items() if not r["ok"]]
    bad += [f"mjx {j}: {r['reason']}" for j, r in (st.get("mjx") or {}).get("joints", {}).items()
            if not r["ok"]]
    return "; ".join(bad)
