"""The configuration files as frozen, validated dataclasses: the truck's model parameters
and the service's sections (bus, wheels, estimator, warning, calibration ...).

Read through :mod:`tirevs.yamlload`: unknown keys are rejected and every error names the
file and the dotted key, so that a user sees one line such as
``configs/x.yaml: plant.quarter_car_mass_kg: must be > 0``.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any, Mapping

from tirevs.errors import ConfigError  # noqa: F401  (re-exported)
from tirevs.j1939.address import J1939Name
from tirevs.model import ModelParams
from tirevs.resources import CONFIG_DIR, DBC_DIR
from tirevs.yamlload import (  # noqa: F401  (read_yaml, load_dataclass: re-exported)
    BAD,
    FieldErrors,
    coerce,
    load_dataclass,
    load_fields,
    read_yaml,
    read_yaml_mapping,
    settable_fields,
    unknown_key,
)


def load_model_params(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None,
                      ) -> ModelParams:
    """Model parameters from a YAML file (default: ``configs/paper-truck.yaml``); a file
    read before without overrides and not changed since is not parsed again (an engine
    asks three times; the parameters are frozen)."""
    path = Path(path) if path is not None else CONFIG_DIR / "paper-truck.yaml"
    key = None
    if not overrides:
        try:
            st = path.stat()
            key = (str(path), st.st_mtime_ns, st.st_size)
        except OSError:
            pass  # read_yaml_mapping says what is wrong
        if key in _PARAMS_READ:
            return _PARAMS_READ[key]
    merged = read_yaml_mapping(path, overrides, expected="a mapping of parameters")
    params = load_dataclass(ModelParams, merged, str(path))
    if key is not None:
        _PARAMS_READ[key] = params
    return params


#: the parameters read by load_model_params, by (path, modification time, size)
_PARAMS_READ: dict[tuple[str, int, int], ModelParams] = {}


# ---------------------------------------------------------------------------------------------
# Service configuration (tirevs run / simulate / demo / replay)
# ---------------------------------------------------------------------------------------------

#: the wheel-speed and vehicle-speed signals a config may name, as ``MESSAGE.field`` of the
#: codec's records (tirevs.j1939.codec)
WHEEL_SPEED_SIGNALS = (
    "HRW.front_left_mps", "HRW.front_right_mps", "HRW.rear_left_mps", "HRW.rear_right_mps",
    "EBC2.front_left_mps", "EBC2.front_right_mps", "EBC2.rear_left_mps", "EBC2.rear_right_mps",
    "EBC2.rear2_left_mps", "EBC2.rear2_right_mps",
)
SPEED_REFERENCE_SIGNALS = ("CCVS1.vehicle_speed_mps", "VDS.gnss_speed_mps",
                           "EBC2.front_axle_mps")
#: the input messages whose sender a config may pin (``input_sources``)
#: ``estimator.name`` of the radius estimator on driven wheels (``freeroll`` with the drive slip)
DRIVEN_RADIUS = "radius"
INPUT_MESSAGES = ("HRW", "EBC2", "CCVS1", "VDS", "EEC1", "ETC2")


@dataclasses.dataclass(frozen=True, slots=True)
class BusConfig:
    """python-can bus arguments, over python-can's own configuration and under the command
    line (``-i/-c/-b``, ``--fd``, ``--timing``, ``--bus-kwargs``; see tirevs.daemon.bus).

    A key left out (null) is taken from python-can's configuration (``CAN_INTERFACE``,
    ``CAN_CHANNEL``, ``~/.canrc``, ...); with no interface anywhere, the virtual bus.
    ``kwargs`` are passed to ``can.Bus`` as they are (for example ``{fd: false}``).
    """

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    kwargs: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, slots=True)
class DbcConfig:
    """The DBC files with the input and the output messages (relative to the config), and
    ``context``: the context messages (gating, torque chain); missing file = error, empty =
    none."""

    inputs: tuple[str, ...] = ("../dbc/tirevs-inputs.dbc",)
    outputs: tuple[str, ...] = ("../dbc/tirevs-outputs.dbc",)
    context: tuple[str, ...] = ("../dbc/tirevs-context.dbc",)


@dataclasses.dataclass(frozen=True, slots=True)
class TorqueConfig:
    """The torque chain from EEC1's percent torque to the torque on one driven wheel.

    ``wheel torque = pct / 100 * reference torque * gear ratio (ETC2) * axle_ratio
    * driveline_efficiency / driven_wheels``. ``gear_ratio`` is used while ETC2 gives none
    (null: the wheel torque is unknown until ETC2 arrives). The reference torque is EC1's
    (SPN 544, from the bus) with ``reference_torque_source: bus``, and
    ``engine_reference_torque_nm`` is used until EC1 arrives (null: the wheel torque is
    unknown until then); with ``config`` it is ``engine_reference_torque_nm`` and EC1 is
    ignored (a disagreement is logged).
    """

    engine_reference_torque_nm: float | None = None
    axle_ratio: float = 3.5
    driveline_efficiency: float = 0.95
    driven_wheels: int = 2
    gear_ratio: float | None = None
    reference_torque_source: str = "bus"

    def __post_init__(self) -> None:
        if self.engine_reference_torque_nm is not None and self.engine_reference_torque_nm <= 0:
            raise ValueError("engine_reference_torque_nm must be > 0")
        if self.reference_torque_source not in ("bus", "config"):
            raise ValueError("reference_torque_source must be bus or config")
        if self.reference_torque_source == "config" and self.engine_reference_torque_nm is None:
            raise ValueError("reference_torque_source: config needs engine_reference_torque_nm")
        if self.axle_ratio <= 0:
            raise ValueError("axle_ratio must be > 0")
        if not 0 < self.driveline_efficiency <= 1:
            raise ValueError("driveline_efficiency must be in (0, 1]")
        if self.driven_wheels < 1:
            raise ValueError("driven_wheels must be >= 1")
        if self.gear_ratio is not None and self.gear_ratio <= 0:
            raise ValueError("gear_ratio must be > 0")

    @property
    def pct_to_wheel_nm_per_ratio(self) -> float:
        """Wheel torque [N m] per percent of engine torque and unit of gear ratio, with the
        configured reference torque (nan: none configured)."""
        ref = self.engine_reference_torque_nm
        return self.wheel_nm_per_pct_ratio(ref) if ref is not None else float("nan")

    def wheel_nm_per_pct_ratio(self, reference_torque_nm: float) -> float:
        """Wheel torque [N m] per percent of engine torque and unit of gear ratio for an
        engine reference torque [N m] (EC1's or the configured one)."""
        return (reference_torque_nm / 100.0 * self.axle_ratio
                * self.driveline_efficiency / self.driven_wheels)


@dataclasses.dataclass(frozen=True, slots=True)
class WheelConfig:
    """One monitored wheel.

    ``location`` is the J1939 tire location (SPN 929: high nibble axle from the front, low
    nibble tire from the left); ``speed_signal`` one of ``WHEEL_SPEED_SIGNALS``;
    ``brake_radius_m`` the rolling radius the brake controller uses to turn the wheel's
    rotation into km/h (so ``omega = speed / brake_radius_m``); ``driven`` whether the engine
    torque reaches it (false: a free-rolling wheel, always estimated by ``freeroll``);
    ``reference_pressure_kpa`` the cold reference of the warning (null: the truck's nominal
    pressure, after ``truck_overrides``). ``truck_overrides`` are fields of the truck's
    :class:`~tirevs.model.ModelParams` for this wheel alone (its axle's load as
    ``quarter_car_mass_kg``, ``loaded_radius_m``, ``nominal_pressure_bar``...);
    ``source_address`` the sender of the wheel's speed message (null: the message's one
    sender; a trailer gateway sends EBC2 from another address than the tractor's). ``dual``:
    a twin-tire wheel end, whose ``normal_force_n`` is then one tire's load (the thermal
    model (11) is a tire's; the radius estimator shares the end's torque over its two).
    """

    name: str = "rear-left"
    location: int = 0x10
    speed_signal: str = "HRW.rear_left_mps"
    brake_radius_m: float = 0.48
    driven: bool = True
    reference_pressure_kpa: float | None = None
    truck_overrides: dict = dataclasses.field(default_factory=dict)
    source_address: int | None = None
    dual: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.location <= 0xFA:
            raise ValueError("location must be a J1939 tire location 0-250")
        if self.speed_signal not in WHEEL_SPEED_SIGNALS:
            raise ValueError(f"speed_signal must be one of {', '.join(WHEEL_SPEED_SIGNALS)}")
        if self.brake_radius_m <= 0:
            raise ValueError("brake_radius_m must be > 0")
        if self.reference_pressure_kpa is not None and self.reference_pressure_kpa <= 0:
            raise ValueError("reference_pressure_kpa must be > 0")
        if self.source_address is not None and not 0 <= self.source_address <= 253:
            raise ValueError("source_address must be 0-253")
        _check_truck_overrides(self.truck_overrides)

    def params(self, truck: ModelParams) -> ModelParams:
        """The truck's parameters with this wheel's ``truck_overrides``."""
        return truck.replace(**self.truck_overrides) if self.truck_overrides else truck


def _check_truck_overrides(overrides: Mapping[str, Any]) -> None:
    """Each key a :class:`ModelParams` field, each value of its type (else a ValueError
    naming ``truck_overrides.<key>``; the values' ranges are checked with the truck's)."""
    known = settable_fields(ModelParams)
    hints = typing.get_type_hints(ModelParams)
    for name, value in overrides.items():
        key = f"truck_overrides.{name}"
        if name not in known:
            raise ValueError(f"{key}: {unknown_key(str(name), known)}")
        errors = FieldErrors("")
        if coerce(value, hints[name], errors, key) is BAD:
            raise ValueError(errors.items[0])


@dataclasses.dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """The driven wheels' estimator (``literal``, ``corrected``, ``ekf``: the paper's
    quarter car; or ``radius``: the free wheels' radius estimator with the drive slip from
    the wheel torque, pressure and radius only), gain overrides by name, and the ambient
    temperature it assumes in eq. (11)."""

    name: str = "ekf"
    gains: dict = dataclasses.field(default_factory=dict)
    ambient_temperature_degc: float = 25.0
    #: gain overrides of the free-rolling wheels' estimator (``freeroll``)
    freeroll_gains: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, slots=True)
class OutputConfig:
    """What tirevs sends: its source address, priority, and rates.

    TIRE1 and TIRE2 go out per wheel every ``tire_period_s`` (J1939: 10 s) and at once when
    a warning changes; the full-precision estimate (TIREVS_EST) at ``estimate_rate_hz``.
    With ``address_claim`` the node claims ``source_address`` with ``name`` (J1939-81)
    before it sends anything else, and goes silent if a higher-priority NAME takes it.
    Whatever the estimator does, at most ``max_frames_per_s`` frames are sent (a token
    bucket; null: twice the configured rates, plus room for warnings).
    """

    source_address: int = 0x33
    priority: int = 6
    estimate_rate_hz: float = 10.0
    tire_period_s: float = 10.0
    send_tire2: bool = True
    address_claim: bool = True
    name: J1939Name = J1939Name()
    max_frames_per_s: float | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.source_address <= 253:
            raise ValueError("source_address must be 0-253")
        if not 0 <= self.priority <= 7:
            raise ValueError("priority must be 0-7")
        if self.estimate_rate_hz <= 0 or self.estimate_rate_hz > 100:
            raise ValueError("estimate_rate_hz must be in (0, 100]")
        if self.tire_period_s <= 0:
            raise ValueError("tire_period_s must be > 0")
        if self.max_frames_per_s is not None and self.max_frames_per_s <= 0:
            raise ValueError("max_frames_per_s must be > 0")


@dataclasses.dataclass(frozen=True, slots=True)
class WarningConfig:
    """Under-inflation warning against the reference pressure (UN R141 for heavy vehicles:
    20 % below the reference, or below 150 kPa).

    ``under_fraction`` is the loss at which the warning must be on; it is raised at a loss
    of ``under_fraction - detection_margin_fraction`` so that estimation error cannot delay
    it past that point. It is raised when the loss has stayed past the threshold for
    ``min_duration_s`` and cleared when it has stayed ``hysteresis_fraction`` below the
    threshold for ``min_duration_s``. ``extreme_fraction`` sets the extreme level (same
    margin).
    """

    under_fraction: float = 0.20
    under_absolute_kpa: float = 150.0
    extreme_fraction: float = 0.40
    detection_margin_fraction: float = 0.03
    hysteresis_fraction: float = 0.05
    min_duration_s: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.under_fraction < 1:
            raise ValueError("under_fraction must be in (0, 1)")
        if not 0 <= self.detection_margin_fraction < self.under_fraction:
            raise ValueError("detection_margin_fraction must be in [0, under_fraction)")
        if not self.under_fraction < self.extreme_fraction < 1:
            raise ValueError("extreme_fraction must be in (under_fraction, 1)")
        if not 0 <= self.hysteresis_fraction < self.under_fraction:
            raise ValueError("hysteresis_fraction must be in [0, under_fraction)")
        if self.min_duration_s < 0:
            raise ValueError("min_duration_s must be >= 0")
        if self.under_absolute_kpa < 0:
            raise ValueError("under_absolute_kpa must be >= 0")


@dataclasses.dataclass(frozen=True, slots=True)
class CalibrationConfig:
    """Learning each wheel's speed-reference scale after a reset and tracking the reference's
    drift (tirevs.engine.calibration, whose docstrings say what each key does)."""

    enabled: bool = False
    learn_time_s: float = 300.0
    speed_min_mps: float = 11.1
    speed_max_mps: float = 25.0
    steady_accel_mps2: float = 0.05
    learn_gain: float = 0.05
    tracking_tau_s: float = 600.0
    absolute_reference: str = ""  # "" or VDS.gnss_speed_mps
    absolute_tau_s: float = 30.0  # low-pass of the reference over the absolute one
    reset_sources: tuple[int, ...] = ()
    standstill_mps: float = 0.5
    min_reset_interval_s: float = 60.0
    #: a wheel-based speed reference (CCVS1, EBC2 front axle) corrected for its own wheels'
    #: slip and radius growth with speed (tirevs.engine.reference)
    wheel_reference: bool = True

    def __post_init__(self) -> None:
        for bad, msg in (
                (self.learn_time_s <= 0, "learn_time_s must be > 0"),
                (not 0 < self.speed_min_mps < self.speed_max_mps,
                 "speed_min_mps must be > 0 and below speed_max_mps"),
                (self.steady_accel_mps2 <= 0, "steady_accel_mps2 must be > 0"),
                (not 0 < self.learn_gain <= 1, "learn_gain must be in (0, 1]"),
                (self.tracking_tau_s <= 0, "tracking_tau_s must be > 0"),
                (self.absolute_tau_s <= 0, "absolute_tau_s must be > 0"),
                (self.absolute_reference not in ("", "VDS.gnss_speed_mps"),
                 "absolute_reference must be empty or VDS.gnss_speed_mps"),
                (not all(0 <= sa <= 253 for sa in self.reset_sources),
                 "reset_sources must be source addresses 0-253"),
                (self.standstill_mps <= 0, "standstill_mps must be > 0"),
                (self.min_reset_interval_s < 0, "min_reset_interval_s must be >= 0")):
            if bad:
                raise ValueError(msg)


@dataclasses.dataclass(frozen=True, slots=True)
class GatingConfig:
    """Holding the torque-driven part of the estimators while the driveline does not carry
    the torque the bus reports (tirevs.engine.gates; docs/architecture.md "Gating" has the
    signals and the reasons for the numbers). Each gate acts only where its signal is on
    the bus; the derived ones (low speed, gear change, torque balance) once any context
    message has been seen. ``*_hold_s``: the hold after the gate releases."""

    enabled: bool = True
    brake_pedal_pct: float = 2.0
    retarder_pct: float = 2.0
    min_speed_mps: float = 2.0
    gear_change_fraction: float = 0.01
    grade_pct: float = 0.5
    grade_distance_m: float = 100.0
    balance_window_s: float = 3.0
    balance_mps2: float = 0.1
    torque_rate_nm_per_s: float = 1000.0
    torque_rate_tau_s: float = 0.5
    brake_hold_s: float = 1.0
    clutch_hold_s: float = 0.5
    shift_hold_s: float = 0.5
    retarder_hold_s: float = 1.0
    abs_hold_s: float = 1.0
    low_speed_hold_s: float = 1.0
    gear_change_hold_s: float = 0.5
    grade_hold_s: float = 2.0
    balance_hold_s: float = 2.0
    torque_rate_hold_s: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name != "enabled" and not value >= 0:
                raise ValueError(f"{f.name} must be >= 0")
        for name in ("min_speed_mps", "gear_change_fraction", "grade_pct", "grade_distance_m",
                     "balance_window_s", "balance_mps2", "torque_rate_nm_per_s",
                     "torque_rate_tau_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")


@dataclasses.dataclass(frozen=True, slots=True)
class ServiceSettings:
    """Service internals: queue size, input staleness, health-line period.

    ``status_file`` (an absolute path; empty: none) is the JSON status the daemon rewrites
    every ``status_period_s`` for ``tirevs health`` (see tirevs.daemon.health); put it on a tmpfs,
    such as ``/run/tirevs/status.json``.

    ``checkpoint_file`` (an absolute path; empty: none) keeps the slow states (tire
    temperature, pressure, their uncertainties, the warning level) across restarts: written
    atomically every ``checkpoint_period_s`` and at shutdown, read at start and used if at
    most ``checkpoint_max_age_s`` old (see tirevs.engine.checkpoint). Unlike the status file it
    belongs on persistent storage, such as ``/var/lib/tirevs/checkpoint.json``.

    ``metrics_file`` (an absolute path ending in ``.prom``; empty: none) gets the Prometheus
    metrics with each status write, for node_exporter's textfile collector;
    ``metrics_port`` (null: none) serves them over HTTP on ``metrics_address`` (needs the
    ``metrics`` extra, prometheus-client). See tirevs.daemon.metrics.
    """

    queue_size: int = 10000
    stale_multiple: float = 10.0
    health_period_s: float = 10.0
    status_file: str = ""
    status_period_s: float = 1.0
    checkpoint_file: str = ""
    checkpoint_period_s: float = 60.0
    checkpoint_max_age_s: float = 3600.0
    metrics_file: str = ""
    metrics_port: int | None = None
    metrics_address: str = "127.0.0.1"

    def __post_init__(self) -> None:
        if self.queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        if self.stale_multiple <= 1:
            raise ValueError("stale_multiple must be > 1")
        if self.health_period_s <= 0:
            raise ValueError("health_period_s must be > 0")
        if self.status_file and not Path(self.status_file).is_absolute():
            raise ValueError("status_file must be an absolute path (or empty for none), "
                             f"got {self.status_file!r}")
        if self.status_period_s <= 0:
            raise ValueError("status_period_s must be > 0")
        if self.checkpoint_file and not Path(self.checkpoint_file).is_absolute():
            raise ValueError("checkpoint_file must be an absolute path (or empty for none), "
                             f"got {self.checkpoint_file!r}")
        if self.checkpoint_period_s <= 0:
            raise ValueError("checkpoint_period_s must be > 0")
        if self.checkpoint_max_age_s <= 0:
            raise ValueError("checkpoint_max_age_s must be > 0")
        if self.metrics_file and not (Path(self.metrics_file).is_absolute()
                                      and self.metrics_file.endswith(".prom")):
            raise ValueError("metrics_file must be an absolute path ending in .prom (the "
                             f"textfile collector reads *.prom), got {self.metrics_file!r}")
        if self.metrics_port is not None and not 0 <= self.metrics_port <= 65535:
            raise ValueError("metrics_port must be 0-65535 (0: any free port)")
        if not self.metrics_address:
            raise ValueError("metrics_address must not be empty")


@dataclasses.dataclass(frozen=True, slots=True)
class ServiceConfig:
    """The whole configuration of ``tirevs run``; see ``configs/*.yaml``.

    ``truck`` names the model-parameter file the estimators assume (relative to the config
    file); ``speed_reference`` the vehicle-speed signal (one of
    ``SPEED_REFERENCE_SIGNALS``).

    ``input_sources`` pins the source address of input messages by name (one of
    ``INPUT_MESSAGES``, e.g. ``{HRW: 0x0B, CCVS1: 0x00}``): frames of such a message from any
    other sender are dropped (counted as FOREIGN_SOURCE). A message not pinned follows the
    first sender heard, and another sender only once that one has fallen silent for the
    message's stale time (J1939 lets several ECUs send one PGN; their values differ).
    """

    bus: BusConfig = BusConfig()
    dbc: DbcConfig = DbcConfig()
    truck: str = "paper-truck.yaml"
    speed_reference: str = "CCVS1.vehicle_speed_mps"
    torque: TorqueConfig = TorqueConfig()
    wheels: tuple[WheelConfig, ...] = (WheelConfig(),)
    estimator: EstimatorConfig = EstimatorConfig()
    output: OutputConfig = OutputConfig()
    warning: WarningConfig = WarningConfig()
    service: ServiceSettings = ServiceSettings()
    calibration: CalibrationConfig = CalibrationConfig()
    gating: GatingConfig = GatingConfig()
    input_sources: dict = dataclasses.field(default_factory=dict)
    #: the file it was read from (set by :func:`load_service_config`, not in the file)
    source: str = dataclasses.field(default="", metadata={"file": False})

    def __post_init__(self) -> None:
        for name, sa in self.input_sources.items():
            if name not in INPUT_MESSAGES:
                raise ValueError(f"input_sources: unknown message {name!r} (known: "
                                 f"{', '.join(INPUT_MESSAGES)})")
            if isinstance(sa, bool) or not isinstance(sa, int) or not 0 <= sa <= 253:
                raise ValueError(f"input_sources: {name}: expected a source address 0-253, "
                                 f"got {sa!r}")
        if self.speed_reference not in SPEED_REFERENCE_SIGNALS:
            raise ValueError("speed_reference must be one of "
                             + ", ".join(SPEED_REFERENCE_SIGNALS))
        if not self.wheels:
            raise ValueError("wheels must list at least one wheel")
        seen: set = set()
        for w in self.wheels:
            if w.location in seen:
                raise ValueError(f"wheels: location {w.location:#04x} is listed twice")
            seen.add(w.location)
        if self.calibration.absolute_reference[:4] == self.speed_reference[:4]:
            raise ValueError("calibration: absolute_reference must not be speed_reference")

    @property
    def base_dir(self) -> Path:
        return Path(self.source).resolve().parent if self.source else CONFIG_DIR

    def resolve(self, relative: str) -> Path:
        """A path of the config, relative to the config file's folder."""
        p = Path(relative)
        return p if p.is_absolute() else (self.base_dir / p)

    def context_paths(self) -> list[Path]:
        """The ``dbc.context`` files. The default one, for a config whose folder has no
        ``../dbc`` beside it (one written before the context messages, outside the source
        tree), is the package's copy (``tirevs/share/dbc``)."""
        paths = [self.resolve(p) for p in self.dbc.context]
        if self.dbc.context == DbcConfig().context and not paths[0].is_file():
            return [DBC_DIR / Path(self.dbc.context[0]).name]
        return paths

    def truck_params(self) -> ModelParams:
        return load_model_params(self.resolve(self.truck))

    def with_bus(self, interface: str | None = None, channel: str | None = None,
                 bitrate: int | None = None,
                 kwargs: Mapping[str, Any] | None = None) -> "ServiceConfig":
        """The command line's ``-i/-c/-b`` and other bus arguments (``kwargs``, merged over
        the file's ``bus.kwargs``) over the file's bus section."""
        bus = self.bus
        bus = dataclasses.replace(bus, interface=interface or bus.interface,
                                  channel=channel or bus.channel,
                                  bitrate=bitrate if bitrate is not None else bus.bitrate,
                                  kwargs={**bus.kwargs, **(kwargs or {})})
        return dataclasses.replace(self, bus=bus)


def load_service_config(path: str | Path) -> ServiceConfig:
    """Read and validate a service configuration; errors name the file and dotted key,
    all of them in one :class:`ConfigError`."""
    from tirevs.estimators import ESTIMATORS, make_estimator

    path = Path(path)
    data = read_yaml_mapping(path)
    errors = FieldErrors(str(path))
    cfg = load_fields(ServiceConfig, data, errors, "")
    errors.raise_if_any()
    cfg = dataclasses.replace(cfg, source=str(path))
    if cfg.estimator.name == DRIVEN_RADIUS:
        pass  # the freeroll estimator's gains, checked below
    elif cfg.estimator.name not in ESTIMATORS:
        errors.add("estimator.name", f"unknown estimator {cfg.estimator.name!r} "
                   f"(known: {', '.join((*ESTIMATORS, DRIVEN_RADIUS))})")
    else:
        try:
            make_estimator(cfg.estimator.name, gains=cfg.estimator.gains)
        except (TypeError, ValueError) as exc:
            errors.add("estimator.gains", str(exc))
    try:
        make_estimator("freeroll", gains=cfg.estimator.freeroll_gains)
    except (TypeError, ValueError) as exc:
        errors.add("estimator.freeroll_gains", str(exc))
    for group, names in (("inputs", cfg.dbc.inputs), ("outputs", cfg.dbc.outputs)):
        for i, name in enumerate(names):
            if not cfg.resolve(name).is_file():
                errors.add(f"dbc.{group}[{i}]", f"no such file {cfg.resolve(name)}")
    for i, context in enumerate(cfg.context_paths()):
        if not context.is_file():
            errors.add(f"dbc.context[{i}]", f"no such file {context}")
    truck = cfg.resolve(cfg.truck)
    if not truck.is_file():
        errors.add("truck", f"no such file {truck}")
    errors.raise_if_any()
    truck_params = cfg.truck_params()
    for i, w in enumerate(cfg.wheels):
        try:
            w.params(truck_params)
        except (TypeError, ValueError) as exc:
            errors.add(f"wheels[{i}].truck_overrides", str(exc))
    errors.raise_if_any()
    return cfg
