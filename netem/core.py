"""The delay injector's pure core: which policy a key falls under, when each sample is due.

No clock, no I/O: `Scheduler.admit` is given the arrival time of a sample and
schedules it (or counts it lost); `Scheduler.pop_due` is given "now" and
returns the samples due by then, in due order. The shell
(`wavedrive.netem.bridge`) feeds it from a Zenoh subscriber and drains it from
a timer thread on the monotonic clock; `wavedrive.netem.world.LinkBus` does
the same on a virtual clock.

Policies. Every sample falls under one (direction, stream class) policy:

    direction  keys whose origin chunk is        stream class  streams (keys.py)
    ---------  ----------------------------      ------------  -------------------------
    forward    ``op`` (operator -> vehicle),     waves         fwd, back
               and any other origin              camera        camera
    backward   ``veh`` (vehicle -> operator)     events        event
                                                 telemetry     state, input, unknown keys

A policy has a delay model (`wavedrive.common.delay`), a loss model
(`wavedrive.common.loss`) and an ordering rule. Each direction may also have
one **link** (`wavedrive.netem.bottleneck`) that every stream of it shares, as
a modem's uplink (``up``: the backward direction, the car's video) or
downlink (``down``: forward): a constant rate or a capacity trace, a drop-tail
queue, FIFO or strict priority by stream class (waves, events, telemetry,
camera).

Timing of one sample arriving at t_in with size S bytes (all ns on one clock)::

    d          ~ delay model (drawn for every sample, lost ones too, so that a loss
                 model never shifts the delays the others get)
    lost?        the policy's loss model, one decision per sample
    t_link     = t_in + d
    fifo:        t_link = max(t_link, last t_link on this key)   (never overtakes; like TCP)
    independent: t_link as drawn                                 (may reorder; like UDP)
    no link:     due = t_link
    link:        the sample reaches its direction's link at t_link (admitted in
                 t_link order, when the clock gets there) and is due when its
                 last byte leaves it; or it is dropped at the queue's limit

The link comes after the delay model so that admissions are in time order
(the model's draw stands for the path before the bottleneck). A sample's
time in the link (``due - t_link``: waiting plus its own transmission) is
its queueing delay. Under strict priority a sample's departure is known only
once nothing more urgent can reach the link before it; as every later
admission reaches the link at or after "now", the departures up to "now" are
final and `pop_due` returns them in due order. A sample of 0 bytes occupies
the link as 1 byte. Headers are not modelled: a 2 Mbit/s link carries 2
Mbit/s of payload.

Seeding (repeatable runs; the wave streams match the simulator). From one
seed, ``SeedSequence(seed, spawn_key=(i,))`` gives each random stream: the
forward and backward wave delays use i = 0 and 1 and the backward telemetry
(the vehicle state the scripted driver sees) i = 2, which are the generators
`wavedrive.netem.sim.simulate` draws its forward, backward and view delays from; so the k-th wave through
netem gets the simulator's k-th draw for the same seed. Every other policy's
delay uses i = 10 + index and every loss model i = 100 + index.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import msgspec
import numpy as np

from wavedrive.common.delay import (
    DelayModel,
    DelaySpecError,
    GevDelay,
    UniformDelay,
    parse_delay,
)
from wavedrive.common.loss import LossModel, LossSpecError, NoLoss, parse_loss
from wavedrive.common.runtime import keys as keys_mod
from wavedrive.netem.bottleneck import (
    Bottleneck,
    BottleneckError,
    Klass,
    LinkSpec,
    parse_link,
    parse_queue,
)

DIRECTIONS = ("forward", "backward")
STREAM_CLASSES = ("waves", "camera", "telemetry", "events")
ORDERS = ("fifo", "independent")
POLICY_NAMES = tuple(f"{d}/{c}" for d in DIRECTIONS for c in STREAM_CLASSES)

_CLASS_OF_STREAM = {"fwd": "waves", "back": "waves", "camera": "camera", "event": "events",
                    "state": "telemetry", "input": "telemetry", "video": "telemetry"}

#: spawn_key of each policy's delay generator (see the module docstring).
_DELAY_SPAWN = {"forward/waves": 0, "backward/waves": 1, "backward/telemetry": 2}

#: The link each direction shares: the vehicle's uplink carries what it sends.
LINK_OF_DIRECTION = {"backward": "up", "forward": "down"}
#: Each stream class's class on a link under strict priority.
KLASS_OF_CLASS = {"waves": Klass.WAVES, "events": Klass.EVENTS, "telemetry": Klass.TELEMETRY, "camera": Klass.CAMERA}


#: Uniforms drawn at once for a model that needs only uniforms (`Policy.draw_ns`).
UNIFORM_BLOCK = 256
_UNIFORM_MODELS = (GevDelay, UniformDelay)


class PolicyError(ValueError):
    """A policy setting that cannot be used; the message names the setting."""


def classify(key: str) -> tuple[str, str]:
    """(direction, stream class) of a concrete key, from its last two chunks
    (``.../<origin>/<stream>``)."""
    parts = key.rsplit("/", 2)
    origin = parts[-2] if len(parts) >= 2 else ""
    name = parts[-1]
    direction = "backward" if origin == "veh" else "forward"
    return direction, _CLASS_OF_STREAM.get(name, "telemetry")


def seed_generators(seed: int, policy_index: int, name: str) -> tuple[np.random.Generator, np.random.Generator]:
    """(delay generator, loss generator) of one policy (see the module docstring)."""
    d = _DELAY_SPAWN.get(name, 10 + policy_index)
    return (np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(d,))),
            np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(100 + policy_index,))))


@dataclass
class Policy:
    """The models of one (direction, stream class).

    ``link``: the spec of the direction's shared link (the same object in the
    four policies of a direction; None: no link), from which the `Scheduler`
    builds one `Bottleneck` per direction.
    """

    name: str
    delay: DelayModel
    loss: LossModel
    order: str
    delay_rng: np.random.Generator
    loss_rng: np.random.Generator
    link: LinkSpec | None = None
    last_drawn_ns: int = 0  # the delay drawn for the newest sample (lost or not)
    #: the block's uniforms and the delays [ns] of those not yet used, by the model ``_ns_of`` (both
    #: reversed: the next is ``_ns[-1]``, of ``_uniforms[len(_ns) - 1]``)
    _uniforms: list = field(default_factory=list, repr=False)
    _ns: list = field(default_factory=list, repr=False)
    _ns_of: object = field(default=None, repr=False)

    def draw_ns(self) -> int:
        """The next delay [ns]. A model that draws only uniforms (GEV, uniform) takes them
        from blocks of `UNIFORM_BLOCK` of ``delay_rng`` (the same values, in the same order,
        as one ``random()`` call per sample: numpy's doubles are one stream), each block's
        delays computed at once (the model's ``block_ns``: ``round(from_uniform(u) * 1e9)``);
        other models draw from ``delay_rng`` themselves (after the block already drawn, if
        the model was changed)."""
        ns = self._ns
        if ns and self._ns_of is self.delay:  # the block's next: a sample's whole cost
            return ns.pop()
        return self._draw_ns()

    def _draw_ns(self) -> int:
        """`draw_ns` at a block's end, after a change of model, or for a model that draws more than uniforms."""
        m = self.delay
        if type(m) not in _UNIFORM_MODELS:
            return round(m.sample(self.delay_rng) * 1e9)
        if self._ns:  # the model changed within a block: the block's remaining uniforms, under this model
            self._uniforms = self._uniforms[:len(self._ns)]
        else:
            self._uniforms = self.delay_rng.random(UNIFORM_BLOCK)[::-1].tolist()
        self._ns = ns = m.block_ns(self._uniforms)
        self._ns_of = m
        return ns.pop()

    def describe(self) -> str:
        return f"{self.name} delay={self.delay.spec()} loss={self.loss.spec()} order={self.order}"


def make_policy(name: str, delay: str, loss: str, order: str, seed: int, index: int, where: str = "",
                link: LinkSpec | None = None) -> Policy:
    """A policy from its specs; errors name ``where`` (a config key or flag) and the problem."""
    try:
        dm = parse_delay(delay)
    except DelaySpecError as e:
        raise PolicyError(f"{where or name}: {e}") from None
    try:
        lm = parse_loss(loss)
    except LossSpecError as e:
        raise PolicyError(f"{where or name}: {e}") from None
    if order not in ORDERS:
        raise PolicyError(f"{where or name}: order must be 'fifo' or 'independent', got {order!r}")
    dr, lr = seed_generators(seed, index, name)
    return Policy(name, dm, lm, order, dr, lr, link)


def _no_bandwidth(v, where: str, direction: str | None) -> None:
    """The per-stream cap is gone (one link per direction replaces it): any value but 0 is an error saying so."""
    if v is None or v == 0:
        return
    links = [LINK_OF_DIRECTION[direction]] if direction else ["up", "down"]
    raise PolicyError(
        f"{where} = {v:g}: the per-stream bandwidth cap was removed; every stream of a direction now shares "
        f"that direction's link: set {' and '.join(f'[netem.{n}] rate' for n in links)} (e.g. rate = \"{v * 8 / 1e6:g}mbit\" "
        f"for {v:g} bytes/s) or --link-{links[0]} on the command line")


def links_from_config(net) -> dict[str, LinkSpec | None]:
    """Each direction's link spec (``forward``/``backward`` -> spec or None) from
    ``[netem.down]``/``[netem.up]``; reads a trace file if one is named. Errors
    name the key (``netem.up.rate``...) and, for a trace, the file and the line."""
    out: dict[str, LinkSpec | None] = {}
    for direction, name in LINK_OF_DIRECTION.items():
        lc = getattr(net, name)
        if not lc.rate.strip():
            for attr, unset in (("queue", "none"), ("priority", False)):
                if getattr(lc, attr) != unset:
                    raise PolicyError(f"netem.{name}.{attr}: a queue setting needs a link: set netem.{name}.rate "
                                      f"(e.g. \"3mbit\" or \"trace:FILE\"; --link-{name})")
            out[direction] = None
            continue
        try:
            parse_queue(lc.queue)
        except BottleneckError as e:
            raise PolicyError(f"netem.{name}.queue: {e}") from None
        try:
            out[direction] = parse_link(lc.rate, lc.queue, lc.priority)
        except BottleneckError as e:
            raise PolicyError(f"netem.{name}.rate: {e}") from None
    return out


def policies_from_config(net) -> dict[str, Policy]:
    """Every policy of a `NetemConfig`: stream setting, else direction, else
    ``[netem]``; each carries its direction's link (`links_from_config`)."""
    _no_bandwidth(net.bandwidth_bytes_s, "netem.bandwidth_bytes_s", None)
    links = links_from_config(net)
    out: dict[str, Policy] = {}
    for i, name in enumerate(POLICY_NAMES):
        d, c = name.split("/")
        dcfg = getattr(net, d)
        scfg = getattr(dcfg, c)
        _no_bandwidth(dcfg.bandwidth_bytes_s, f"netem.{d}.bandwidth_bytes_s", d)
        _no_bandwidth(scfg.bandwidth_bytes_s, f"netem.{d}.{c}.bandwidth_bytes_s", d)
        spec = {}
        for attr in ("delay", "loss", "order"):
            v, where = getattr(scfg, attr), f"netem.{d}.{c}.{attr}"
            if v is None:
                v, where = getattr(dcfg, attr), f"netem.{d}.{attr}"
            if v is None:
                v, where = getattr(net, attr), f"netem.{attr}"
            spec[attr] = (v, where)
        try:
            parse_delay(spec["delay"][0])
        except DelaySpecError as e:
            raise PolicyError(f"{spec['delay'][1]}: {e}") from None
        try:
            parse_loss(spec["loss"][0])
        except LossSpecError as e:
            raise PolicyError(f"{spec['loss'][1]}: {e}") from None
        out[name] = make_policy(name, spec["delay"][0], spec["loss"][0], spec["order"][0], net.seed, i, link=links[d])
    return out


class Item(msgspec.Struct):
    """A sample held by the scheduler.

    ``drawn_ns``: the delay model's draw. ``link_in_ns``: when it reaches its
    direction's link (-1: the direction has none). ``due_ns``: when it is to
    be republished; while it has not left its link, the time it reaches the
    link (a lower bound), then the time its last byte leaves it.
    """

    seq: int
    key_seq: int
    key: str
    out_key: str
    payload: bytes
    stream: keys_mod.Stream | None
    t_in_ns: int
    drawn_ns: int
    due_ns: int
    policy: str
    link_in_ns: int = -1

    @property
    def queue_ns(self) -> int | None:
        """Time in the link (waiting plus its own transmission) once it has left it; None without a link."""
        return None if self.link_in_ns < 0 else self.due_ns - self.link_in_ns


@dataclass
class Counters:
    received: int = 0
    forwarded: int = 0
    lost: int = 0
    overflow: int = 0
    ignored: int = 0
    lost_by_policy: dict[str, int] = field(default_factory=dict)
    received_by_policy: dict[str, int] = field(default_factory=dict)
    #: dropped at a link's queue limit (drop-tail)
    link_dropped: int = 0
    link_dropped_by_policy: dict[str, int] = field(default_factory=dict)


@dataclass
class LinkStatus:
    """One link now: ``name`` (up/down), ``spec`` (its description), samples
    ``held`` and ``backlog_bytes`` in it, ``oldest_ms`` (how long the oldest of
    them has been in it, -1: empty), totals ``departed``, ``bytes_out``,
    ``dropped``."""

    name: str
    spec: str
    held: int
    backlog_bytes: int
    oldest_ms: float
    departed: int
    bytes_out: int
    dropped: int


class _Link:
    """One direction's `Bottleneck` and the items in it, keyed by its ids."""

    __slots__ = ("name", "bn", "items", "t_ns", "next_ns")

    def __init__(self, name: str, spec: LinkSpec, epoch_ns: int) -> None:
        self.name = name
        self.bn = Bottleneck(spec, epoch_ns)
        self.items: dict[int, Item] = {}
        self.t_ns = epoch_ns  # latest admission or pop time: admissions are never earlier
        self.next_ns: int | None = None  # the bottleneck's next departure if nothing more arrives


class Scheduler:
    """Holds delayed samples: a heap of those due (ordered by due time, then
    arrival), a heap of those on their way to a link (by the time they reach
    it), and the links (see the module docstring).

    ``from_prefix``/``to_prefix``: the key spaces bridged. ``max_queue``:
    samples held at most. ``epoch_ns``: the time of a capacity trace's 0 ms
    (None: the first sample's arrival). Not thread-safe: the shell holds one
    lock around it.
    """

    def __init__(self, policies: dict[str, Policy], from_prefix: str, to_prefix: str, max_queue: int = 100_000,
                 epoch_ns: int | None = None) -> None:
        self.policies = policies
        self.from_prefix, self.to_prefix = from_prefix, to_prefix
        self.max_queue = max_queue
        self.heap: list[tuple[int, int, Item]] = []
        self.staged: list[tuple[int, int, Item]] = []
        self.seq = 0
        self.key_seq: dict[str, int] = {}
        self.last_due: dict[str, int] = {}
        self._routes: dict[str, tuple[str, str, keys_mod.Stream | None]] = {}
        self._admits: dict[str, tuple[str, Policy, str, keys_mod.Stream | None]] = {}  # route() and its policy
        self.count = Counters()
        self.link_specs: dict[str, LinkSpec] = {}
        for name, pol in policies.items():
            d = name.split("/")[0]
            if pol.link is None:
                continue
            other = self.link_specs.setdefault(d, pol.link)
            if other != pol.link:
                raise PolicyError(f"the {d} policies name two different links ({other.describe()}; "
                                  f"{pol.link.describe()}): a direction has one link")
        self.links: dict[str, _Link] = {}  # by direction, made at the epoch
        self.epoch_ns = epoch_ns
        if epoch_ns is not None:
            self._start(epoch_ns)

    def _start(self, epoch_ns: int) -> None:
        self.epoch_ns = int(epoch_ns)
        for d, spec in self.link_specs.items():
            self.links[d] = _Link(LINK_OF_DIRECTION[d], spec, self.epoch_ns)

    def route(self, key: str) -> tuple[str, str, keys_mod.Stream | None]:
        """(policy name, output key, stream QoS) of an input key (cached)."""
        r = self._routes.get(key)
        if r is None:
            d, c = classify(key)
            out = keys_mod.swap_prefix(key, self.from_prefix, self.to_prefix)
            r = (f"{d}/{c}", out, keys_mod.stream_of(key))
            if len(self._routes) < 10_000:  # bounded: keys are few; a flood of random keys is not cached
                self._routes[key] = r
        return r

    def held(self) -> int:
        """Samples held: due, on their way to a link, or in one."""
        n = len(self.heap) + len(self.staged)
        if self.links:
            n += sum(len(link.items) for link in self.links.values())
        return n

    def admit(self, key: str, payload: bytes, t_in_ns: int) -> Item | None:
        """Take one sample that arrived at ``t_in_ns``; returns the scheduled
        `Item`, or None if it is lost or the queue is full (counted). Behind a
        link the item's ``due_ns`` is, for now, when it reaches the link."""
        r = self._admits.get(key)
        if r is None:
            name, out_key, stream = self.route(key)
            r = (name, self.policies[name], out_key, stream)  # policies change in place (`apply`), never replaced
            if len(self._admits) < 10_000:
                self._admits[key] = r
        name, pol, out_key, stream = r
        c = self.count
        if self.epoch_ns is None:
            self._start(t_in_ns)
        c.received += 1
        rbp = c.received_by_policy
        rbp[name] = rbp.get(name, 0) + 1
        seq = self.seq
        self.seq = seq + 1
        key_seq = self.key_seq
        kseq = key_seq.get(key, 0)
        key_seq[key] = kseq + 1
        drawn = pol.last_drawn_ns = pol.draw_ns()
        loss = pol.loss
        if type(loss) is not NoLoss and loss.lost(pol.loss_rng):  # NoLoss draws nothing: its call is skipped
            c.lost += 1
            c.lost_by_policy[name] = c.lost_by_policy.get(name, 0) + 1
            return None
        heap = self.heap
        if (len(heap) + len(self.staged) if not self.links else self.held()) >= self.max_queue:
            c.overflow += 1
            return None
        due = t_in_ns + drawn
        last_due = self.last_due
        last = last_due.get(out_key, 0)
        if due < last:
            if pol.order == "fifo":
                due = last
        else:
            last_due[out_key] = due
        item = Item(seq, kseq, key, out_key, payload, stream, t_in_ns, drawn, due, name)
        if pol.link is None:
            heapq.heappush(heap, (due, seq, item))
        else:
            item.link_in_ns = due
            heapq.heappush(self.staged, (due, seq, item))
        return item

    def _advance(self, now_ns: int) -> None:
        """Admit to its link every staged sample that has reached it by ``now_ns``
        (in that order), then move what has left each link by then to the due heap."""
        changed: set[str] = set()
        staged = self.staged
        while staged and staged[0][0] <= now_ns:
            it = heapq.heappop(staged)[2]
            d = it.policy.split("/", 1)[0]
            link = self.links[d]
            # Never before the link's own time (a live arrival stamped just before the
            # last pop): the departures already returned stay final.
            t = max(it.link_in_ns, link.t_ns)
            it.link_in_ns = it.due_ns = link.t_ns = t
            i = link.bn.admit(max(1, len(it.payload)), t, KLASS_OF_CLASS[it.policy.split("/", 1)[1]])
            changed.add(d)
            if i is None:
                c = self.count
                c.link_dropped += 1
                c.link_dropped_by_policy[it.policy] = c.link_dropped_by_policy.get(it.policy, 0) + 1
                continue
            link.items[i] = it
        for d, link in self.links.items():
            if d not in changed and (link.next_ns is None or link.next_ns > now_ns):
                link.t_ns = max(link.t_ns, now_ns)
                continue
            for dep in link.bn.pop_departed(now_ns):
                it = link.items.pop(dep.id)
                it.due_ns = dep.t_departure_ns
                heapq.heappush(self.heap, (it.due_ns, it.seq, it))
            link.t_ns = max(link.t_ns, now_ns)
            link.next_ns = link.bn.next_departure_ns()

    def next_due_ns(self) -> int | None:
        """When to call `pop_due` next: the earliest of the next due sample, the
        next one to reach a link and each link's next departure (None: nothing held)."""
        times = [h[0][0] for h in (self.heap, self.staged) if h]
        times += [link.next_ns for link in self.links.values() if link.next_ns is not None]
        return min(times) if times else None

    def idle(self, now_ns: int) -> bool:
        """Whether `pop_due` at ``now_ns`` would return nothing and change nothing: no link to
        advance, and the due heap's head (if any) later than ``now_ns``. A caller that polls
        every period (the simulator's `LinkBus`, three times a period) asks this first."""
        if self.staged or self.links:
            return False
        heap = self.heap
        return not heap or heap[0][0] > now_ns

    def pop_due(self, now_ns: int) -> list[Item]:
        """Every held sample due at or before ``now_ns``, in due order (ties: arrival order)."""
        if self.staged or self.links:
            self._advance(now_ns)
        out = []
        heap = self.heap
        while heap and heap[0][0] <= now_ns:
            out.append(heapq.heappop(heap)[2])
        return out

    def drain(self) -> list[Item]:
        """Everything still held (at shutdown), in due order (behind a link: when it reached it)."""
        rest = [h[2] for h in self.heap] + [h[2] for h in self.staged]
        for link in self.links.values():
            rest += link.items.values()
            link.items = {}
        self.heap, self.staged = [], []
        return sorted(rest, key=lambda it: (it.due_ns, it.seq))

    def describe(self) -> list[str]:
        return [p.describe() for p in self.policies.values()]

    def describe_links(self) -> list[str]:
        """One line per link: ``up (backward): 2 Mbit/s, queue none, FIFO``."""
        return [f"{LINK_OF_DIRECTION[d]} ({d}): {spec.describe()}" for d, spec in self.link_specs.items()]

    def link_status(self, now_ns: int) -> list[LinkStatus]:
        """Each link as it stands (see `LinkStatus`)."""
        out = []
        for link in self.links.values():
            bn, tot = link.bn, link.bn.total
            oldest = bn.oldest_arrival_ns()
            out.append(LinkStatus(link.name, bn.spec.describe(), bn.held(), bn.backlog_bytes(),
                                  -1.0 if oldest is None else max(0.0, (now_ns - oldest) / 1e6),
                                  tot.departed, tot.bytes_out, tot.dropped))
        return out

    def link_summary(self, now_ns: int) -> dict[str, dict]:
        """Per link (``up``/``down``): `Bottleneck.summary` at ``now_ns``."""
        return {link.name: link.bn.summary(now_ns) for link in self.links.values()}

    def apply(self, direction: str, stream: str, delay: str, loss: str, order: str) -> list[str]:
        """Change the models of the matching policies ("" direction/stream: all;
        "" spec: keep). All or nothing: every spec is parsed before anything
        changes. Returns one line per change made. (The links are set at start.)"""
        if direction not in ("", *DIRECTIONS):
            raise PolicyError(f"direction must be 'forward', 'backward' or '' (both), got {direction!r}")
        if stream not in ("", *STREAM_CLASSES):
            raise PolicyError(f"stream must be one of {', '.join(STREAM_CLASSES)} or '' (all), got {stream!r}")
        if order and order not in ORDERS:
            raise PolicyError(f"order must be 'fifo' or 'independent', got {order!r}")
        try:
            if delay:
                parse_delay(delay)
        except DelaySpecError as e:
            raise PolicyError(str(e)) from None
        try:
            if loss:
                parse_loss(loss)
        except LossSpecError as e:
            raise PolicyError(str(e)) from None
        changes = []
        for name, pol in self.policies.items():
            d, c = name.split("/")
            if (direction and d != direction) or (stream and c != stream):
                continue
            before = pol.describe()
            if delay:
                pol.delay = parse_delay(delay)  # a fresh model each: a trace replays from its start per policy
            if loss:
                pol.loss = parse_loss(loss)
            if order:
                pol.order = order
            after = pol.describe()
            if after != before:
                changes.append(f"{before} -> {after.split(' ', 1)[1]}")
        return changes
