"""Operator scripts: a time-ordered list of commands and held rates, played on any clock."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from swarmform.config.models import ScriptStep

FloatArray = NDArray[np.float64]


class ScriptCursor:
    """Walks a script forward in time: which commands fired since last call, which rate holds.

    A step's rate is held until the next step that sets a rate (the operator keeps the
    stick where it is); commands fire once, when their time has come.
    """

    def __init__(self, steps: Sequence[ScriptStep]) -> None:
        self._steps = tuple(steps)
        self._next = 0
        self._rate: FloatArray = np.zeros(5)

    def advance(self, now_s: float) -> list[ScriptStep]:
        fired: list[ScriptStep] = []
        while self._next < len(self._steps) and self._steps[self._next].at_s <= now_s + 1e-9:
            step = self._steps[self._next]
            if step.rate is not None:
                self._rate = np.asarray(step.rate.as_tuple(), dtype=np.float64)
            if step.command is not None:
                fired.append(step)
            self._next += 1
        return fired

    @property
    def rate(self) -> FloatArray:
        return self._rate.copy()

    @property
    def finished(self) -> bool:
        return self._next >= len(self._steps)
