"""Run configuration: one frozen dataclass, read from a scenario file (TOML or JSON) and
command-line options, validated once, written to the run folder as ``config.json`` so
a run can be repeated exactly (``hil run --scenario RUN/config.json``)."""

from __future__ import annotations

import dataclasses
import json
import numbers
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from transport.link import check_node_ids

CAFVI_POLICIES = ("convex-sum", "manhattan", "axial-sum", "discrete", "hoot")
LMDP_POLICIES = ("lmdp-primitive-1", "lmdp-primitive-2", "lmdp-primitive-3", "lmdp-composite", "lmdp-composite-learning",
                 "lmdp-scratch", "lmdp-value-weighted")  # controller.lmdp_controller.LMDP_POLICIES (a test keeps them equal)
POLICIES = CAFVI_POLICIES + LMDP_POLICIES + ("zero",)
POLICY_LEARNER = {**{p: "cafvi" for p in CAFVI_POLICIES}, **{p: "lmdp" for p in LMDP_POLICIES}}
"""The learner (``plant.tasks.Task.learner``) a task must declare for a built-in policy to fly it."""
MODES = ("realtime", "lockstep")
LINKS = ("zenoh", "can", "both", "shm")
OVERRUNS = ("late", "skip", "fallback")
CAN_PROFILES = ("dbc", "dronecan")  # transport.can_codec.PROFILES (a test keeps them equal)


class ConfigError(ValueError):
    """A scenario or command-line option is invalid."""


def declared_task(name: object):
    """The task declaration ``name`` names (:func:`plant.registry.get_task`: a registered task or
    ``package.module:name``); :class:`ConfigError` naming it if there is none or it is broken."""
    from plant.registry import get_task
    from plant.tasks import TaskError

    try:
        return get_task(name)
    except TaskError as exc:
        raise ConfigError(str(exc)) from None


@dataclass(frozen=True)
class RunConfig:
    """Everything a two-process run needs. Times in seconds, rates in Hz."""

    task: str = "cargo"
    policy: str = "convex-sum"  # built-in policy; ignored when ``controller`` is set
    controller: str | None = None  # plug-in "package.module:Name"
    params: str | None = None  # learned parameters (hil learn output); None: learn or use the cache
    mode: str = "realtime"
    rate_hz: float = 50.0
    duration_s: float = 15.0
    link: str | None = None  # None: not asked (resolve_link picks one); "shm": both ends on this host
    faults: str = ""  # "latency=2ms,jitter=1ms,drop=0.01"
    seed: int = 0
    deadline_s: float | None = None  # None: one control period
    overrun: str = "late"
    fallback_policy: str = "zero"
    fallback_ticks: int = 10
    out_of_range: str = "clamp"
    failsafe_silence_ticks: int = 3
    physics_hz: float = 1000.0
    realtime_sched: bool = True  # ask for SCHED_FIFO where permitted
    stop_on_success: bool = False
    gui: bool = False
    start_state: tuple[float, ...] | None = None  # None: the task's start sampler with ``seed``
    zenoh_port: int = 0  # 0: pick a free port
    zenoh_config: str | None = None  # a user's Zenoh JSON5 file, read on the launcher's host; each end lays the run's endpoint over it
    zenoh_protocol: str = "tcp"  # the Zenoh link's transport: "tcp" or "udp" (transport.link.ZenohConfig)
    zenoh_lease_ms: int | None = None  # the Zenoh session's lease; None: Zenoh's 10 s over tcp, 1000 ms over udp
    can_interface: str = "socketcand"  # "socketcand" with no can_port starts the virtual bus
    can_channel: str = "vcan0"
    can_port: int = 0
    can_host: str = ""  # where a socketcand bus the launcher does not run listens (with can_port); "": 127.0.0.1
    can_bitrate: int = 1_000_000
    can_profile: str = "dbc"  # how messages become CAN frames: the project's DBC, or DroneCAN transfers
    plant_node_id: int = 10  # DroneCAN node IDs (1..127, different) of the plant and the controller
    controller_node_id: int = 20
    lockstep_timeout_s: float = 2.0
    sensor: str = ""  # what the controller is sent: "" (the true state) or a spec, e.g. "preset=mocap" (plant.sensors)
    actuator: str = ""  # commanded -> realised input: "" (as given) or a spec, e.g. "preset=hummingbird" (plant.actuators)
    target_cpu: str = ""  # the controller as if on a slower CPU: "" or e.g. "scale=4" (controller.target_cpu)
    clock: str = ""  # the controller's clock against the plant's: "" (shared) or e.g. "offset=5ms,drift=50ppm"
    bus_capture: str | None = None  # the virtual bus's traffic in the run folder (.log candump, .asc, .blf; "" none);
    # None: bus.log whenever the launcher runs the bus
    mcap: bool = False  # also write run.mcap (hil export) at the end
    live: int = 0  # serve the run to Foxglove on ws://127.0.0.1:live while it flies (hil.live); 0: no
    controller_at: str | None = None  # "tcp/ADDR:PORT": a controller node on another host (hil node); None: started here
    plant_at: str | None = None  # "tcp/ADDR:PORT": a plant node on another host; None: started here
    key_file: str | None = None  # the pairing key file of the remote nodes (hil key new FILE)
    link_ports: str = ""  # "LO-HI": the ports this host's end of the links listens on (a firewall's range); "": any
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        task = declared_task(self.task)
        if self.controller is None:
            _one_of("policy", self.policy, POLICIES)
            if self.policy != "zero" and task.learner != POLICY_LEARNER[self.policy]:
                hint = {"lmdp": "an LMDP policy (lmdp-composite, ...)", "cafvi": "a CAFVI policy (convex-sum, ...)"}.get(
                    task.learner, "--policy zero or your own --controller package.module:Name")
                raise ConfigError(f"policy={self.policy!r} is not defined for task={self.task!r} (it flies tasks "
                                  f"learned with {POLICY_LEARNER[self.policy].upper()}; this one "
                                  f"{'with ' + task.learner.upper() if task.learner else 'declares no learner'}): use {hint}")
        _one_of("mode", self.mode, MODES)
        if self.link is not None:
            _one_of("link", self.link, LINKS)
        _one_of("overrun", self.overrun, OVERRUNS)
        _one_of("zenoh_protocol", self.zenoh_protocol, ("tcp", "udp"))
        if self.zenoh_lease_ms is not None and (isinstance(self.zenoh_lease_ms, bool) or
                                                not isinstance(self.zenoh_lease_ms, int) or not 100 <= self.zenoh_lease_ms <= 600_000):
            raise ConfigError(f"zenoh_lease_ms={self.zenoh_lease_ms!r}: expected milliseconds, 100..600000 (or none)")
        _one_of("fallback_policy", self.fallback_policy, ("zero",) + CAFVI_POLICIES)
        _one_of("out_of_range", self.out_of_range, ("clamp", "withhold"))
        _one_of("can_profile", self.can_profile, CAN_PROFILES)
        try:
            check_node_ids(self.plant_node_id, self.controller_node_id)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        for name in ("rate_hz", "duration_s", "physics_hz", "lockstep_timeout_s"):
            if not float(getattr(self, name)) > 0:
                raise ConfigError(f"{name}={getattr(self, name)!r}: expected a number > 0")
        if self.deadline_s is not None and not self.deadline_s > 0:
            raise ConfigError(f"deadline_s={self.deadline_s!r}: expected a number > 0 (or none for one period)")
        ratio = self.physics_hz / self.rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"physics_hz={self.physics_hz} / rate_hz={self.rate_hz} = {ratio:g}: expected an integer number of physics substeps per control period"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or self.seed < 0:
            raise ConfigError(f"seed={self.seed!r}: expected an integer >= 0")
        object.__setattr__(self, "seed", int(self.seed))  # a numpy integer too, stored as one JSON writes
        if self.failsafe_silence_ticks < 1:
            raise ConfigError(f"failsafe_silence_ticks={self.failsafe_silence_ticks!r}: expected an integer >= 1")
        for name in ("zenoh_port", "can_port", "live"):
            if not 0 <= getattr(self, name) <= 65535:
                raise ConfigError(f"{name}={getattr(self, name)!r}: expected a TCP port 0..65535")
        if self.link_ports:
            port_range("link_ports", self.link_ports)
        if not isinstance(self.can_host, str) or any(c in self.can_host for c in " /:@"):
            raise ConfigError(f"can_host={self.can_host!r}: expected an IPv4 address or host name (the socketcand bus's), or ''")
        if self.can_host and not self.can_port:
            raise ConfigError(f"can_host={self.can_host!r}: names a socketcand bus the launcher does not run; "
                              "expected can_port too (the launcher's own virtual bus listens on its own address)")
        if self.start_state is not None:
            object.__setattr__(self, "start_state", tuple(float(v) for v in self.start_state))
        if self.bus_capture is not None and not isinstance(self.bus_capture, str):
            raise ConfigError(f"bus_capture={self.bus_capture!r}: expected a file name or ''")
        if self.bus_capture and (Path(self.bus_capture).name != self.bus_capture
                                 or Path(self.bus_capture).suffix not in (".log", ".asc", ".blf")):
            raise ConfigError(f"bus_capture={self.bus_capture!r}: expected a file name in the run folder ending in "
                              ".log (candump), .asc or .blf, or '' for none")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def effective_deadline_s(self) -> float:
        return self.deadline_s if self.deadline_s is not None else self.period_s

    def replace(self, **changes: Any) -> RunConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if d["start_state"] is not None:
            d["start_state"] = list(d["start_state"])
        return d

    def write(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


def port_range(name: str, text: str) -> tuple[int, int]:
    """``"LO-HI"`` as two ports 1024..65535, LO <= HI; raises ConfigError naming ``name``."""
    lo, dash, hi = str(text).partition("-")
    if not (dash and lo.isdigit() and hi.isdigit() and 1024 <= int(lo) <= int(hi) <= 65535):
        raise ConfigError(f"{name}={text!r}: expected LO-HI, two ports 1024..65535, e.g. 47000-47100")
    return int(lo), int(hi)


def resolve_link(cfg: RunConfig, *, same_host_harness: bool) -> RunConfig:
    """``cfg`` with the link it flies: the one asked for, always; else shared memory where the harness
    starts both ends on one host for its own ends (experiments' trials, persistent sessions, the pytest
    fixture, ``hil bench``: ``same_host_harness``), and Zenoh for the runs that exist to show the
    transport (``hil run``, ``hil demo``, the documented HIL runs). The run's config.json records it."""
    if cfg.link is not None:
        return cfg
    return dataclasses.replace(cfg, link="shm" if same_host_harness else "zenoh")


def _one_of(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{name}={value!r}: expected one of {', '.join(allowed)}")


FIELDS = {f.name for f in dataclasses.fields(RunConfig)}


def from_mapping(data: dict[str, Any], source: str = "config") -> RunConfig:
    """Build a RunConfig from a mapping, naming unknown keys and bad values."""
    unknown = sorted(set(data) - FIELDS)
    if unknown:
        raise ConfigError(f"{source}: unknown option(s) {unknown}; known options: {sorted(FIELDS)}")
    try:
        return RunConfig(**data)
    except TypeError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_scenario(path: str | Path) -> RunConfig:
    """Read a scenario file: TOML (``.toml``) or JSON (``.json``, e.g. a run's config.json)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"scenario file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"scenario file {str(path)!r} is not valid {path.suffix[1:].upper()}: {exc}") from None
    data.pop("run", None)
    return from_mapping(data, source=str(path))


def builtin_scenario(name: str) -> Path:
    path = Path(__file__).parent / "scenarios" / f"{name}.toml"
    if not path.exists():
        raise ConfigError(f"no built-in scenario {name!r}")
    return path
