"""Simulation and scoring configuration (PROTOCOL.md §2–3); every constant has its default here."""

from __future__ import annotations

import dataclasses

from crayon_jax.names import pick

BACKENDS = ("auto", "mjx", "native")


def resolve_backend(backend: str) -> str:
    """``auto`` -> ``mjx`` where JAX has an accelerator, else ``native``.

    Raises:
      ValueError: unknown backend name.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; use auto, mjx or native")
    if backend == "auto":
        import jax  # here, so reading a config needs no JAX

        return "mjx" if jax.default_backend() != "cpu" else "native"
    return backend


def device_name() -> str:
    """The device results are recorded under: the accelerator's kind (``NVIDIA H200``), else
    ``cpu-<cores>core``."""
    import os

    import jax

    d = jax.devices()[0]
    return d.device_kind if d.platform != "cpu" else f"cpu-{os.cpu_count()}core"


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Trial timing and solver settings.

    The trial is ``settle -> approach -> grasp -> move -> hold`` (PROTOCOL.md §2); durations are
    in steps of ``timestep`` seconds. Defaults: 230 steps = 0.92 s simulated (the move covers
    0.15 s m in 0.48 s). Solver iterations 4/4 were checked against native MuJoCo (tests).

    Attributes:
      timestep: physics step (s).
      iterations, ls_iterations: constraint solver iterations (low for MJX speed).
      settle_steps, approach_steps, grasp_steps, move_steps, hold_steps: phase lengths.
      pre_contact: hand starts at P - pre_contact * z (m, unscaled by object scale).
      pre_clearance: if set, the hand starts with its fingertips this far from P instead:
        at P - (tip_offset + pre_clearance) * z, tip_offset read from the hand model (m).
        At the default 0.15 the open fingertips are only ~2.4 cm from P (tip offset 0.126 m
        at hand scale 1.2), so a handle or a merged hull next to P puts most GT poses in
        start collision (measured: ``strict_clear`` below).
      move_distance: the move is move_distance * s along M (s = object scale).
      suction_press: in suction mode the fingertips aim this far past P (m) to make contact.
      move_mode: ``direction`` (move along M) or ``nearest_negative_axis`` (the released
        scorer's rule: along the negative gripper axis best aligned with M).
      settle_vel_tol: max |object joint velocity| at the end of settling (rad/s or m/s).
      start_penetration_tol: a hand-object distance below -tol at t=0 is a start collision (m).
      blowup_vel: any |qvel| above this (or a NaN) marks the trial unstable.
      hull_buckets: MJX only: the (primitive, hull) pairs of one geom-type pair run as at most
        this many padded kernels (``sim/mjx_patch.py``; same contacts; fewer kernels compile
        faster, more waste less padded work); 0 = MJX's own grouping, one kernel per hull.
        Default 1: under the contact-pair budget (<= 2 hulls per paired body) one padded
        kernel wastes little; on 7221 it compiled in 19.3 s instead of 26.3 s (3 buckets) on
        an H100 at no cost in step time, and 31-37% faster on the CPU (BENCHMARKS.md).
      max_link_hulls: contact-pair budget of converted objects (``sim/hull_merge.py``): the
        target link's hulls (paired with every hand proxy) are merged down to at most this
        many per body; 0 = all hulls. Default 2 (and 2 below): on 30 shared objects it cut
        the median pair count from 26 to 8 with no loss of GT success (BENCHMARKS.md).
      max_parent_hulls: the same for the parent link's hulls (paired with the palm only).
      mjx_line_contacts: MJX only, with hull_buckets >= 1: a box-hull edge contact (MJX
        gives one point where a finger pad lies along a handle's edge, native MuJoCo a patch)
        becomes up to 4 points along the line it touches (``mjx_patch.edge_as_points``: the
        box tilted +-0.02 rad across the normal). Off by default: on 23511's drawer it lifted
        MJX-native agreement of the long-horizon task from 14/16 to 15/16, but over 9
        objects it agrees on 69/75 either way and on primitive trials 507/512 either way,
        at the cost of more narrow phases (RESULTS.md, BENCHMARKS.md).
    """

    timestep: float = 0.004
    iterations: int = 4
    ls_iterations: int = 4
    settle_steps: int = 20
    approach_steps: int = 40
    grasp_steps: int = 30
    move_steps: int = 120
    hold_steps: int = 20
    pre_contact: float = 0.15
    pre_clearance: float | None = None
    move_distance: float = 0.15
    suction_press: float = 0.006
    move_mode: str = "direction"
    settle_vel_tol: float = 0.05
    start_penetration_tol: float = 1e-3
    blowup_vel: float = 1e3
    hull_buckets: int = 1
    max_link_hulls: int = 2
    max_parent_hulls: int = 2
    mjx_line_contacts: bool = False

    @property
    def total_steps(self) -> int:
        """Number of physics steps of one trial."""
        return (self.settle_steps + self.approach_steps + self.grasp_steps + self.move_steps
                + self.hold_steps)


@dataclasses.dataclass(frozen=True)
class SuccessConfig:
    """Success rule (PROTOCOL.md §3).

    Attributes:
      min_delta: |dq| threshold (rad or m).
      min_range_frac: alternative threshold as a fraction of the joint range.
      min_cos: cosine between touched-point displacement and the scored move direction.
      require_sign: the joint must move in the task's sign (pull opens, push closes).
      require_target_link: the first hand-object contact must be on the target link.
      abort_on_start_collision: a hand in collision at t=0 fails with ``start_in_collision``.
      drop_invalid: trials that could not run are dropped from the denominator (reference
        preset); strict keeps every trial.
    """

    min_delta: float = 0.03
    min_range_frac: float = 0.5
    min_cos: float = 0.5
    require_sign: bool = True
    require_target_link: bool = True
    abort_on_start_collision: bool = True
    drop_invalid: bool = False


@dataclasses.dataclass(frozen=True)
class Preset:
    """A named preset of the trial protocol: simulation settings plus success rule (named
    ``Preset``, not ``Protocol``, which is ``typing.Protocol``)."""

    name: str
    sim: SimConfig
    success: SuccessConfig

    def with_sim(self, **fields) -> Preset:
        """This preset with ``fields`` of its ``sim`` replaced (same name and success rule)."""
        return dataclasses.replace(self, sim=dataclasses.replace(self.sim, **fields))


PRESETS = {
    "strict": Preset("strict", SimConfig(), SuccessConfig()),
    "reference": Preset(
        "reference",
        SimConfig(move_mode="nearest_negative_axis"),
        SuccessConfig(min_delta=0.01, require_sign=False, require_target_link=False,
                      abort_on_start_collision=False, drop_invalid=True),
    ),
    "collection": Preset("collection", SimConfig(), SuccessConfig(min_delta=0.1)),
    # The same rules with a standoff that clears the object (fingertips 8 cm from P at t=0).
    # On 896 GT candidates of 6 shared test objects (Dishwasher, 2 Microwaves, a cabinet's two
    # doors, Laptop, KitchenPot) the collection rule kept 13% at the default start (473 start
    # collisions, most of them open fingertips against the target link's hull beside P) and
    # 25-26% with the hand 0.20-0.25 m off (106-129 start collisions), BENCHMARKS.md
    # "Pre-contact standoff". The move, grasp and scoring are unchanged.
    "strict_clear": Preset("strict_clear", SimConfig(pre_clearance=0.08), SuccessConfig()),
    "collection_clear": Preset("collection_clear", SimConfig(pre_clearance=0.08),
                                 SuccessConfig(min_delta=0.1)),
}


def get_preset(name: str) -> Preset:
    """Returns a protocol preset by name, with a did-you-mean for typos.

    Raises:
      KeyError: unknown preset name.
    """
    return pick(PRESETS, name, "protocol preset")
