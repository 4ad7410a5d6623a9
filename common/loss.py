"""Packet loss models, shared by the simulator and netem.

A model decides, packet by packet, whether a packet is lost, with draws from a
seeded ``numpy.random.Generator`` (one uniform draw per decision, so a run is
repeatable under its seed). Probabilities are fractions in [0, 1]; a spec may
also give them in percent with a trailing ``%``.

Spec grammar (one grammar for every command)::

    none                          no loss
    bernoulli:P                   each packet lost independently with probability P
    ge:p=..,r=..[,k=..][,h=..]    Gilbert–Elliott two-state Markov chain

Gilbert–Elliott (Gilbert 1960, Elliott 1963; the parameter names of Linux
netem's ``loss gemodel p r 1-h 1-k``): the chain moves good -> bad with
probability ``p`` and bad -> good with probability ``r`` per packet; a packet is
delivered with probability ``k`` in the good state (default 1) and ``h`` in the
bad state (default 0, every packet lost). Stationary share of the bad state
p / (p + r), mean burst length 1 / r packets, mean loss
(r (1 - k) + p (1 - h)) / (p + r). The chain starts in the good state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np


class LossSpecError(ValueError):
    """A loss spec that cannot be parsed; the message names the spec and what was expected."""


@dataclass
class NoLoss:
    def lost(self, rng: np.random.Generator) -> bool:
        return False

    def mean_loss(self) -> float:
        return 0.0

    def spec(self) -> str:
        return "none"


@dataclass
class BernoulliLoss:
    """Independent loss with probability ``p`` per packet."""

    p: float

    def lost(self, rng: np.random.Generator) -> bool:
        return rng.random() < self.p

    def mean_loss(self) -> float:
        return self.p

    def spec(self) -> str:
        return f"bernoulli:{self.p:g}"


@dataclass
class GilbertElliottLoss:
    """Bursty loss: a two-state Markov chain (see the module docstring for the parameters)."""

    p: float
    r: float
    k: float = 1.0
    h: float = 0.0
    bad: bool = field(default=False, repr=False)

    def lost(self, rng: np.random.Generator) -> bool:
        # Transition first, then decide the packet in the new state: the first
        # packet of a run can already fall into a burst.
        if self.bad:
            if rng.random() < self.r:
                self.bad = False
        elif rng.random() < self.p:
            self.bad = True
        deliver = self.h if self.bad else self.k
        if deliver >= 1.0:
            return False
        if deliver <= 0.0:
            return True
        return rng.random() >= deliver

    def mean_loss(self) -> float:
        if self.p + self.r == 0.0:
            return 1.0 - self.k  # never leaves the good state
        return (self.r * (1.0 - self.k) + self.p * (1.0 - self.h)) / (self.p + self.r)

    def mean_burst(self) -> float:
        """Mean sojourn in the bad state [packets]."""
        return math.inf if self.r == 0 else 1.0 / self.r

    def spec(self) -> str:
        s = f"ge:p={self.p:g},r={self.r:g}"
        if self.k != 1.0:
            s += f",k={self.k:g}"
        if self.h != 0.0:
            s += f",h={self.h:g}"
        return s


LossModel = NoLoss | BernoulliLoss | GilbertElliottLoss


def new_loss(model: "str | LossModel") -> LossModel:
    """A fresh model (its own chain state, starting good) from a spec or a model's parameters."""
    if isinstance(model, str):
        return parse_loss(model)
    if isinstance(model, GilbertElliottLoss):
        return GilbertElliottLoss(model.p, model.r, model.k, model.h)
    return replace(model)


def _prob(spec: str, name: str, text: str) -> float:
    t = text.strip()
    scale = 1.0
    if t.endswith("%"):
        t, scale = t[:-1].strip(), 0.01
    try:
        v = float(t) * scale
    except ValueError:
        raise LossSpecError(f"loss spec {spec!r}: {name} must be a probability (0.05 or 5%), got {text!r}") from None
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise LossSpecError(f"loss spec {spec!r}: {name} must be in [0, 1] (or 0%..100%), got {text!r}")
    return v


def parse_loss(spec: str) -> LossModel:
    """Parse a loss spec (see the module docstring) into a fresh model (its own chain state)."""
    if not isinstance(spec, str) or not spec.strip():
        raise LossSpecError(f"loss spec must be a non-empty string like 'none', 'bernoulli:0.05' or 'ge:p=0.02,r=0.25', got {spec!r}")
    s = spec.strip()
    kind, _, rest = s.partition(":")
    kind = kind.strip().lower()
    if kind == "none":
        if rest:
            raise LossSpecError(f"loss spec {s!r}: 'none' takes no parameters")
        return NoLoss()
    if kind == "bernoulli":
        if not rest:
            raise LossSpecError(f"loss spec {s!r}: expected bernoulli:P with P a probability (0.05 or 5%)")
        return BernoulliLoss(_prob(s, "P", rest))
    if kind in ("ge", "gilbert-elliott"):
        params: dict[str, float] = {}
        for part in rest.split(",") if rest else []:
            key, eq, val = part.partition("=")
            key = key.strip().lower()
            if not eq or key not in ("p", "r", "k", "h"):
                raise LossSpecError(f"loss spec {s!r}: expected p=..,r=..[,k=..][,h=..], got {part!r}")
            if key in params:
                raise LossSpecError(f"loss spec {s!r}: {key} given twice")
            params[key] = _prob(s, key, val)
        missing = {"p", "r"} - params.keys()
        if missing:
            raise LossSpecError(f"loss spec {s!r}: missing {', '.join(sorted(missing))} (p: good->bad, r: bad->good)")
        return GilbertElliottLoss(params["p"], params["r"], params.get("k", 1.0), params.get("h", 0.0))
    raise LossSpecError(
        f"loss spec {s!r}: unknown kind {kind!r}; expected none, bernoulli:P or ge:p=..,r=..[,k=..][,h=..]"
    )
