"""Benchmark of one agent's control step (swarmform.core.step) against baselines.

Prints the median microseconds per agent step for N = 4, 16, 64 x {own, all}: the exact
projection (the current step is timed with the separation guard after it, as the planner
runs it, and the true speed limit inside it); what reading the step's diagnostics adds
(the margins and eq. 17 bounds are
evaluated on access; timed interleaved with the plain step); PIQP; the rows the
projection was given out of P (exact pair pruning); the naive baseline (a compact
straightforward numpy version of the paper's step: np.linalg.pinv, np.linalg.eigvalsh per
pair, Python loops over pairs, PIQP projection) measured in the same run, and the ratio
against it.

``--baseline DIR`` also loads ``DIR``'s ``swarmform.core`` (e.g. a worktree of main) into
the same process and times its step on the same inputs, interleaved batch by batch with
the current one; the ``after/before`` column is the median of the paired batch ratios
(robust to the load of a shared machine), and the largest difference of the new eta is
printed to show the two compute the same thing.

The scenario is the interesting one for the projection: a grid formation sitting 2 %
outside its chance constraints while the operator commands a shrink, so the projection
acts every step. If ``swarmform.sim.run_scenario_file`` exists, also the corridor
scenario's real-time factor.

Usage: .venv/bin/python bench/step.py [--quick] [--baseline ../wt-main]
"""

from __future__ import annotations

import argparse
import importlib
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

import swarmform.core as core_now
from swarmform.core import (
    ControllerParams,
    Formation,
    StepInput,
    make_shape,
    step,
    vrb_position,
    xi_from_p_coll,
)
from swarmform.core.guard import AGE, GuardParams, Neighbours, guard_reference

FloatArray = NDArray[np.float64]
REPO = Path(__file__).resolve().parent.parent
STEP_INPUT_FIELDS = (
    "index", "eta", "neighbour_etas", "consensus_mask", "covariances_m2", "eta_rate_cmd",
    "obstacles",
)


def scenario(n: int, seed: int = 1) -> tuple[FloatArray, FloatArray, list[StepInput], float]:
    """A grid of n agents 2 % outside the constraint bound, commanded to shrink."""
    base = make_shape("grid", n)
    radii = np.full(n, 0.4)
    xi = xi_from_p_coll(1.5e-3)
    rng = np.random.default_rng(seed)
    cov = np.empty((n, 2, 2))
    for k in range(n):
        a = rng.uniform(0.01, 0.05, size=2)
        th = rng.uniform(0, math.pi)
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        cov[k] = rot @ np.diag(a) @ rot.T
    # smallest uniform scale that satisfies every pair's bound, times 1.02
    need = 0.0
    for j in range(n):
        for k in range(j + 1, n):
            lam = float(np.linalg.eigvalsh(cov[j] + cov[k]).max())
            d_req = radii[j] + radii[k] + 3.0 + xi * math.sqrt(lam)
            need = max(need, d_req / float(np.linalg.norm(base[k] - base[j])))
    s0 = 1.02 * need
    eta0 = np.array([0.05, s0, s0, 0.0, 0.0])
    etas = eta0 + rng.normal(size=(n, 5)) * 1e-3
    etas[:, 1:3] = s0 * (1.0 + np.abs(rng.normal(size=(n, 2))) * 1e-3)
    obstacles = np.array([[7.0 + s0 * 2, 25.0, 0.5], [-7.0 - s0 * 2, 25.0, 0.5],
                          [0.0, -30.0, 0.5]])
    inputs = [
        StepInput(index=i, eta=etas[i].copy(), neighbour_etas=etas, consensus_mask=np.ones(n, bool),
                  covariances_m2=cov, eta_rate_cmd=np.array([0.0, -0.8, -0.8, 0.0, 1.0]),
                  obstacles=obstacles)
        for i in range(n)
    ]
    return base, radii, inputs, xi


def params_for(n: int, xi: float, constraint_set: str, projection: str,
               core: ModuleType = core_now) -> Any:
    """ControllerParams of ``core`` (the current one or a baseline checkout's)."""
    return core.ControllerParams(
        dt_s=0.1, consensus_gain=min(4.0, 16.0 / n), normalise_consensus=False, v_max_m_s=2.0,
        xi=xi, clearance_m=3.0, obstacle_clearance_m=0.5, rho0_m=5.0, apf_gain=100.0,
        constraint_set=constraint_set, projection=projection,
    )


def load_core(root: Path) -> ModuleType:
    """Import ``root``'s ``swarmform.core`` under the usual names, keep it, and restore the
    current one: both live in this process (each function keeps its own module globals)."""
    def ours() -> dict[str, ModuleType]:
        return {k: m for k, m in sys.modules.items()
                if k == "swarmform" or k.startswith("swarmform.")}

    saved = ours()
    for k in saved:
        del sys.modules[k]
    sys.path.insert(0, str(root))
    try:
        core = importlib.import_module("swarmform.core")
    finally:
        sys.path.remove(str(root))
        for k in ours():
            del sys.modules[k]
        sys.modules.update(saved)
    if not Path(core.__file__ or "").resolve().is_relative_to(root.resolve()):
        raise SystemExit(f"--baseline {root}: imported {core.__file__} instead")
    return core


# ----------------------------------------------------------------------------- naive baseline
def naive_step(base: FloatArray, radii: FloatArray, p: ControllerParams, inp: StepInput
               ) -> tuple[FloatArray, float]:
    """Straightforward numpy version of the paper's step (for the speed comparison only)."""
    import piqp

    i = inp.index
    eta = inp.eta
    phi, sx, sy, tx, ty = eta
    c = base[i]
    R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    S = np.diag([sx, sy])
    J = np.array([
        [-np.sin(phi) * sx * c[0] - np.cos(phi) * sy * c[1], np.cos(phi) * c[0],
         -np.sin(phi) * c[1], 1.0, 0.0],
        [np.cos(phi) * sx * c[0] - np.sin(phi) * sy * c[1], np.sin(phi) * c[0],
         np.cos(phi) * c[1], 0.0, 1.0],
    ])
    Jp = np.linalg.pinv(J)
    q = R @ S @ c + np.array([tx, ty])
    lam_i = np.linalg.eigvalsh(inp.covariances_m2[i]).max()
    v_rep = np.zeros(2)
    best = np.inf
    for o in inp.obstacles:
        rho = np.linalg.norm(q - o[:2]) - (o[2] + radii[i] + p.obstacle_clearance_m
                                           + p.xi * np.sqrt(lam_i))
        if rho < best:
            best = rho
            if rho < p.rho0_m:
                rc = max(rho, 1e-3 * p.rho0_m)
                grad = (q - o[:2]) / np.linalg.norm(q - o[:2])
                v_rep = p.apf_gain * (1 / rc - 1 / p.rho0_m) / rc**2 * grad
            else:
                v_rep = np.zeros(2)
    cons = np.zeros(5)
    for j in range(base.shape[0]):
        if j != i and inp.consensus_mask[j]:
            d = eta - inp.neighbour_etas[j]
            d[0] = (d[0] + np.pi) % (2 * np.pi) - np.pi
            cons += d
    rate = inp.eta_rate_cmd + Jp @ v_rep - p.consensus_gain * cons
    n = base.shape[0]
    pairs = ([(i, j) for j in range(n) if j != i] if p.constraint_set == "own"
             else [(j, k) for j in range(n) for k in range(j + 1, n)])
    s = np.array([sx, sy])
    A, b = [], []
    for j, k in pairs:
        dC = np.diag(base[k] - base[j])
        G = dC.T @ dC
        lam = np.linalg.eigvalsh(inp.covariances_m2[j] + inp.covariances_m2[k]).max()
        gamma = (radii[j] + radii[k] + p.clearance_m + p.xi * np.sqrt(lam)) ** 2
        sb = s * np.sqrt(gamma / (s @ G @ s))
        A.append(G @ sb)
        b.append(gamma)
    A_m = np.array(A)
    b_v = np.array(b)
    target = s + rate[1:3]
    if np.any(A_m @ target < b_v):
        solver = piqp.DenseSolver()
        solver.settings.verbose = False
        solver.setup(P=np.asfortranarray(np.eye(2)), c=-target, G=np.asfortranarray(A_m),
                     h_l=b_v, h_u=np.full(len(b_v), np.inf))
        solver.solve()
        rate[1:3] = solver.result.x - s
    v = np.linalg.norm(J @ rate)
    if v > p.v_max_m_s:
        rate = rate * p.v_max_m_s / v
    eta_new = eta + p.dt_s * rate
    Rn = np.array([[np.cos(eta_new[0]), -np.sin(eta_new[0])],
                   [np.sin(eta_new[0]), np.cos(eta_new[0])]])
    worst = 0.0
    for j, k in pairs:
        delta = Rn @ np.diag(base[k] - base[j]) @ eta_new[1:3]
        dist = np.linalg.norm(delta)
        nrm = delta / dist
        sig = np.sqrt(nrm @ (inp.covariances_m2[j] + inp.covariances_m2[k]) @ nrm)
        worst = max(worst, float(ndtr((radii[j] + radii[k] + p.clearance_m - dist) / sig)))
    return eta_new, worst


# ----------------------------------------------------------------------------- timing
def time_per_call_us(fn: Callable[[int], object], n_agents: int, budget_s: float) -> float:
    """Median over batches of the mean time per call, cycling over all agents."""
    fn(0)  # warm-up (imports, caches)
    batch = max(n_agents, 20)
    samples: list[float] = []
    deadline = time.perf_counter() + budget_s
    while len(samples) < 5 or (time.perf_counter() < deadline and len(samples) < 200):
        t0 = time.perf_counter_ns()
        for k in range(batch):
            fn(k % n_agents)
        samples.append((time.perf_counter_ns() - t0) / batch / 1e3)
    return statistics.median(samples)


def time_paired_us(fn_a: Callable[[int], object], fn_b: Callable[[int], object],
                   n_agents: int, budget_s: float) -> tuple[float, float, float, float]:
    """Batches of a and b alternated: ``(median a, median b, median of b/a per pair,
    median of b - a per pair)``."""
    fn_a(0)
    fn_b(0)
    batch = max(n_agents, 20)
    a_us: list[float] = []
    b_us: list[float] = []
    deadline = time.perf_counter() + budget_s
    while len(a_us) < 7 or (time.perf_counter() < deadline and len(a_us) < 400):
        for fn, out in ((fn_a, a_us), (fn_b, b_us)):
            t0 = time.perf_counter_ns()
            for k in range(batch):
                fn(k % n_agents)
            out.append((time.perf_counter_ns() - t0) / batch / 1e3)
    ratio = statistics.median(b / a for a, b in zip(a_us, b_us, strict=True))
    extra = statistics.median(b - a for a, b in zip(a_us, b_us, strict=True))
    return statistics.median(a_us), statistics.median(b_us), ratio, extra


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter time budget")
    parser.add_argument("--baseline", type=Path, default=None,
                        help="a checkout (e.g. a worktree of main) whose core is timed too")
    args = parser.parse_args()
    budget = 0.3 if args.quick else 1.0
    before = load_core(args.baseline) if args.baseline is not None else None
    print("median us per agent step (projection acting on every agent):")
    head = (f"{'N':>3} {'set':>4} {'exact us':>9} {'diag us':>9} {'piqp us':>9} "
            f"{'rows/P':>9} {'naive us':>9} {'naive/exact':>11}")
    if before is not None:
        head += f" {'before us':>10} {'after/before':>12} {'max|d eta|':>10}"
    print(head)
    for n in (4, 16, 64):
        base, radii, inputs, xi = scenario(n)
        formation = Formation(base, radii)
        for cset in ("own", "all"):
            prm = params_for(n, xi, cset, "exact")
            prm_piqp = params_for(n, xi, cset, "piqp")
            first = step(formation, prm, inputs[0]).diagnostics

            # the guard after the step, as the planner runs it: the node's neighbour table
            # (core.guard layout; references and positions here the slots), one index for
            # the neighbours heard, this tick's ages (one tick), obstacles
            refs = np.array([vrb_position(i.eta, base[i.index]) for i in inputs])
            gparams = GuardParams(0.1, 2.0, 3.0, xi, 0.5)
            others = [np.array([j for j in range(n) if j != k], dtype=np.intp) for k in range(n)]
            cov_all = inputs[0].covariances_m2
            table = Neighbours.of(refs, refs, cov_all, radii, np.zeros(n), np.ones(n, bool)).table
            ages = [0.1] * (n - 1)

            ctx = (others, table, refs, cov_all, radii, ages, gparams)

            def run(k: int, prm: ControllerParams = prm, f: Formation = formation,
                    inp: list[StepInput] = inputs, g: tuple[Any, ...] = ctx) -> object:
                res = step(f, prm, inp[k])
                oth, tb, rf, cv, rd, ag, gp = g
                rows = tb[oth[k]]
                rows[:, AGE] = ag
                return guard_reference(res.reference_m, rf[k], float(rd[k]), cv[k],
                                       Neighbours(rows), gp, inp[k].obstacles)

            def run_diag(k: int, prm: ControllerParams = prm, f: Formation = formation,
                         inp: list[StepInput] = inputs) -> object:
                d = step(f, prm, inp[k]).diagnostics
                return d.margin_m, d.p_coll_upper

            def run_piqp(k: int, prm: ControllerParams = prm_piqp, f: Formation = formation,
                         inp: list[StepInput] = inputs) -> object:
                return step(f, prm, inp[k])

            def run_naive(k: int, prm: ControllerParams = prm, b: FloatArray = base,
                          r: FloatArray = radii, inp: list[StepInput] = inputs) -> object:
                return naive_step(b, r, prm, inp[k])

            t_plain, _, _, t_diag = time_paired_us(run, run_diag, n, budget)
            t_piqp = time_per_call_us(run_piqp, n, budget)
            naive = time_per_call_us(run_naive, n, budget * (0.3 if cset == "all" else 1.0))
            line = ""
            t_exact = t_plain
            if before is not None:
                f_old = before.Formation(base, radii)
                p_old = params_for(n, xi, cset, "exact", before)
                in_old = [before.StepInput(**{k: getattr(i, k) for k in STEP_INPUT_FIELDS})
                          for i in inputs]

                def run_old(k: int, prm: Any = p_old, f: Any = f_old,
                            inp: list[Any] = in_old) -> object:
                    return before.step(f, prm, inp[k])

                t_old, t_exact, ratio, _ = time_paired_us(run_old, run, n, 3.0 * budget)
                diff = max(
                    float(np.max(np.abs(before.step(f_old, p_old, in_old[k]).eta
                                        - step(formation, prm, inputs[k]).eta)))
                    for k in range(n)
                )
                line = f" {t_old:>10.1f} {ratio:>12.2f} {diff:>10.1e}"
            rows = f"{first.rows_projected}/{len(first.pair_index)}"
            print(f"{n:>3} {cset:>4} {t_exact:>9.1f} {t_diag:>9.1f} {t_piqp:>9.1f} {rows:>9} "
                  f"{naive:>9.1f} {naive / t_exact:>11.1f}" + line)
    # projection alone at equal results (the QP each scenario poses to agent 0)
    from swarmform.core.constraints import pair_rows
    from swarmform.core.projection import project_exact_rows, project_piqp_rows

    print("projection only (agent 0's QP, target s + (-0.8, -0.5), every row):")
    for n, cset in ((4, "own"), (16, "all"), (64, "own"), (64, "all")):
        base, radii, inputs, xi = scenario(n)
        ps = Formation(base, radii).pairs(0, cset)
        sx, sy = inputs[0].eta[1:3].tolist()
        normals, beta = pair_rows(ps, inputs[0].covariances_m2, 3.0, xi, None, (sx, sy))
        tx, ty = sx - 0.8, sy - 0.5
        r_e = project_exact_rows(tx, ty, normals, beta)
        r_p = project_piqp_rows(tx, ty, normals, beta)

        def pe(_k: int, nr: FloatArray = normals, be: FloatArray = beta,
               x: float = tx, y: float = ty) -> object:
            return project_exact_rows(x, y, nr, be)

        def pp(_k: int, nr: FloatArray = normals, be: FloatArray = beta,
               x: float = tx, y: float = ty) -> object:
            return project_piqp_rows(x, y, nr, be)

        t_e = time_per_call_us(pe, 1, budget)
        t_p = time_per_call_us(pp, 1, budget)
        diff = float(np.max(np.abs(r_e.scale - r_p.scale)))
        print(f"  N={n:<3} {cset:>4} m={beta.shape[0]:<5} exact {t_e:8.1f} us  piqp {t_p:8.1f} us"
              f"  piqp/exact {t_p / t_e:6.1f}x  |exact - piqp| {diff:.1e}"
              f"  active {int(r_e.active.sum())}  GI iterations {r_e.iterations}")
    try:
        from swarmform.sim import run_scenario_file
    except ImportError:
        print("corridor real-time factor: swarmform.sim.run_scenario_file not available")
        return 0
    path = REPO / "configs" / "scenarios" / "corridor.toml"
    if not path.exists():
        print(f"corridor real-time factor: {path} not found")
        return 0
    t0 = time.perf_counter()
    metrics = run_scenario_file(path)
    wall = time.perf_counter() - t0
    sim_time = float(metrics.get("sim_time_s", float("nan")))
    print(f"corridor real-time factor: {sim_time / wall:.1f} (sim {sim_time:.1f} s "
          f"in {wall:.2f} s wall)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
