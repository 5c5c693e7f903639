"""pipeline.compensate tells the user when the offline run used a camera mount measured over the record."""
from dataclasses import replace
from pathlib import Path

import numpy as np

from bladevib_ros.core.drift import DriftParams
from bladevib_ros.pipeline import PipelineStats, TrackedSession, compensate
from bladevib_ros.sim.hover import CONDITIONS, make_session

JITTER = CONDITIONS[2]


def _notes(mount_pitch_deg: float) -> list[str]:
    s = make_session(replace(JITTER, duration_s=6.0, mount_pitch_deg=mount_pitch_deg))
    session = TrackedSession(Path("."), s.points, s.camera, np.zeros((2, 2), np.uint8), s.frames, s.telemetry,
                             PipelineStats())
    compensate(session, DriftParams(mode="fused", depth_ratio=1.0), check=None)
    return session.stats.notes


def test_a_mount_measured_from_the_record_is_a_note_naming_the_parameter():
    notes = _notes(4.0)  # camera pitched 4 deg in the body, configured as 0
    assert any("mount_rpy_deg" in n and "live graph" in n for n in notes), notes


def test_no_note_when_the_configured_mount_is_kept():
    assert not any("mount_rpy_deg" in n for n in _notes(0.0))
