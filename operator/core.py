"""The operator side of the wave channel: the wave leader for both channels.

Channel 1 carries (F, v) as in the paper (§II-A). Channel 2 carries (δ̇, r),
steering rate and yaw rate, where the paper pairs δ̇ with the yaw angle φ.
Wave variables are only as stable as their terminations are passive. The
vehicle's port δ̇ -> r is an integrator with positive gain (r ≈ v tan δ / L,
δ = ∫δ̇), passive like the force -> speed port of channel 1; the port δ̇ -> φ is a
double integrator (phase -180°), not passive, and the wave reflection term
-φ_f/k in the follower's decode closes a heading-to-steering-rate loop around it
(characteristic s³ + v/(L k) = 0) that diverges. We measured that divergence in
the lateral scenario for every impedance from 0.05 to 50 and every delay we
tried; with (δ̇, r) the same closed loop is stable. The heading still reaches the
operator, through the camera. The leader takes the
operator's command x_l = (F_l, δ̇_l) and the received backward waves w_l and
returns the forward waves u_l to send and the decoded y_l = (v_l, r_l) for the
HUD and the driver.
"""

from __future__ import annotations

from wavedrive.common.params import VehicleParams
from wavedrive.common.passivity import ZERO_REPORT, MonitoredChannel, PassivityConfig, make_channel, receive, report


def default_impedances(params: VehicleParams) -> tuple[float, float]:
    """Wave impedances (k1, k2) matched to the operator's own gains.

    A wave channel reflects whatever its terminations do not absorb. The paper's
    operator is a PI driver whose proportional action is a damper: F = K_v (v* - v)
    on channel 1 and δ̇ ≈ K_φ (φ* - φ) on channel 2. In the paper's convention
    u = (k x + y)/sqrt(2k) a damper x = y/k is matched by that k, so we set
    k1 = 1/K_v with K_v = M/τ_v (τ_v = 1.5 s, the driver's speed time constant, see
    :class:`~wavedrive.operator.driver_model.SpeedDriver`) and k2 = 0.5 rad/(rad/s)
    (a steering-rate gain of 2 per radian of heading error).
    """
    from wavedrive.operator.driver_model import DriverGains, speed_gain, yaw_rate_gain

    return 1.0 / speed_gain(params, DriverGains()), 1.0 / yaw_rate_gain(params, DriverGains())


class OperatorCore:
    """Wave leader for both channels (pure; one call per control period)."""

    __slots__ = ("ch1", "ch2")

    def __init__(self, params: VehicleParams, k: tuple[float, float] | None = None, dt: float = 0.02,
                 passivity: PassivityConfig | None = None) -> None:
        """``passivity``: None for the plain channels, else the strategy that keeps them passive
        (:mod:`wavedrive.common.passivity`; the channels then keep the energy counters)."""
        k1, k2 = k or default_impedances(params)
        self.ch1 = make_channel(k1, dt, passivity)
        self.ch2 = make_channel(k2, dt, passivity)

    def step(self, x_l: tuple[float, float], w_l: tuple[float, float]) -> tuple[tuple[float, float], tuple[float, float]]:
        """(x_l, w_l) -> (u_l, y_l) for the pair of channels."""
        u1, y1 = self.ch1.leader(x_l[0], w_l[0])
        u2, y2 = self.ch2.leader(x_l[1], w_l[1])
        return (u1, u2), (y1, y2)

    def energy_report(self):
        """This side's energy counters for the next forward message (:func:`wavedrive.common.passivity.report`)."""
        return report(self.ch1, self.ch2) if isinstance(self.ch1, MonitoredChannel) else ZERO_REPORT

    def take_energy(self, rep) -> None:
        """The vehicle's counters from a backward message (ignored for plain channels; invalid values are dropped)."""
        if isinstance(self.ch1, MonitoredChannel):
            receive(self.ch1, self.ch2, rep)

    def steady_waves(self, y: tuple[float, float]) -> tuple[float, float]:
        """The backward waves w a follower at rest output sends for outputs y and zero command."""
        return -y[0] / self.ch1._s2k, -y[1] / self.ch2._s2k
