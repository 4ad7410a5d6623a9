"""A single-layer Gaussian radial-basis-function network (the paper's equ:rbfn1).

    h_j(z) = exp(-||z - c_j||² / b_j²),     f = Wᵀ h(z)

Centers lie on a uniform grid over an operating box. Widths follow the
neighbour-overlap rule b = d_eff / sqrt(ln(1/ρ)) with ρ = 0.5 (§II-C): each basis
function is exactly ρ at the adjacent center. When the grid spacing differs per
input dimension, the rule is applied per dimension (an axis-aligned Gaussian,
``exp(-Σ_d (z_d - c_d)² / b_d²)``), so the ρ property holds along every axis.

The grid is configuration (size and box), fixed across experiments. Weights are
not held here: they are part of the controller's explicit state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class GridSpec:
    """Operating box and grid size of one network.

    lo, hi: per-dimension box bounds (same units as the input z).
    n: per-dimension number of centers (>= 2). rho: overlap value at the
    nearest neighbour, in (0, 1).
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    n: tuple[int, ...]
    rho: float = 0.5

    def __post_init__(self) -> None:
        if not (len(self.lo) == len(self.hi) == len(self.n)) or not self.lo:
            raise ValueError("GridSpec lo, hi and n must have the same non-zero length")
        for d, (a, b, k) in enumerate(zip(self.lo, self.hi, self.n)):
            if not (math.isfinite(a) and math.isfinite(b) and b > a):
                raise ValueError(f"GridSpec dimension {d}: need finite lo < hi, got {a!r}, {b!r}")
            if int(k) != k or k < 2:
                raise ValueError(f"GridSpec dimension {d}: need n >= 2 centers, got {k!r}")
        if not (0.0 < self.rho < 1.0):
            raise ValueError(f"GridSpec rho must be in (0, 1), got {self.rho!r}")


class RBFGrid:
    """Gaussian basis on a uniform grid; ``activations(z)`` returns h(z) (a view into a reused buffer)."""

    __slots__ = ("spec", "centers", "widths", "inv_b2", "size", "_z", "_d", "_h", "_neg_inv_b2", "lo", "hi", "levels")

    def __init__(self, spec: GridSpec) -> None:
        self.spec = spec
        levels = [np.linspace(a, b, int(k)) for a, b, k in zip(spec.lo, spec.hi, spec.n)]
        self.levels = tuple(levels)  # per dimension; the centers are their tensor product, the last dimension fastest
        mesh = np.meshgrid(*levels, indexing="ij")
        self.centers = np.stack([m.ravel() for m in mesh], axis=1)  # (size, dim)
        spacing = np.array([(b - a) / (int(k) - 1) for a, b, k in zip(spec.lo, spec.hi, spec.n)])
        self.widths = spacing / math.sqrt(math.log(1.0 / spec.rho))  # b_d = d_eff / sqrt(ln 1/ρ)
        self.inv_b2 = 1.0 / self.widths**2
        self.size = self.centers.shape[0]
        self._z = np.empty(len(spec.n))
        self._d = np.empty_like(self.centers)
        self._h = np.empty(self.size)
        self._neg_inv_b2 = -self.inv_b2
        self.lo = tuple(float(a) for a in spec.lo)
        self.hi = tuple(float(b) for b in spec.hi)

    @property
    def dim(self) -> int:
        return self.centers.shape[1]

    def clip(self, z) -> tuple[float, ...]:
        """z clipped to the operating box (the controllers inline the same for speed)."""
        return tuple(lo if v < lo else (hi if v > hi else v) for v, lo, hi in zip(z, self.lo, self.hi))

    def activations(self, z) -> np.ndarray:
        """h(z), shape (size,). The returned array is overwritten by the next call."""
        self._z[:] = z
        d = np.subtract(self.centers, self._z, out=self._d)
        np.multiply(d, d, out=d)
        h = np.dot(d, self._neg_inv_b2, out=self._h)
        return np.exp(h, out=h)
