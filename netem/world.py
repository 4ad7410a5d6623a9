"""Both ends and the link in one process, on a virtual clock: the live system, deterministic.

`LinkBus` is a bus (the `wavedrive.common.runtime.bus.Bus` seam) whose every sample
goes through netem's scheduler core (`wavedrive.netem.core.Scheduler`: the
same delay, loss and ordering policies, the same seeding) on an injected
clock, exactly as `wavedrive netem` schedules live traffic: both ends publish
under `keys.NETEM_IN` and subscribe under `keys.NETEM_OUT`, and a sample is
handed to its subscribers when `deliver` is called at or after its due time.

`World` composes the vehicle node (`wavedrive.vehicle.process.VehicleNode`,
the simulated plant as its backend) and the operator node
(`wavedrive.operator.process.OperatorNode`) over a `LinkBus` and steps them
one period at a time: the modes, arming, the speed limit, authentication
(optional), the sequence filters and the energy exchange all run as they do
in the processes. Nothing here reads the wall clock.
"""

from __future__ import annotations

import msgspec

from wavedrive.common.runtime import bus as bus_mod
from wavedrive.common.runtime import config, keys
from wavedrive.netem import core as netem_core

PERIOD_NS = 20_000_000


class VirtualClock:
    """Monotonic nanoseconds that move only when told (`advance`)."""

    __slots__ = ("now_ns",)

    def __init__(self, start_ns: int = 1_000_000_000) -> None:
        self.now_ns = start_ns

    def __call__(self) -> int:
        return self.now_ns

    #: The clock as a bound method, what `World` hands the nodes, the link and the backend: a
    #: bound method is called directly, an instance through its type's ``__call__`` slot (about
    #: twice the cost, and the clock is read ten times a period).
    now = __call__

    def advance(self, dt_ns: int) -> None:
        self.now_ns += dt_ns


class LinkBus:
    """An in-process bus through netem's scheduler core (see the module docstring).

    ``netem``: the `NetemConfig` whose policies schedule every sample (its
    ``from_prefix``/``to_prefix`` are the key spaces bridged). Publishing
    under any other prefix delivers at once (as a direct link would). Messages
    travel as objects (encoded only where a policy needs a sample's size).
    `drawn_ns`: the delay drawn for the newest sample of a policy (lost or not).
    """

    def __init__(self, clock, netem: config.NetemConfig) -> None:
        self.clock = clock
        self.scheduler = netem_core.Scheduler(netem_core.policies_from_config(netem), netem.from_prefix, netem.to_prefix,
                                              netem.max_queue)
        self.direct = bus_mod.MemoryBus(clock)
        self._from = netem.from_prefix + "/"
        self._sized = False
        self._sized = self._needs_bytes()

    def _needs_bytes(self) -> bool:
        """Whether a policy schedules by a sample's size (then messages travel encoded)."""
        return any(p.link is not None for p in self.scheduler.policies.values())

    def publish(self, key: str, payload, stream: keys.Stream | None = None) -> None:
        if key.startswith(self._from):
            if self._sized and not isinstance(payload, (bytes, bytearray, memoryview)):
                from wavedrive.common.runtime import wire

                payload = wire.encode(payload)
            self.scheduler.admit(key, payload, self.clock())
        else:
            self.direct.publish(key, payload, stream)

    def drawn_ns(self, policy: str) -> int:
        """The delay drawn for the newest sample of ``policy`` (e.g. ``forward/waves``), lost or not."""
        return self.scheduler.policies[policy].last_drawn_ns

    def subscribe(self, key_expr: str, handler) -> bus_mod.Closeable:
        return self.direct.subscribe(key_expr, handler)

    def apply(self, direction: str, stream: str, delay: str, loss: str, order: str) -> list[str]:
        """Change netem's policies while the world runs (`Scheduler.apply`, as `wavedrive netem set` does live)."""
        return self.scheduler.apply(direction, stream, delay, loss, order)

    def deliver(self, now_ns: int | None = None) -> int:
        """Hand every sample due by ``now_ns`` (default: the clock) to its
        subscribers, in due order; returns how many."""
        sch = self.scheduler
        now = self.clock() if now_ns is None else now_ns
        if sch.idle(now):
            return 0  # two of a period's three calls, mostly: no list made
        items = sch.pop_due(now)
        if items:
            deliver, t_recv = self.direct.deliver, self.clock()  # received now (the clock stands still meanwhile)
            for it in items:
                deliver(it.out_key, it.payload, t_recv)
        return len(items)

    def close(self) -> None:
        self.direct.close()


def netem_config(delay: str = "const:0", delay_back: str | None = None, loss: str = "none", seed: int = 0,
                 order: str = "fifo", loss_back: str | None = None, waves_loss_only: bool = False) -> config.NetemConfig:
    """A `NetemConfig` with ``delay`` forward and ``delay_back`` (default: the same) backward.
    ``loss``/``loss_back`` (default: the same): loss models, on every stream, or with
    ``waves_loss_only`` on the wave streams alone (as the simulator's loss studies have it)."""
    back: dict = {} if delay_back is None else {"delay": delay_back}
    fwd: dict = {}
    lb = loss if loss_back is None else loss_back
    top = {"delay": delay, "loss": "none" if waves_loss_only else loss, "seed": seed, "order": order}
    if waves_loss_only:
        fwd["waves"] = {"loss": loss}
        back["waves"] = {"loss": lb}
    elif loss_back is not None:
        back["loss"] = loss_back
    return msgspec.convert({**top, "forward": fwd, "backward": back}, config.NetemConfig)


class World:
    """A vehicle node and an operator node over a `LinkBus`, stepped on a `VirtualClock`:
    the one composition the deterministic simulator is (`wavedrive.netem.sim`), and the
    live processes' node logic exactly (`VehicleNode.tick`, `OperatorNode.tick`).

    ``cfg``: the configuration both ends read (its ``[network]`` prefixes are
    set to netem's key spaces here). ``device``: the operator's input device.
    ``scenario``: the vehicle's scenario (plant start and disturbances), or None.
    ``state``: the plant's initial state (default: the scenario's v0 straight
    ahead, or at rest). ``params``: the vehicle's `VehicleParams` (default: the
    ``[vehicle] preset``). ``vehicle_core``/``operator_core``: the cores
    (default: from ``cfg``, `make_core` on each side). ``live_start``: True, the
    ends start as the live processes do (the vehicle's scenario clock at its
    first arming, the operator's drive clock at the first backward wave); False,
    the composition starts both together with `start` (both clocks at one
    instant, as the paper's experiments are defined). ``hold_on_overrun``: the
    vehicle's overrun hold. ``observer``: called ``observer(world)`` after every
    period (`step`): the documented hook to watch a run (traces, benches).
    """

    def __init__(self, cfg: config.Config, device, netem: config.NetemConfig, scenario=None, state=None,
                 clock: VirtualClock | None = None, params=None, vehicle_core=None, operator_core=None,
                 live_start: bool = True, hold_on_overrun: bool = True, observer=None) -> None:
        from wavedrive.common.params import preset
        from wavedrive.operator.process import OperatorNode
        from wavedrive.operator.process import make_core as op_core
        from wavedrive.vehicle.backend import SimBackend
        from wavedrive.vehicle.process import VehicleNode
        from wavedrive.vehicle.process import make_core as veh_core

        cfg = config.merge(cfg, {"network": {"publish_prefix": netem.from_prefix, "subscribe_prefix": netem.to_prefix}})
        self.cfg = cfg
        self.clock = clock or VirtualClock()
        now = self.clock.now
        self.link = LinkBus(now, netem)
        self.params = params or preset(cfg.vehicle.preset)
        if state is None:
            v0 = scenario.v0 if scenario is not None else 0.0
            state = (0.0, 0.0, 0.0, float(v0), 0.0, 0.0, 0.0)
        from wavedrive.common.signals import Measurement
        from wavedrive.vehicle import estimation

        # [sensors]: ideal (none of this) or the car's sensors and its estimate, seeded from the run's seed
        model, est = estimation.make(cfg.sensors, self.params, x0=Measurement(*state), seed=netem.seed)
        self.backend = SimBackend(self.params, state=state, clock=now, paused=scenario is not None or not live_start,
                                  sensors=model, estimation=est,
                                  plant=cfg.plant.build(self.params, state, netem.seed, 1.0 / cfg.vehicle.rate_hz))
        direct = cfg.controller.name == "direct"
        self.vehicle = VehicleNode(cfg, self.link, self.backend, vehicle_core or veh_core(cfg, self.params, timer=None),
                                   self.params, now, scenario=scenario, start_on_arm=live_start,
                                   hold_on_overrun=hold_on_overrun)
        op_params = self.params if params is not None else preset(cfg.operator.preset)
        self.operator = OperatorNode(cfg, self.link, operator_core or op_core(op_params, 1.0 / cfg.operator.rate_hz,
                                                                               cfg.passivity, cfg.link, direct=direct),
                                     device, now, decode_frames=False, params=op_params,
                                     start_on_heard=live_start)
        self.observer = observer
        self.ticks = 0
        self.t_start: int | None = None

    def step(self) -> None:
        """One 20 ms period: deliver what is due, the operator's period, deliver, the vehicle's period."""
        now = self.clock()
        link = self.link
        link.deliver(now)
        self.operator.tick(now)
        link.deliver(now)
        self.vehicle.tick(now)
        link.deliver(now)
        self.clock.advance(PERIOD_NS)
        self.ticks += 1
        if self.observer is not None:
            self.observer(self)

    def warm_up(self, max_s: float = 10.0) -> None:
        """Run until the vehicle is ARMED and the operator hears it echo (waves then flow
        both ways, steady, the plant held): the state the paper's runs start from."""
        for _ in range(int(max_s / (PERIOD_NS / 1e9))):
            lb = self.operator.last_back
            if self.vehicle.mode.armed and lb is not None and lb[0].echo_seq >= 0:
                return
            self.step()
        raise RuntimeError(f"the simulated vehicle did not arm within {max_s:g} s: "
                           f"{self.vehicle.refusals[-1:] or self.vehicle.transitions[-1:]}")

    def start(self) -> None:
        """Start both ends' clocks at this instant: the vehicle's scenario (plant, disturbances,
        a fresh reference and controller) and the operator's drive."""
        now = self.clock()
        self.t_start = now
        self.vehicle.start_scenario(now)
        self.operator.start_drive(now)

    def close(self) -> None:
        self.operator.close()
        self.vehicle.close()
        self.link.close()


def drive_by_keys(script, delay: str = "const:60", delay_back: str | None = None, seed: int = 0,
                  cfg: config.Config | None = None, duration_s: float | None = None, driver_kw: dict | None = None):
    """A person's key script (`wavedrive.operator.human`) through the operator's
    keyboard device on the ``drive`` road, in a `World` behind ``delay``.

    Returns (traces, world, driver): per period ``t`` [s] since the drive began
    (the first backward wave), the true pose ``X``, ``Y``, ``psi``, speed ``v``,
    yaw rate ``r``, the desired speed ``v_ref``, the speed limit ``v_limit``
    [m/s], the tracking error ``e_lat`` [m], the operator's wheel ``wheel``
    [rad] and the mode."""
    import numpy as np

    from wavedrive.common.human import HumanDriver
    from wavedrive.common.scenario import build
    from wavedrive.operator.human import drive_step, key_codes
    from wavedrive.operator.inputs import KeyboardDevice, KeyState

    cfg = cfg or config.Config()
    cfg = config.merge(cfg, {"operator": {"driver": "keyboard"}, "vehicle": {"scenario": "drive"}})
    sc = build("drive", 0.0)
    from wavedrive.common.params import preset

    p = preset(cfg.operator.preset)
    keys_state = KeyState()
    device = KeyboardDevice(p, cfg.operator.max_force_n or p.F_max, cfg.operator.max_brake_n or -p.F_min, keys=keys_state)
    world = World(cfg, device, netem_config(delay, delay_back, seed=seed), scenario=sc)
    lanes = tuple(sc.lane_width * i for i in range(sc.extra.get("lanes", 2)))
    driver = HumanDriver(script, lanes=lanes, feel=device.feel, L=p.L, delta_max=p.delta_max, **(driver_kw or {}))
    codes = key_codes()
    end = duration_s if duration_s is not None else max((a.t for a in script), default=0.0) + 1.0
    rows = []
    op, veh = world.operator, world.vehicle
    while True:
        for key, down in drive_step(driver, op, world.clock()):
            (keys_state.press if down else keys_state.release)(codes[key])
        world.step()
        if op.t_start is None:
            if world.ticks > 500:
                raise RuntimeError("the operator never heard the vehicle")
            continue
        t = (world.clock() - op.t_start) / 1e9
        X, Y, psi, vx, vy, r, _ = world.backend.plant.state
        st = veh.last_state
        rows.append((t, X, Y, psi, vx, r, veh.core.traj.v, veh.v_limit, st.e_lat if st is not None else 0.0,
                     device.delta, veh.mode.mode.value))
        if t >= end:
            break
    cols = ("t", "X", "Y", "psi", "v", "r", "v_ref", "v_limit", "e_lat", "wheel")
    tr = {c: np.array([row[i] for row in rows], dtype=float) for i, c in enumerate(cols)}
    tr["mode"] = np.array([row[10] for row in rows])
    return tr, world, driver
