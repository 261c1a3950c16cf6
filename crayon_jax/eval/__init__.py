"""Closed-loop evaluation: trial sets, the harness, policies, reports, studies, sweeps."""

from crayon_jax.names import lazy_exports

_EXPORTS = {
    "trialset": "", "harness": "", "policies": "", "report": "", "studies": "", "sweep": "",
    "metrics": "", "extraction": "",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
