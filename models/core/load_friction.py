"""Load-dependent joint friction: Coulomb friction that grows with the torque carried.

A gear's Coulomb friction grows with the load it transmits (harmonic drives, worm and
planetary gears), which a friction dictionary in q̇ alone cannot represent. With the
model's own torque at payload 0 as the load, every polynomial P_aj of axis a is
offset by

    μ_a·|P_a0(x)|·tanh(q̇_a / ε)

(:meth:`LoadFriction.term`, in the axis' normalised torque units): a function of x
alone, so a fault in τ cannot move it. The measured |τ_a| in its place makes the
relation implicit in τ, and its least squares degenerate: with μ_a → 1 the term cancels
τ_a wherever τ_a and q̇_a share a sign (measured on the development arms: μ 0.8–1.5 on
the Panda's first and last axes). μ_a is identified with the polynomials
(the default of ``pwmp fit`` with a URDF; ``--no-load-friction`` turns it off): a first
fit gives P_a0, the second fits the
polynomials and μ_a jointly on the column |P_a0|·tanh(q̇_a/ε)
(:class:`~pwmp.models.fit.payload_range.PayloadRangeFitter`'s ``extra``).
numpy only: the agent applies it per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwmp.models.core.errors import PwmpError

__all__ = ["LOAD_FRICTION_EPS", "LoadFriction", "load_column"]

#: velocity scale ε of the smooth sign tanh(q̇/ε), rad/s (m/s on a prismatic joint)
LOAD_FRICTION_EPS = 0.01


def load_column(load: np.ndarray, qd: np.ndarray, eps: float) -> np.ndarray:
    """|load|·tanh(q̇/ε), elementwise: the regressor column of the module's term."""
    return np.abs(load) * np.tanh(qd / eps)


@dataclass(frozen=True)
class LoadFriction:
    """μ_a per joint of the robot (0 on a joint not modelled) and the scale ε (rad/s)."""

    mu: tuple[float, ...]
    eps: float = LOAD_FRICTION_EPS

    def __post_init__(self):
        mu = np.asarray(self.mu, dtype=float)
        if mu.ndim != 1 or mu.size == 0 or not np.all(np.isfinite(mu)):
            raise PwmpError("load friction: mu must hold one finite value per joint")
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise PwmpError(f"load friction: eps must be positive (got {self.eps})")
        object.__setattr__(self, "mu", tuple(float(v) for v in mu))

    def term(self, p0: np.ndarray, X: np.ndarray, axis: int) -> np.ndarray:
        """μ_a·|P_a0|·tanh(q̇_a/ε) (n,) of 1-based ``axis``: ``p0`` its P_a0 on the rows
        of the physical features ``X`` (q, q̇, q̈)."""
        n = len(self.mu)
        return self.mu[axis - 1] * load_column(p0, X[:, n + axis - 1], self.eps)

    def to_dict(self) -> dict:
        return {"mu": [float(v) for v in self.mu], "eps": float(self.eps)}

    @classmethod
    def from_dict(cls, d: dict) -> LoadFriction:
        try:
            return cls(tuple(float(v) for v in d["mu"]), float(d["eps"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise PwmpError(f"load friction: {exc}") from None
