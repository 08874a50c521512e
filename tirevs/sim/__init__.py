"""The plant simulator: the paper's truck on one or many wheels (:mod:`.plant`), scenarios
(:mod:`.scenario`), the quarter car sampled as in the paper (:mod:`.simulator`), the truck's
bus traffic (:mod:`.traffic`, :mod:`.encoders`, :mod:`.background`), sending it
(:mod:`.sender`), its ground truth (:mod:`.truth`), a whole drive (:mod:`.run`), the demo."""

from tirevs.sim.background import BACKGROUND, BackgroundMessage
from tirevs.sim.plant import max_stable_step_s
from tirevs.sim.run import SimulationSummary, run_simulation
from tirevs.sim.scenario import (
    DEFAULT_STEP_S,
    PAPER_SCENARIO,
    PressureEvent,
    Scenario,
    bus_scenario,
    load_scenario,
)
from tirevs.sim.sender import Frame, SendStats, send_to_bus
from tirevs.sim.simulator import SimResult, simulate
from tirevs.sim.traffic import BusSimulator
from tirevs.sim.truth import TRUTH_COLUMNS, TruthCsvWriter, TruthRow, write_truth_csv

__all__ = [
    "BACKGROUND",
    "DEFAULT_STEP_S",
    "PAPER_SCENARIO",
    "TRUTH_COLUMNS",
    "BackgroundMessage",
    "BusSimulator",
    "Frame",
    "PressureEvent",
    "Scenario",
    "SendStats",
    "SimResult",
    "SimulationSummary",
    "TruthCsvWriter",
    "TruthRow",
    "bus_scenario",
    "load_scenario",
    "max_stable_step_s",
    "run_simulation",
    "send_to_bus",
    "simulate",
    "write_truth_csv",
]
