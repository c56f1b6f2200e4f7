"""Discretisation of linear blocks: the continuous state space (A, B, C, D) of a SISO transfer function
stepped in discrete time with forward Euler (as the paper's Simulink ode1 solver does) or Tustin.

A block owns its state ``x`` and steps as Simulink does with a fixed-step solver: the output is read
from the state *before* the update, ``y_k = C x_k + D u_k``, then ``x_{k+1} = A_d x_k + B_d u_k``.
For Tustin the bilinear map with the standard output correction is used, so that ``y_k`` depends on
``u_k`` through ``D_d``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcbench.validate import check_positive

METHODS = ("euler", "tustin")


def transfer_function_to_state_space(num: list[float], den: list[float]):
    """Controllable canonical form of num(s)/den(s) (proper, den monic after normalisation)."""
    den = np.asarray(den, dtype=float)
    num = np.asarray(num, dtype=float)
    if den[0] == 0:
        raise ValueError("leading denominator coefficient must be non-zero")
    num = num / den[0]
    den = den / den[0]
    n = len(den) - 1
    if len(num) > n + 1:
        raise ValueError("transfer function must be proper")
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    d = num[0]
    # strictly proper part: num - d*den
    b = num[1:] - d * den[1:]
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    if n > 1:
        A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = b.reshape(1, n)
    D = np.array([[d]])
    return A, B, C, D


def discretize(A, B, C, D, dt_s: float, method: str):
    """(A_d, B_d, C_d, D_d) of the continuous system for a fixed step ``dt_s``."""
    check_positive("dt_s", dt_s)
    n = A.shape[0]
    I = np.eye(n)
    if method == "euler":
        return I + A * dt_s, B * dt_s, C, D
    if method == "tustin":
        inv = np.linalg.inv(I - A * dt_s / 2.0)
        Ad = inv @ (I + A * dt_s / 2.0)
        Bd = inv @ B * dt_s
        Cd = C @ inv
        Dd = D + C @ inv @ B * dt_s / 2.0
        return Ad, Bd, Cd, Dd
    raise ValueError(f"unknown discretisation method {method!r}; use one of {METHODS}")


@dataclass
class LinearBlock:
    """A SISO linear block num(s)/den(s) with explicit state, stepped with ``step(dt_s, u)``."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    method: str = "euler"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown discretisation method {self.method!r}; use one of {METHODS}")
        self._A, self._B, self._C, self._D = transfer_function_to_state_space(list(self.num), list(self.den))
        self.x: list[float] = [0.0] * self._A.shape[0]
        self._cached_dt: float | None = None
        self._Ad = self._Bd = self._Cd = self._Dd = None

    def _matrices(self, dt_s: float):
        # Plain Python lists: for the 1st/2nd-order blocks here this is ~10x faster than numpy per step.
        if dt_s != self._cached_dt:
            Ad, Bd, Cd, Dd = discretize(self._A, self._B, self._C, self._D, dt_s, self.method)
            self._Ad, self._Bd = Ad.tolist(), Bd[:, 0].tolist()
            self._Cd, self._Dd = Cd[0].tolist(), float(Dd[0, 0])
            self._cached_dt = dt_s
        return self._Ad, self._Bd, self._Cd, self._Dd

    def step(self, dt_s: float, u: float) -> float:
        """Output for input ``u`` at the current state, then advance the state by ``dt_s``."""
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        Ad, Bd, Cd, Dd = self._matrices(dt_s)
        x = self.x
        n = len(x)
        y = Dd * u
        for i in range(n):
            y += Cd[i] * x[i]
        self.x = [sum(Ad[i][j] * x[j] for j in range(n)) + Bd[i] * u for i in range(n)]
        return y

    def reset(self) -> None:
        self.x = [0.0] * len(self.x)

    @property
    def dc_gain(self) -> float:
        return float(self.num[-1] / self.den[-1]) if self.den[-1] != 0 else math.inf
