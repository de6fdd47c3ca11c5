"""Formation-level repulsion: every copy applies the rate consensus would converge to."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import swarmform.core as core
from swarmform.core.apf import repulsion, repulsion_all
from swarmform.core.transform import _jacobian_entries, _pinv_entries


@settings(max_examples=60, deadline=None)
@given(
    phi=st.floats(-3.0, 3.0),
    sx=st.floats(1.0, 12.0),
    sy=st.floats(1.0, 12.0),
    tx=st.floats(-5.0, 5.0),
    ty=st.floats(0.0, 30.0),
    n=st.integers(2, 9),
    seed=st.integers(0, 10_000),
)
def test_formation_repulsion_is_the_mean_of_the_individual_rates(
    phi: float, sx: float, sy: float, tx: float, ty: float, n: int, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    base = core.make_shape("grid", n)
    eta = np.array([phi, sx, sy, tx, ty])
    obstacles = np.column_stack(
        [rng.uniform(-15, 15, 5), rng.uniform(0, 40, 5), rng.uniform(0.3, 1.5, 5)]
    )
    inflation = rng.uniform(0.5, 2.0, n)
    participants = rng.random(n) < 0.8
    participants[0] = True
    expected = np.zeros(5)
    for k in range(n):
        if not participants[k]:
            continue
        q = core.vrb_position(eta, base[k])
        vx, vy, _ = repulsion(float(q[0]), float(q[1]), obstacles, float(inflation[k]), 5.0, 100.0)
        pinv = np.array(_pinv_entries(_jacobian_entries(phi, sx, sy, *map(float, base[k]))))
        expected += pinv @ np.array([vx, vy])
    expected /= participants.sum()
    got = repulsion_all(eta, base, obstacles, inflation, 5.0, 100.0, participants)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    assert np.all(np.isfinite(got))


def test_no_obstacles_no_repulsion() -> None:
    base = core.make_shape("line", 3)
    got = repulsion_all(
        np.array([0.0, 1.0, 1.0, 0.0, 0.0]),
        base,
        np.zeros((0, 3)),
        np.ones(3),
        5.0,
        100.0,
        np.ones(3, dtype=bool),
    )
    assert np.array_equal(got, np.zeros(5))
