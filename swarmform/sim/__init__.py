"""In-process simulation harness: N agents on a manual clock, faster than real time."""

from swarmform.sim.harness import (
    DirectExchange,
    SimResult,
    StateExchange,
    StateSample,
    run_scenario,
    run_scenario_file,
    write_outputs,
)

__all__ = [
    "DirectExchange",
    "SimResult",
    "StateExchange",
    "StateSample",
    "run_scenario",
    "run_scenario_file",
    "write_outputs",
]
