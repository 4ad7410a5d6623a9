"""One-way network delay models, shared by the simulator and netem.

A model draws one delay per packet from a seeded ``numpy.random.Generator`` and
never returns a negative delay. All draws are in **seconds**; specs are in ms.

Spec grammar (one grammar for every command)::

    const:MS                      constant delay
    gev                           the default 4G-like GEV (median ≈ 60 ms)
    gev:xi=..,mu=..,sigma=..      generalized extreme value, parameters in ms
    uniform:LO,HI                 uniform on [LO, HI] ms
    trace:FILE[,resample]         a CSV of measured one-way delays in ms (a column
                                  named delay_ms, or the first numeric column),
                                  replayed in order (cycling), or resampled

GEV convention: ξ is the usual shape (ξ > 0 heavy right tail, Fréchet type), with
CDF F(x) = exp(-(1 + ξ (x - μ)/σ)^(-1/ξ)). scipy's ``genextreme`` uses c = -ξ.
Median: μ + σ ((ln 2)^(-ξ) - 1) / ξ.

The default 4G model: ξ = 0.1, σ = 8 ms, μ = 57 ms gives a median of 60.0 ms
(the paper's nominal forward delay, after Prakash et al. 2022) and a 99th
percentile of about 104 ms.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DEFAULT_GEV = (0.1, 57.0, 8.0)  # xi, mu [ms], sigma [ms]


class DelaySpecError(ValueError):
    """A delay spec that cannot be parsed; the message names the spec and what was expected."""


def gev_median(xi: float, mu: float, sigma: float) -> float:
    """Closed-form median of a GEV(ξ, μ, σ)."""
    if xi == 0.0:
        return mu - sigma * math.log(math.log(2.0))
    return mu + sigma * (math.log(2.0) ** (-xi) - 1.0) / xi


def gev_quantile(p: float, xi: float, mu: float, sigma: float) -> float:
    """Inverse CDF of a GEV(ξ, μ, σ) at probability p."""
    y = -math.log(p)
    if xi == 0.0:
        return mu - sigma * math.log(y)
    return mu + sigma * (y ** (-xi) - 1.0) / xi


@dataclass
class ConstantDelay:
    ms: float

    def sample(self, rng: np.random.Generator) -> float:
        return self.ms / 1000.0

    def sample_many(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return np.full(n, self.ms / 1000.0)

    def median_ms(self) -> float:
        return self.ms

    def spec(self) -> str:
        return f"const:{self.ms:g}"


@dataclass
class GevDelay:
    """GEV(ξ, μ, σ) in ms, clipped at zero (the clip has probability < 1e-9 for the default)."""

    xi: float
    mu: float
    sigma: float

    def sample(self, rng: np.random.Generator) -> float:
        # Inverse-transform sampling: one uniform draw per packet, deterministic under the seed.
        return self.from_uniform(rng.random())

    def from_uniform(self, u: float) -> float:
        """The draw [s] for a uniform ``u`` in [0, 1) (`sample` is this of ``rng.random()``)."""
        u = 1e-300 if u < 1e-300 else (1.0 - 1e-16 if u > 1.0 - 1e-16 else u)
        xi = self.xi
        y = -math.log(u)
        x = self.mu - self.sigma * math.log(y) if xi == 0.0 else self.mu + self.sigma * (y ** (-xi) - 1.0) / xi
        return (x if x > 0.0 else 0.0) / 1000.0

    def block_ns(self, us: list[float]) -> list[int]:
        """``round(from_uniform(u) * 1e9)`` [ns] of each ``u``, the same operations in the same
        order written out in one loop (netem draws its delays a block at a time: one call a
        block, not two a packet; ``tests/test_netem_core.py`` holds the two equal)."""
        xi, mu, sigma, log = self.xi, self.mu, self.sigma, math.log
        out = []
        for u in us:
            u = 1e-300 if u < 1e-300 else (1.0 - 1e-16 if u > 1.0 - 1e-16 else u)
            y = -log(u)
            x = mu - sigma * log(y) if xi == 0.0 else mu + sigma * (y ** (-xi) - 1.0) / xi
            out.append(round((x if x > 0.0 else 0.0) / 1000.0 * 1e9))
        return out

    def sample_many(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n draws at once: the same uniforms, in the same order, as n calls of ``sample``."""
        u = np.clip(rng.random(n), 1e-300, 1.0 - 1e-16)
        y = -np.log(u)
        if self.xi == 0.0:
            x = self.mu - self.sigma * np.log(y)
        else:
            x = self.mu + self.sigma * (y ** (-self.xi) - 1.0) / self.xi
        return np.maximum(x, 0.0) / 1000.0

    def median_ms(self) -> float:
        return gev_median(self.xi, self.mu, self.sigma)

    def scipy(self):
        """The equivalent frozen scipy distribution (in ms): genextreme(c=-ξ, loc=μ, scale=σ)."""
        from scipy.stats import genextreme

        return genextreme(c=-self.xi, loc=self.mu, scale=self.sigma)

    def spec(self) -> str:
        return f"gev:xi={self.xi:g},mu={self.mu:g},sigma={self.sigma:g}"

    @classmethod
    def with_median(cls, median_ms: float, xi: float = DEFAULT_GEV[0], sigma: float = DEFAULT_GEV[2]) -> "GevDelay":
        """The default GEV shape and scale, shifted so its median is ``median_ms``."""
        return cls(xi, median_ms - (gev_median(xi, 0.0, sigma)), sigma)


@dataclass
class UniformDelay:
    lo: float
    hi: float

    def sample(self, rng: np.random.Generator) -> float:
        return self.from_uniform(rng.random())

    def from_uniform(self, u: float) -> float:
        """The draw [s] for a uniform ``u`` in [0, 1)."""
        return (self.lo + (self.hi - self.lo) * u) / 1000.0

    def block_ns(self, us: list[float]) -> list[int]:
        """``round(from_uniform(u) * 1e9)`` [ns] of each ``u`` (see `GevDelay.block_ns`)."""
        lo, span = self.lo, self.hi - self.lo
        return [round((lo + span * u) / 1000.0 * 1e9) for u in us]

    def sample_many(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return (self.lo + (self.hi - self.lo) * rng.random(n)) / 1000.0

    def median_ms(self) -> float:
        return 0.5 * (self.lo + self.hi)

    def spec(self) -> str:
        return f"uniform:{self.lo:g},{self.hi:g}"


@dataclass
class TraceDelay:
    """Replays measured delays (ms) in order, cycling; or resamples them with the generator."""

    values_ms: np.ndarray
    resample: bool = False
    path: str = ""
    _i: int = field(default=0, repr=False)

    def sample(self, rng: np.random.Generator) -> float:
        if self.resample:
            v = self.values_ms[int(rng.integers(len(self.values_ms)))]
        else:
            v = self.values_ms[self._i % len(self.values_ms)]
            self._i += 1
        return max(0.0, float(v)) / 1000.0

    def sample_many(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return np.array([self.sample(rng) for _ in range(n)])

    def median_ms(self) -> float:
        return float(np.median(self.values_ms))

    def spec(self) -> str:
        return f"trace:{self.path}" + (",resample" if self.resample else "")


DelayModel = ConstantDelay | GevDelay | UniformDelay | TraceDelay


def read_trace(path: str | Path) -> np.ndarray:
    """Read one-way delays [ms] from a CSV: the column ``delay_ms`` if present, else the first numeric column."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise DelaySpecError(f"trace file {str(p)!r}: {e.strerror or e}") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise DelaySpecError(f"trace file {str(p)!r} is empty")
    col = 0
    start = 0
    header = [h.strip() for h in rows[0]]
    try:
        float(header[0])
    except (ValueError, IndexError):
        start = 1
        col = header.index("delay_ms") if "delay_ms" in header else 0
    values = []
    for lineno, row in enumerate(rows[start:], start=start + 1):
        if not row or not "".join(row).strip():
            continue
        try:
            v = float(row[col])
        except (ValueError, IndexError):
            raise DelaySpecError(f"trace file {str(p)!r} line {lineno}: expected a number in column {col}, got {row!r}") from None
        if not math.isfinite(v) or v < 0:
            raise DelaySpecError(f"trace file {str(p)!r} line {lineno}: delay must be finite and >= 0 ms, got {v!r}")
        values.append(v)
    if not values:
        raise DelaySpecError(f"trace file {str(p)!r} has no delay values")
    return np.asarray(values, dtype=float)


def _num(spec: str, name: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise DelaySpecError(f"delay spec {spec!r}: {name} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise DelaySpecError(f"delay spec {spec!r}: {name} must be finite, got {text!r}")
    return v


def parse_delay(spec: str) -> DelayModel:
    """Parse a delay spec (see the module docstring) into a model."""
    if not isinstance(spec, str) or not spec.strip():
        raise DelaySpecError(f"delay spec must be a non-empty string like 'const:60' or 'gev', got {spec!r}")
    s = spec.strip()
    kind, _, rest = s.partition(":")
    kind = kind.lower()
    if kind == "const":
        ms = _num(s, "MS", rest)
        if ms < 0:
            raise DelaySpecError(f"delay spec {s!r}: a delay cannot be negative")
        return ConstantDelay(ms)
    if kind == "gev":
        if not rest:
            return GevDelay(*DEFAULT_GEV)
        params = {}
        for part in rest.split(","):
            key, eq, val = part.partition("=")
            key = key.strip().lower()
            if not eq or key not in ("xi", "mu", "sigma"):
                raise DelaySpecError(f"delay spec {s!r}: expected xi=..,mu=..,sigma=.. (ms), got {part!r}")
            if key in params:
                raise DelaySpecError(f"delay spec {s!r}: {key} given twice")
            params[key] = _num(s, key, val)
        missing = {"xi", "mu", "sigma"} - params.keys()
        if missing:
            raise DelaySpecError(f"delay spec {s!r}: missing {', '.join(sorted(missing))}")
        if params["sigma"] <= 0:
            raise DelaySpecError(f"delay spec {s!r}: sigma must be > 0")
        return GevDelay(params["xi"], params["mu"], params["sigma"])
    if kind == "uniform":
        parts = rest.split(",")
        if len(parts) != 2:
            raise DelaySpecError(f"delay spec {s!r}: expected uniform:LO,HI in ms")
        lo, hi = _num(s, "LO", parts[0]), _num(s, "HI", parts[1])
        if not (0 <= lo <= hi):
            raise DelaySpecError(f"delay spec {s!r}: need 0 <= LO <= HI")
        return UniformDelay(lo, hi)
    if kind == "trace":
        path, _, opt = rest.partition(",")
        if not path:
            raise DelaySpecError(f"delay spec {s!r}: expected trace:FILE")
        if opt and opt.strip() not in ("resample", "inorder"):
            raise DelaySpecError(f"delay spec {s!r}: trace option must be 'resample' or 'inorder', got {opt!r}")
        return TraceDelay(read_trace(path), resample=opt.strip() == "resample", path=path)
    raise DelaySpecError(
        f"delay spec {s!r}: unknown kind {kind!r}; expected const:MS, gev, gev:xi=..,mu=..,sigma=.., uniform:LO,HI or trace:FILE"
    )
