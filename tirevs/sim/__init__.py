"""The plant simulator: the paper's truck on one or many wheels (:mod:`.plant`), scenarios
(:mod:`.scenario`), the quarter car sampled as in the paper (:mod:`.simulator`), the truck's
bus traffic (:mod:`.traffic`, :mod:`.encoders`, :mod:`.background`), sending it
(:mod:`.sender`), its ground truth (:mod:`.truth`), a whole drive (:mod:`.run`), the demo;
every tire of a real truck described by a truck file (:mod:`.vehicle`, :mod:`.vehicle_plant`,
:mod:`.vehicle_encoders`, :mod:`.vehicle_traffic`)."""

from tirevs.sim.background import BACKGROUND, BackgroundMessage
from tirevs.sim.plant import max_stable_step_s
from tirevs.sim.run import SimulationSummary, run_simulation
from tirevs.sim.scenario import (
    DEFAULT_STEP_S,
    PAPER_SCENARIO,
    PressureEvent,
    Scenario,
    TireEvent,
    bus_scenario,
    load_scenario,
)
from tirevs.sim.sender import Frame, SendStats, send_to_bus
from tirevs.sim.simulator import SimResult, simulate
from tirevs.sim.traffic import BusSimulator
from tirevs.sim.truth import (
    TIRE_TRUTH_COLUMNS,
    TRUTH_COLUMNS,
    TireTruthCsvWriter,
    TireTruthRow,
    TruthCsvWriter,
    TruthRow,
    write_truth_csv,
)
from tirevs.sim.vehicle import TRUCKS_DIR, VehicleLayout, VehicleSpec, load_vehicle
from tirevs.sim.vehicle_traffic import VehicleSimulator

__all__ = [
    "BACKGROUND",
    "DEFAULT_STEP_S",
    "PAPER_SCENARIO",
    "TIRE_TRUTH_COLUMNS",
    "TRUCKS_DIR",
    "TRUTH_COLUMNS",
    "BackgroundMessage",
    "BusSimulator",
    "Frame",
    "PressureEvent",
    "Scenario",
    "SendStats",
    "SimResult",
    "SimulationSummary",
    "TireEvent",
    "TireTruthCsvWriter",
    "TireTruthRow",
    "TruthCsvWriter",
    "TruthRow",
    "VehicleLayout",
    "VehicleSimulator",
    "VehicleSpec",
    "bus_scenario",
    "load_scenario",
    "load_vehicle",
    "max_stable_step_s",
    "run_simulation",
    "send_to_bus",
    "simulate",
    "write_truth_csv",
]
