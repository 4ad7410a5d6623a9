"""The 3-DOF nonlinear vehicle plant: longitudinal, lateral and yaw motion.

State vector layout (a 7-tuple of floats)::

    (X, Y, psi, vx, vy, r, delta)

X, Y [m] CG position in the world frame; psi [rad] yaw; vx, vy [m/s] body-frame
velocity; r [rad/s] yaw rate; delta [rad] actual road-wheel steering angle.

Input: :class:`~wavedrive.common.signals.Command` (F [N] total drive force,
split equally between the axles as in the paper's equ:longdyna, and
delta [rad] the commanded steering angle). Disturbances:
:class:`~wavedrive.common.signals.Environment` (slope, head wind, bank).

Model (single-track, Rajamani 2012 ch. 2 and 4; Mitschke 1972)::

    m (vx' - vy r) = F/2 (1 + cos δ) - F_yf sin δ - F_res
    m (vy' + vx r) = F_yf cos δ + F_yr + F/2 sin δ - m g sin(bank)
    Iz r'          = lf (F_yf cos δ + F/2 sin δ) - lr F_yr
    F_res = f_r m g cos(slope) tanh(vx/v_eps) + ½ ρ CdA (vx + wind)|vx + wind| + m g sin(slope)

The first line is the paper's equ:longdyna. Lateral tyre forces follow Pacejka's
magic formula (Pacejka 2005, eq. 4.49) per axle with static loads (no load
transfer)::

    F_y = D sin(C atan(B α - E (B α - atan(B α)))),   D = μ F_z,  B = C_α / (C D)

Steering: a first-order actuator with time constant tau_steer, rate-limited to
ddelta_max, and the command clipped to ±delta_max. The drive force is clipped to
[F_min, F_max]. Positive bank tilts the road down to the right: gravity pulls the
car towards -y (to the right of its heading).

Integration: classic RK4 at ``params.substep`` inside each control period.
Everything here is pure: no clock, no I/O.

Two implementations of the same period (:class:`~wavedrive.common.kernels.Impl`,
chosen at construction): the compiled kernel
:func:`wavedrive.common.kernels.plant_step` (the default where numba runs) and
the Python code in this class, the reference it is tested against
(``tests/test_kernels.py``: equal within 1e-9 on the paper's scenarios; bit for
bit on the machine it was written on, ``pytest tests/test_kernels.py -k paper -s``
prints the largest difference).

:class:`RealisticPlant` (``simulate(plant="realistic")``, the full-size car) puts
actuator lags, a force rate limit and wheel-speed and gyro readings around the
same integration (:class:`RealisticParams` cites the values).
"""

from __future__ import annotations

import math

import numpy as np

from wavedrive.common import kernels
from wavedrive.common.kernels import Impl
from wavedrive.common.params import RHO_AIR, G, VehicleParams

# The model names and the realistic plant's parameters live in plant_params (a config reads them without
# importing this module's kernels); re-exported here, where the plants are.
from wavedrive.common.plant_params import PLANT_MODELS, REALISTIC_FULL, RealisticParams
from wavedrive.common.signals import Command, Environment, Measurement

State = tuple[float, float, float, float, float, float, float]

V_EPS = 0.05  # m/s, smooths the sign of rolling resistance through standstill


def pacejka(alpha: float, B: float, C: float, D: float, E: float) -> float:
    """Magic-formula lateral force [N] at slip angle alpha [rad] (the plant inlines this)."""
    Ba = B * alpha
    return D * math.sin(C * math.atan(Ba - E * (Ba - math.atan(Ba))))


class Plant:
    """The vehicle plant: holds the state, steps it with RK4.

    ``Plant.step`` saturates the command, integrates one period ``dt`` in fixed
    substeps, and returns the applied (saturated) command. ``impl``: the
    compiled kernel or this class's Python reference (None: the process
    default, :func:`wavedrive.common.kernels.resolve`).
    """

    __slots__ = ("p", "state", "impl", "_c", "_k", "_sub", "_n", "_step", "_derivative")
    #: the ``[plant] model`` name of this class
    model = "ideal"

    def __init__(self, params: VehicleParams, state: State | None = None, impl: Impl | None = None) -> None:
        self.p = params
        self.state: State = state if state is not None else (0.0,) * 7
        p = params
        Df = p.mu * p.Fz_f
        Dr = p.mu * p.Fz_r
        # Constants of the derivative, precomputed once (the loop runs at 500x real time).
        self._c = (
            p.m, p.Iz, p.lf, p.lr,
            p.C_af / (p.pac_C * Df), p.pac_C, Df, p.pac_E,
            p.C_ar / (p.pac_C * Dr), Dr,
            0.5 * RHO_AIR * p.CdA, p.f_roll * p.m * G, p.m * G,
            1.0 / p.tau_steer, p.ddelta_max, p.v_slip_min,
        )
        self._sub = 0.0
        self._n = 0
        self.impl = kernels.resolve(impl)
        # The compiled kernel's constants: the same, then the actuator limits and the substep (kernels.K_*).
        self._k = np.array(self._c + (p.F_min, p.F_max, p.delta_max, p.substep), dtype=np.float64)
        if self.impl is Impl.COMPILED:
            self._step, self._derivative = self._step_compiled, self._derivative_compiled
        else:
            self._step, self._derivative = self._step_reference, self._deriv

    @classmethod
    def at_speed(cls, params: VehicleParams, v: float, X: float = 0.0, Y: float = 0.0, psi: float = 0.0,
                 impl: Impl | None = None) -> "Plant":
        """A plant driving straight at speed ``v`` [m/s]."""
        return cls(params, (X, Y, psi, v, 0.0, 0.0, 0.0), impl)

    def derivative(self, s: State, F: float, delta_c: float, env: Environment) -> State:
        """d(state)/dt for force F [N] and steering command delta_c [rad] (both already saturated)."""
        return self._derivative(s[2], s[3], s[4], s[5], s[6], F, delta_c, *self._env_terms(env), env.wind)

    def _derivative_compiled(self, psi, vx, vy, r, delta, F, delta_c, roll, gx, gy, wind=0.0):
        return kernels.plant_derivative(psi, vx, vy, r, delta, F, delta_c, roll, gx, gy, wind, self._k)

    def _env_terms(self, env: Environment) -> tuple[float, float, float]:
        """Per-period constants of the disturbance: (rolling factor, gravity along x, gravity along y)."""
        _, _, _, _, _, _, _, _, _, _, _, kroll, mg, _, _, _ = self._c
        return kroll * math.cos(env.slope), mg * math.sin(env.slope), mg * math.sin(env.bank)

    def _deriv(self, psi: float, vx: float, vy: float, r: float, delta: float, F: float, delta_c: float,
               roll: float, gx: float, gy: float, wind: float = 0.0):
        (m, Iz, lf, lr, Bf, C, Df, E, Br, Dr, kaero, _, _, ks, ddmax, vmin) = self._c
        vden = vx if vx > vmin else vmin
        # Pacejka magic formula per axle (inlined: this runs 8 times per control period)
        Ba = Bf * (delta - math.atan2(vy + lf * r, vden))
        Fyf = Df * math.sin(C * math.atan(Ba - E * (Ba - math.atan(Ba))))
        Ba = Br * -math.atan2(vy - lr * r, vden)
        Fyr = Dr * math.sin(C * math.atan(Ba - E * (Ba - math.atan(Ba))))
        cd = math.cos(delta)
        sd = math.sin(delta)
        vrel = vx + wind
        F_res = roll * math.tanh(vx / V_EPS) + kaero * vrel * abs(vrel) + gx
        half = 0.5 * F
        lat_f = Fyf * cd + half * sd
        ddelta = ks * (delta_c - delta)
        if ddelta > ddmax:
            ddelta = ddmax
        elif ddelta < -ddmax:
            ddelta = -ddmax
        cpsi = math.cos(psi)
        spsi = math.sin(psi)
        return (vx * cpsi - vy * spsi, vx * spsi + vy * cpsi, r,
                (half * (1.0 + cd) - Fyf * sd - F_res) / m + vy * r,
                (lat_f + Fyr - gy) / m - vx * r,
                (lf * lat_f - lr * Fyr) / Iz,
                ddelta)

    def saturate(self, cmd: Command) -> tuple[float, float]:
        """The command the actuators can apply: finite, within force and steering limits.

        A non-finite force or steering command is replaced by zero (coast,
        straight) so it can never reach the integrator.
        """
        p = self.p
        F = cmd.F if math.isfinite(cmd.F) else 0.0
        d = cmd.delta if math.isfinite(cmd.delta) else 0.0
        # min(max(F, F_min), F_max) and the same for d, as comparisons (the same values): the
        # builtins cost ~250 ns a call on Python 3.11, and this runs twice a simulated period
        lo, hi = p.F_min, p.F_max
        if lo > F:
            F = lo
        if hi < F:
            F = hi
        hi = p.delta_max
        if -hi > d:
            d = -hi
        if hi < d:
            d = hi
        return F, d

    def held_by_brakes(self, F: float) -> bool:
        """True when the car stands still and force ``F`` [N] does not drive it:
        ``step`` then holds it (its accelerations are zero, whatever ``derivative`` says)."""
        _, _, _, vx, vy, r, _ = self.state
        return vx <= 0.0 and F <= 0.0 and abs(vy) < 1e-3 and abs(r) < 1e-3

    def step(self, cmd: Command, env: Environment, dt: float) -> tuple[float, float]:
        """Advance the state by ``dt`` seconds; return the applied (F, delta_c)."""
        return self._step(cmd, env, dt)

    def _step_compiled(self, cmd: Command, env: Environment, dt: float) -> tuple[float, float]:
        r = kernels.plant_step(self.state, cmd.F, cmd.delta, env.slope, env.bank, env.wind, dt, self._k)
        self.state = r[:7]
        return r[7], r[8]

    def _step_reference(self, cmd: Command, env: Environment, dt: float) -> tuple[float, float]:
        F, dc = self.saturate(cmd)
        if dt != self._sub:
            self._n = max(1, int(math.ceil(dt / self.p.substep - 1e-9)))
            self._sub = dt
        n = self._n
        h = dt / n
        h2 = 0.5 * h
        h6 = h / 6.0
        f = self._deriv
        roll, gx, gy = self._env_terms(env)
        w = env.wind
        X, Y, psi, vx, vy, r, d = self.state
        if self.held_by_brakes(F):
            # Standstill with the brakes on: the brakes hold the car (friction never
            # drives it backwards; integrating -F/m through RK4 stages would creep it
            # back by ~0.5 (F/m) dt^2 per step). Only the steering still moves.
            ks, ddmax = self._c[13], self._c[14]
            for _ in range(n):
                d += h * min(max(ks * (dc - d), -ddmax), ddmax)
            self.state = (X, Y, psi, 0.0, 0.0, 0.0, d)
            return F, dc
        for _ in range(n):
            # classic RK4, written out over the seven states
            a1, b1, c1, d1, e1, f1, g1 = f(psi, vx, vy, r, d, F, dc, roll, gx, gy, w)
            a2, b2, c2, d2, e2, f2, g2 = f(psi + h2 * c1, vx + h2 * d1, vy + h2 * e1, r + h2 * f1, d + h2 * g1,
                                           F, dc, roll, gx, gy, w)
            a3, b3, c3, d3, e3, f3, g3 = f(psi + h2 * c2, vx + h2 * d2, vy + h2 * e2, r + h2 * f2, d + h2 * g2,
                                           F, dc, roll, gx, gy, w)
            a4, b4, c4, d4, e4, f4, g4 = f(psi + h * c3, vx + h * d3, vy + h * e3, r + h * f3, d + h * g3,
                                           F, dc, roll, gx, gy, w)
            X += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            Y += h6 * (b1 + 2.0 * (b2 + b3) + b4)
            psi += h6 * (c1 + 2.0 * (c2 + c3) + c4)
            vx += h6 * (d1 + 2.0 * (d2 + d3) + d4)
            vy += h6 * (e1 + 2.0 * (e2 + e3) + e4)
            r += h6 * (f1 + 2.0 * (f2 + f3) + f4)
            d += h6 * (g1 + 2.0 * (g2 + g3) + g4)
        if vx < 0.0 and F <= 0.0:
            # Brakes and rolling resistance stop a car; they never drive it backwards.
            vx = 0.0
        self.state = (X, Y, psi, vx, vy, r, d)
        return F, dc

    def measurement(self) -> Measurement:
        """What the controllers read: here the exact state (:meth:`truth`)."""
        X, Y, psi, vx, vy, r, delta = self.state
        return Measurement(X=X, Y=Y, psi=psi, vx=vx, vy=vy, r=r, delta=delta)

    def truth(self) -> Measurement:
        """The exact state now (what runs are scored on); never advances a sensor."""
        return Plant.measurement(self)

    def resistance(self, vx: float) -> float:
        """The driving resistance [N] at speed vx [m/s] on a flat road in still air (rolling + aero):
        the force that holds vx."""
        kaero, kroll = self._c[10], self._c[11]
        return kroll * math.tanh(vx / V_EPS) + kaero * vx * abs(vx)


# --------------------------------------------------------------------------------------------
# The realistic full-size plant: actuator lags and the sensors the controllers see.

#: s: the M/T window grows until two edges fall inside; after this long without, the reading is 0
#: (two edges 40 mm apart in 0.5 s: below 0.08 m/s).
WHEEL_TIMEOUT_S = 0.5


def lag_step(F: float, target: float, tau: float, rate: float, dt: float) -> float:
    """One period of a first-order lag (exact under a held target) with a rate limit.

    F, target [N]; tau [s]; rate [N/s] (math.inf: none); dt [s]. Pure.
    """
    dF = (target - F) * (1.0 - math.exp(-dt / tau))
    lim = rate * dt
    if dF > lim:
        dF = lim
    elif dF < -lim:
        dF = -lim
    return F + dF


class WheelSpeedSensor:
    """M/T wheel-speed reading from a tone wheel (see :class:`RealisticParams`). Pure: ``read`` gets
    the distance travelled [m] at the period's start and end and the period [s]; ``rng`` the run's
    generator (tooth-pitch errors are drawn once, per tooth)."""

    __slots__ = ("pitch", "teeth", "tick", "edges_at", "last")

    def __init__(self, rp: RealisticParams, wheel_radius: float, rng: np.random.Generator) -> None:
        self.teeth = rp.teeth
        nominal = 2.0 * math.pi * wheel_radius / rp.teeth
        pitch = nominal * (1.0 + rp.pitch_error * rng.standard_normal(rp.teeth))
        pitch *= 2.0 * math.pi * wheel_radius / pitch.sum()  # the teeth close the circle
        self.pitch = pitch
        self.edges_at = np.concatenate(([0.0], np.cumsum(pitch)))  # edge positions within one turn [m]
        self.tick = 1.0 / rp.timer_hz
        self.last = 0.0

    def _edge(self, n: int) -> float:
        """Road distance [m] of the n-th edge from the start."""
        turn, i = divmod(n, self.teeth)
        return turn * self.edges_at[-1] + self.edges_at[i]

    def _count(self, s: float) -> int:
        """How many edges lie at or before distance s [m]."""
        turn, rem = divmod(s, self.edges_at[-1])
        return int(turn) * self.teeth + int(np.searchsorted(self.edges_at, rem, side="right")) - 1

    def read(self, s0: float, s1: float, dt: float) -> float | None:
        """Speed [m/s] from the edges between distances s0 < s1 [m] travelled in dt [s] (constant speed
        within); None when fewer than two edges fall inside (the caller widens the window)."""
        if s1 <= s0 or dt <= 0.0:
            return None
        n0, n1 = self._count(s0) + 1, self._count(s1)  # the edges inside (s0, s1]
        if n1 - n0 < 1:
            return None
        a, b = self._edge(n0), self._edge(n1)
        v = (s1 - s0) / dt
        tick = self.tick
        ta = round((a - s0) / v / tick) * tick
        tb = round((b - s0) / v / tick) * tick
        if tb <= ta:
            return None
        self.last = (n1 - n0) * self.edges_at[-1] / self.teeth / (tb - ta)  # the ECU knows only the nominal pitch
        return self.last


class Gyro:
    """A MEMS yaw-rate gyro's reading: white noise (noise density × √(rate/2)), a constant
    zero-rate offset and a Gauss-Markov bias drift (see :class:`RealisticParams`). Pure."""

    __slots__ = ("sigma", "bias0", "drift", "phi", "q", "rng")

    def __init__(self, rp: RealisticParams, dt: float, rng: np.random.Generator) -> None:
        self.sigma = rp.gyro_noise_density * math.sqrt(0.5 / dt)
        self.bias0 = rp.gyro_bias / 3.0 * float(rng.standard_normal())
        self.phi = math.exp(-dt / rp.gyro_bias_tau)
        self.q = rp.gyro_bias_instability * math.sqrt(1.0 - self.phi * self.phi)
        self.drift = rp.gyro_bias_instability * float(rng.standard_normal())
        self.rng = rng

    def read(self, r: float) -> float:
        """The measured yaw rate [rad/s] for the true r [rad/s]; advances the drift one sample."""
        z = self.rng.standard_normal(2)
        self.drift = self.phi * self.drift + self.q * float(z[0])
        return r + self.bias0 + self.drift + self.sigma * float(z[1])


class RealisticPlant(Plant):
    """The 3-DOF plant behind realistic actuators and sensors (:class:`RealisticParams`).

    ``step``: the saturated force command splits into a drive part (F ≥ 0, lag
    ``tau_e`` and rate limit ``dF_max``) and a brake part (F < 0, dead time
    ``brake_delay`` then lag ``tau_b``); the force the 3-DOF model integrates
    over the period is the mean of the actuators' force at its start and end
    (trapezoid). The integration itself is the preset's (compiled kernel or
    reference, :class:`Plant`; both work: the actuators and sensors are Python
    here, per period, outside the kernel). ``measurement`` returns the
    wheel-speed and gyro readings in ``vx`` and ``r`` (the other fields are
    the truth); :attr:`last_true` holds the noise-free measurement of that
    instant (what the metrics score). ``seed``: the run's seed (the sensors'
    generator, ``numpy.random.default_rng((seed, 0x5E75))``).
    """

    model = "realistic"
    __slots__ = ("rp", "F_drive", "F_brake", "_queue", "wheel", "gyro", "s", "_s_read", "last_true",
                 "_rng", "_t", "_t_read")

    def __init__(self, params: VehicleParams, state: State | None = None, impl: Impl | None = None,
                 rp: RealisticParams = REALISTIC_FULL, seed: int = 0, dt: float = 0.02) -> None:
        super().__init__(params, state, impl)
        self.rp = rp
        self._rng = np.random.default_rng((int(seed), 0x5E75))
        self.wheel = WheelSpeedSensor(rp, params.wheel_radius, self._rng)
        self.gyro = Gyro(rp, dt, self._rng)
        self.s = 0.0        # distance travelled [m] (the tone wheel's angle × radius)
        self._s_read = 0.0  # ... at the last reading
        self._t = self._t_read = 0.0  # time integrated [s], and at the last reading
        self.wheel.last = self.state[3]
        self.F_drive = 0.0
        self.F_brake = 0.0
        self._queue: list[float] = [0.0] * int(round(rp.brake_delay / dt))
        self.last_true: Measurement = super().measurement()

    def preload(self, F: float) -> None:
        """Start the actuators at force F [N] (the steady force of the scenario's start)."""
        self.F_drive, self.F_brake = max(F, 0.0), min(F, 0.0)
        self._queue = [self.F_brake] * len(self._queue)

    def step(self, cmd: Command, env: Environment, dt: float) -> tuple[float, float]:
        rp = self.rp
        F_c, dc = self.saturate(cmd)
        F0 = self.F_drive + self.F_brake
        self.F_drive = lag_step(self.F_drive, max(F_c, 0.0), rp.tau_e, rp.dF_max, dt)
        b = min(F_c, 0.0)
        if self._queue:
            self._queue.append(b)
            b = self._queue.pop(0)
        self.F_brake = lag_step(self.F_brake, b, rp.tau_b, math.inf, dt)
        F = 0.5 * (F0 + self.F_drive + self.F_brake)
        v0 = self.state[3]
        self._step(Command(F, dc), env, dt)
        self.s += 0.5 * (v0 + self.state[3]) * dt
        self._t += dt
        return F, dc

    def actuator_force(self) -> float:
        """The force [N] the actuators apply now (drive + brake)."""
        return self.F_drive + self.F_brake

    def measurement(self) -> Measurement:
        true = super().measurement()
        self.last_true = true
        v = self.wheel.read(self._s_read, self.s, self._t - self._t_read)
        if v is not None:  # a reading: the next window starts here
            self._s_read, self._t_read = self.s, self._t
        elif self._t - self._t_read >= WHEEL_TIMEOUT_S:  # no two edges for that long: standing (or creeping)
            self.wheel.last = 0.0
            self._s_read, self._t_read = self.s, self._t
        X, Y, psi, _, vy, r, delta = self.state
        return Measurement(X=X, Y=Y, psi=psi, vx=self.wheel.last, vy=vy, r=self.gyro.read(r), delta=delta)


def make_plant(model: str, params: VehicleParams, state: State | None = None, seed: int = 0,
               dt: float = 0.02, rp: RealisticParams = REALISTIC_FULL) -> Plant:
    """The plant of a model name (``ideal`` or ``realistic``, :data:`PLANT_MODELS`; ``[plant]`` in the
    configuration). The realistic plant (the full-size car's: ``params.name`` must be ``full``) gets
    ``rp``, the sensors' ``seed`` and the control period ``dt`` [s], and its actuators start at the
    force that holds the state's speed (:meth:`Plant.resistance`: the steady state a run starts in)."""
    if model == "ideal":
        return Plant(params, state)
    if model == "realistic":
        if params.name != "full":
            raise ValueError(f"plant 'realistic' is the full-size car's (RealisticParams); preset {params.name!r} has none")
        plant = RealisticPlant(params, state, seed=seed, dt=dt, rp=rp)
        plant.preload(plant.resistance(plant.state[3]))
        return plant
    raise ValueError(f"plant model {model!r}: expected one of {', '.join(PLANT_MODELS)}")
