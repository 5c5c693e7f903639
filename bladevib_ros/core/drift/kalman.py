"""Per-parameter constant-velocity Kalman filter with its process noise learned on line."""
from __future__ import annotations


class CVKalman:
    """One similarity parameter: state (value, rate), white-acceleration model.

    The acceleration spectral density q is estimated from the second differences
    of the fixed-point measurements: E[d2^2] ~ (2/3) q dt^3 + 6 r. With ``learn_noise``
    the measurement variance r given with each update (from ``fixed_noise_px``, an
    upper bound on a tracker's noise) is lowered to what the third differences show,
    E[d3^2] ~ 20 r + the motion's own third difference (a smooth drift's is small at
    video rates): an r too large learns a q too small, and the filter then smooths
    away the drift's in-band part (a hard-mounted camera's range jitter), which the
    lever arm to the blade carries into the displacement.
    """

    def __init__(self, r_floor: float, learn_noise: bool = False):
        self.x = None  # [value, rate]
        self.P = (0.0, 0.0, 0.0, 0.0)  # covariance P00, P01, P10, P11 (floats: 2x2 numpy costs more than its maths)
        self.q = None
        self._ms_d2 = None
        self._ms_d3 = None
        self._hist: list[float] = []  # the last four measurements
        self.r_floor = r_floor
        self.learn_noise = learn_noise
        self.rejected = 0
        self.updates = 0  # the gate opens once q has been learned over ~1 s of frames
        self.modelled = False  # the last update was the model's (a Kalman update or a rejection)

    def predict(self, dt: float, hold_trend: bool) -> None:
        """x = F x, P = F P F^T + Q with F = [[1, dt], [0, 1]], Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]."""
        if self.x is None:
            return
        if hold_trend:
            self.x[1] = 0.0  # a trend is not extrapolated through a gap: telemetry carries it
        q = self.q if self.q is not None else 0.0
        p00, p01, p10, p11 = self.P
        f00, f01 = p00 + dt * p10, p01 + dt * p11  # first row of F P
        self.x = [self.x[0] + dt * self.x[1], self.x[1]]
        self.P = (f00 + f01 * dt + q * (dt ** 3 / 3), f01 + q * (dt ** 2 / 2),
                  p10 + p11 * dt + q * (dt ** 2 / 2), p11 + q * dt)

    def reset_history(self) -> None:
        self._hist.clear()

    def noise(self, r: float) -> float:
        """The measurement variance in use: ``r`` (at least the floor), with ``learn_noise`` at most E[d3^2] / 20."""
        r = max(float(r), self.r_floor)
        if not self.learn_noise or self._ms_d3 is None:
            return r
        return min(r, max(self._ms_d3 / 20.0, self.r_floor))

    def _learn_q(self, z: float, r: float, dt: float) -> None:
        h = self._hist
        h.append(z)
        if len(h) > 4:
            h.pop(0)
        if len(h) >= 3 and dt > 0:
            a = 0.02  # ~50-frame memory
            if len(h) == 4:
                d3 = h[3] - 3 * h[2] + 3 * h[1] - h[0]
                self._ms_d3 = d3 * d3 if self._ms_d3 is None else (1 - a) * self._ms_d3 + a * d3 * d3
            d2 = h[-1] - 2 * h[-2] + h[-3]
            self._ms_d2 = d2 * d2 if self._ms_d2 is None else (1 - a) * self._ms_d2 + a * d2 * d2
            r = self.noise(r)
            self.q = max(self._ms_d2 - 6 * r, 0.05 * r) / (2.0 / 3.0 * dt ** 3)

    def follow(self, value: float) -> None:
        """Take the value from elsewhere (telemetry bridging): no trend of its own."""
        self.x = [float(value), 0.0]

    def update(self, z: float, r: float, dt: float, gate: float, min_jump: float) -> tuple[float, bool]:
        """Measurement z (variance r): returns (value change made by the update, accepted).

        A measurement is rejected (at most 3 frames in a row) only if its innovation
        is both beyond ``gate`` sigma and larger than ``min_jump``: a fixed point that
        slipped, not a fast but real motion that the white-acceleration model
        under-predicts.
        """
        z = float(z)
        self.modelled = False
        if self.x is None:
            r = self.noise(r)
            self.x = [z, 0.0]
            self.P = (r, 0.0, 0.0, r)
            self._learn_q(z, r, dt)
            return 0.0, True
        self._learn_q(z, r, dt)
        r = self.noise(r)
        p00, p01, p10, p11 = self.P
        if self.q is None or len(self._hist) < 3:
            # until q is known, follow the measurement
            change = z - self.x[0]
            self.x[0] = z
            self.P = (r, p01, p10, p11)
            return change, True
        s = p00 + r
        nu = z - self.x[0]
        self.updates += 1
        self.modelled = True
        if self.updates > 60 and nu * nu > gate * gate * s and abs(nu) > min_jump and self.rejected < 3:
            self.rejected += 1
            return 0.0, False
        self.rejected = 0
        k0, k1 = p00 / s, p10 / s
        self.x = [self.x[0] + k0 * nu, self.x[1] + k1 * nu]
        self.P = (p00 - k0 * p00, p01 - k0 * p01, p10 - k1 * p00, p11 - k1 * p01)
        return k0 * nu, True
