"""Identified modes of simulated blades without rendering: the simulator's modal response at the
points, tracking-like noise, the core identification (what ``bladevib analyze`` runs on the
displacement), for the fleet alarm tests and bench."""
from __future__ import annotations

import numpy as np

from bladevib_ros.core.modal import identify_record
from bladevib_ros.fleet.alarms import ModeEstimate
from bladevib_ros.pipeline import PipelineParams
from bladevib_ros.sim.damage import Damage, damaged_scene, stiffness_loss_for_drop
from bladevib_ros.sim.dynamics import ModalResponse
from bladevib_ros.sim.scene import load_scene

NOISE_MM = 0.5  # displacement noise of a tracked point at 10 m (~0.05 px at 9 mm/px)


def one_percent_damage() -> Damage:
    """Stiffness loss over 5 % of the span at 20 % from the root that lowers the first mode by 1 %."""
    return Damage(0.2, stiffness_loss_for_drop(1.0, 0.2, 0.05))


def identified_modes(seed: int, duration_s: float, damage: Damage | None = None, scene: str = "ideal") -> list[ModeEstimate]:
    s = load_scene(scene, seed=seed, duration_s=duration_s)
    if damage is not None:
        s = damaged_scene(s, damage)
    rng = np.random.default_rng([seed, 99])
    response = ModalResponse(s["modes"], s["excitation"], duration_s, rng)
    t_s = np.arange(int(duration_s * s["fps"])) / s["fps"]
    xi = np.asarray(s["points"]["blade_spans_m"]) / s["blade"]["length_m"]
    y_mm = response.deflection_mm(t_s, xi) + rng.normal(0, NOISE_MM, (len(t_s), len(xi)))
    params = PipelineParams.from_file().modal.params
    ident = identify_record(t_s, y_mm, [f"P{i + 1}" for i in range(len(xi))], params)
    return [ModeEstimate.from_modal(m) for m in ident.result.to_dict()["modes"]]
