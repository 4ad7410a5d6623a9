"""The one step interface every tracking controller implements.

    ctl = make("rbfn", params, dt=0.02)
    state = ctl.init_state()
    state, cmd = ctl.step(state, ref, meas)

``state`` is the controller's explicit state (integrators, adaptive weights,
warm starts); ``step`` may update arrays inside it in place and returns it.
``ref`` is the trajectory module's :class:`Reference`, ``meas`` the vehicle's
:class:`Measurement`; the result is a :class:`Command` (F [N], delta [rad]),
saturated at the plant's limits. Controllers never read a clock.

Tracking errors (shared by every controller, actual minus desired, expressed
in the desired frame)::

    e1 = along-track position error,   ė1 = vx - v_xd
    e2 = lateral position error (left +), ė2 = its time derivative
    e3 = ψ - ψ_d (wrapped),            ė3 = r - r_d
"""

from __future__ import annotations

import importlib
import math
from typing import Any, Protocol

from wavedrive.common.params import VehicleParams
from wavedrive.common.signals import Command, Measurement, Reference, wrap


class Controller(Protocol):
    name: str

    def init_state(self) -> Any: ...

    def step(self, state: Any, ref: Reference, meas: Measurement) -> tuple[Any, Command]: ...


def tracking_errors(ref: Reference, meas: Measurement) -> tuple[float, float, float, float, float, float]:
    """(e1, ė1, e2, ė2, e3, ė3) — see the module docstring."""
    c, s = math.cos(ref.psi_d), math.sin(ref.psi_d)
    dx, dy = meas.X - ref.X_d, meas.Y - ref.Y_d
    e1 = c * dx + s * dy
    e2 = -s * dx + c * dy
    cp, sp = math.cos(meas.psi), math.sin(meas.psi)
    Vx = meas.vx * cp - meas.vy * sp - (ref.v_xd * c - ref.v_yd * s)
    Vy = meas.vx * sp + meas.vy * cp - (ref.v_xd * s + ref.v_yd * c)
    de2 = -s * Vx + c * Vy - ref.r_d * e1
    e3 = wrap(meas.psi - ref.psi_d)
    return e1, meas.vx - ref.v_xd, e2, de2, e3, meas.r - ref.r_d


def saturate(params: VehicleParams, F: float, delta: float) -> Command:
    """Clip to the actuator limits; a non-finite value becomes 0 (coast, straight)."""
    if not math.isfinite(F):
        F = 0.0
    if not math.isfinite(delta):
        delta = 0.0
    return Command(F=min(max(F, params.F_min), params.F_max),
                   delta=min(max(delta, -params.delta_max), params.delta_max))


# name -> "module:factory"; a factory takes (params, dt, **options) and returns a Controller.
REGISTRY: dict[str, str] = {
    "rbfn": "wavedrive.vehicle.controllers.rbfn:RbfnController",
    "pid": "wavedrive.vehicle.controllers.pid:PidController",
    "lqr": "wavedrive.vehicle.controllers.lqr:LqrController",
    "mpc": "wavedrive.vehicle.controllers.mpc:MpcController",
    "nmpc": "wavedrive.vehicle.controllers.nmpc:NmpcController",
    "nmpc-ipopt": "wavedrive.vehicle.controllers.nmpc:NmpcIpoptController",
    "nmpc-sqp": "wavedrive.vehicle.controllers.nmpc:NmpcSqpController",
}


def names() -> list[str]:
    return sorted(REGISTRY)


def make(name: str, params: VehicleParams, dt: float = 0.02, **options) -> Controller:
    """Build the named controller for a vehicle preset and control period."""
    try:
        target = REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; expected one of {names()}") from None
    module, _, attr = target.partition(":")
    factory = getattr(importlib.import_module(module), attr)
    return factory(params, dt, **options)
