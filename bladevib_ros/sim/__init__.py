"""Session simulator: renders UAV blade video, telemetry and exact ground truth.

``ensure_session(scene, **overrides)`` returns a cached bag directory for a
scene name (``config/scenes/<name>.yaml``) or path; ``generate_session``
writes one to a chosen directory. See :mod:`bladevib_ros.sim.session`.
Signal-level truth for the modal benchmarks (no video) is in
:mod:`bladevib_ros.sim.modal_records`; hover truth in :mod:`bladevib_ros.sim.hover`.
"""
from bladevib_ros.sim.version import SIM_VERSION


def ensure_session(scene, **overrides):
    """See :func:`bladevib_ros.sim.session.ensure_session` (imported lazily: OpenCV, SciPy)."""
    from bladevib_ros.sim.session import ensure_session as _ensure

    return _ensure(scene, **overrides)


__all__ = ["SIM_VERSION", "ensure_session"]
