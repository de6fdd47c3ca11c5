"""The run trace: what every agent planned, estimated and (in simulation) truly did, over time.

The in-process simulator records one frame per control tick. A monitor on Zenoh sees
agents' states at slightly different times, so it resamples them onto a common time grid
(zero-order hold of each agent's latest state). Both then feed the same `metrics` and
`plots`, which makes in-process and multi-process runs directly comparable.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class TraceArrays(TypedDict):
    """The trace stacked over time: (T,), (T,N,5), (T,N,2), (T,N,2,2), (T,N)."""

    times_s: FloatArray
    etas: FloatArray
    true_m: FloatArray
    estimate_m: FloatArray
    reference_m: FloatArray
    covariance_m2: FloatArray
    projection_acted: BoolArray
    infeasible: BoolArray


TRACE_COLUMNS = (
    "t_s",
    "id",
    "phi",
    "s_x",
    "s_y",
    "t_x",
    "t_y",
    "true_x_m",
    "true_y_m",
    "est_x_m",
    "est_y_m",
    "ref_x_m",
    "ref_y_m",
    "cov_xx_m2",
    "cov_xy_m2",
    "cov_yy_m2",
    "projection_acted",
    "infeasible",
)


@dataclass
class Trace:
    """Frames of an N-agent run; every array's first axis is time."""

    agent_ids: tuple[str, ...]
    times_s: list[float] = field(default_factory=list)
    etas: list[FloatArray] = field(default_factory=list)  # (N,5)
    true_m: list[FloatArray] = field(default_factory=list)  # (N,2), NaN where unknown
    estimate_m: list[FloatArray] = field(default_factory=list)  # (N,2)
    reference_m: list[FloatArray] = field(default_factory=list)  # (N,2)
    covariance_m2: list[FloatArray] = field(default_factory=list)  # (N,2,2)
    projection_acted: list[NDArray[np.bool_]] = field(default_factory=list)  # (N,)
    infeasible: list[NDArray[np.bool_]] = field(default_factory=list)  # (N,)

    def append(
        self,
        t_s: float,
        etas: FloatArray,
        true_m: FloatArray,
        estimate_m: FloatArray,
        reference_m: FloatArray,
        covariance_m2: FloatArray,
        projection_acted: NDArray[np.bool_],
        infeasible: NDArray[np.bool_],
    ) -> None:
        self.times_s.append(float(t_s))
        self.etas.append(np.array(etas, dtype=np.float64))
        self.true_m.append(np.array(true_m, dtype=np.float64))
        self.estimate_m.append(np.array(estimate_m, dtype=np.float64))
        self.reference_m.append(np.array(reference_m, dtype=np.float64))
        self.covariance_m2.append(np.array(covariance_m2, dtype=np.float64))
        self.projection_acted.append(np.array(projection_acted, dtype=bool))
        self.infeasible.append(np.array(infeasible, dtype=bool))

    def __len__(self) -> int:
        return len(self.times_s)

    def arrays(self) -> TraceArrays:
        """The trace as stacked arrays: `etas` (T,N,5), `true_m` (T,N,2), ..."""
        n = len(self.agent_ids)
        if not self.times_s:
            return {
                "times_s": np.zeros(0),
                "etas": np.zeros((0, n, 5)),
                "true_m": np.zeros((0, n, 2)),
                "estimate_m": np.zeros((0, n, 2)),
                "reference_m": np.zeros((0, n, 2)),
                "covariance_m2": np.zeros((0, n, 2, 2)),
                "projection_acted": np.zeros((0, n), dtype=bool),
                "infeasible": np.zeros((0, n), dtype=bool),
            }
        return {
            "times_s": np.asarray(self.times_s),
            "etas": np.stack(self.etas),
            "true_m": np.stack(self.true_m),
            "estimate_m": np.stack(self.estimate_m),
            "reference_m": np.stack(self.reference_m),
            "covariance_m2": np.stack(self.covariance_m2),
            "projection_acted": np.stack(self.projection_acted),
            "infeasible": np.stack(self.infeasible),
        }

    def write_csv(self, path: Path) -> None:
        """One row per agent per frame (t, id, η, true and estimated position, reference, Σ)."""
        with path.open("w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(TRACE_COLUMNS)
            for k, t_s in enumerate(self.times_s):
                for i, agent_id in enumerate(self.agent_ids):
                    eta = self.etas[k][i]
                    cov = self.covariance_m2[k][i]
                    writer.writerow(
                        [
                            f"{t_s:.4f}",
                            agent_id,
                            *(f"{v:.6g}" for v in eta),
                            *(_fmt(v) for v in self.true_m[k][i]),
                            *(f"{v:.6g}" for v in self.estimate_m[k][i]),
                            *(f"{v:.6g}" for v in self.reference_m[k][i]),
                            f"{cov[0, 0]:.6g}",
                            f"{cov[0, 1]:.6g}",
                            f"{cov[1, 1]:.6g}",
                            int(self.projection_acted[k][i]),
                            int(self.infeasible[k][i]),
                        ]
                    )


def _fmt(value: float) -> str:
    return "nan" if math.isnan(value) else f"{value:.6g}"


def read_trace_csv(path: Path) -> Trace:
    """Read back what `Trace.write_csv` wrote (used by tests and `report`)."""
    rows_by_time: dict[float, dict[str, list[str]]] = {}
    ids: list[str] = []
    with path.open(newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        for row in reader:
            t_s = float(row["t_s"])
            if row["id"] not in ids:
                ids.append(row["id"])
            rows_by_time.setdefault(t_s, {})[row["id"]] = [row[c] for c in TRACE_COLUMNS]
    trace = Trace(tuple(ids))
    for t_s in sorted(rows_by_time):
        frame = rows_by_time[t_s]
        if len(frame) != len(ids):
            continue
        values = np.array([[float(v) for v in frame[i][2:]] for i in ids])
        cov = np.stack([np.array([[v[11], v[12]], [v[12], v[13]]]) for v in values])
        trace.append(
            t_s,
            values[:, 0:5],
            values[:, 5:7],
            values[:, 7:9],
            values[:, 9:11],
            cov,
            values[:, 14] > 0.5,
            values[:, 15] > 0.5,
        )
    return trace
