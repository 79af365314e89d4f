"""The autopilot's motor commands as the rotors feel them: what ``ours`` predicts a rotor's speed from."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence


class CommandModel:
    """The autopilot's motor commands as the rotors feel them: each command's steady speed (up to a
    scale: ``command^exponent``, held until the next command) passed through the motor's first-order
    lag, so the relative speed change a command causes can be predicted at any time, including the
    link's blind span after the newest command (held)."""

    KEEP_S = 1.0  # commands further back than any horizon + lag needs

    def __init__(self) -> None:
        # (t_s, filter state at t_s, steady speed proxy held from t_s)
        self._knots: deque[tuple[float, tuple[float, ...], tuple[float, ...]]] = deque()
        self.samples = 0

    @property
    def newest_t_s(self) -> float:
        """The newest command's time (-inf before the first)."""
        return self._knots[-1][0] if self._knots else -math.inf

    def add(self, t_s: float, steady: Sequence[float], tau_s: float) -> bool:
        """False for a command older than the newest kept (the link reordered it): the held one stands."""
        u = tuple(steady)
        if self._knots and t_s <= self._knots[-1][0]:
            return False
        state = self.filtered(t_s, tau_s) or u
        self._knots.append((t_s, state, u))
        self.samples += 1
        while len(self._knots) > 2 and self._knots[1][0] < t_s - self.KEEP_S:
            self._knots.popleft()
        return True

    def filtered(self, t_s: float, tau_s: float) -> tuple[float, ...] | None:
        """The lagged command at ``t_s`` (None before the first command kept)."""
        knots = self._knots
        if not knots or t_s < knots[0][0]:
            return None
        k = len(knots) - 1
        while knots[k][0] > t_s:
            k -= 1
        t_k, y_k, u_k = knots[k]
        a = math.exp(-(t_s - t_k) / tau_s)
        return tuple(u + (y - u) * a for y, u in zip(y_k, u_k, strict=True))
