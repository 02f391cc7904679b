"""A run's configuration, checked at the edge and translated once into what each process needs.

:func:`preflight` checks everything a run will need before any process starts (the
faults, the controller spec, the Zenoh config file, the CAN interface, the
parameters' shape), so a bad option is refused in the launcher with one line naming
the option, the value and what was expected, rather than as a crash inside a child.

:class:`Plan` turns a :class:`~hil.config.RunConfig` and the run's :class:`Session`
(rig name, ports, key) into the link, channel and loop configurations of both
processes; nothing else translates the run config.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path

from hil.config import ConfigError, RunConfig, declared_task
from hil.rundir import end_record
from hil.lifecycle.session import Ends

SESSION_FILE = "ports.json"
# robot-model presets and the tasks whose hardware they model (docs/realism.md); "ideal" fits every task
PRESET_TASKS = {"mocap": ("cargo", "ground", "rendezvous"), "imu_encoder": ("quadruped",),
                "hummingbird": ("cargo", "rendezvous"), "servo": ("quadruped",)}


def needs_vbus(cfg: RunConfig) -> bool:
    """Whether the launcher starts the virtual CAN bus for this run (a socketcand link with no port of its own)."""
    return cfg.link in ("can", "both") and cfg.can_interface == "socketcand" and cfg.can_port == 0


@dataclass(frozen=True)
class Session:
    """What binds one run's processes to each other and to nothing else.

    rig:         names the Zenoh key expressions ``hil/<rig>/...``.
    zenoh_port:  where the plant's Zenoh session listens (``zenoh_host``: 127.0.0.1, or the
                 plant node's address when the controller is on another host).
    can_port:    the virtual CAN bus's port (on ``can_host``), 0 when the run uses none.
    key:         the run's secret (16 random bytes): Zenoh payloads are signed with it and
                 CAN frames sealed with a CRC keyed by it, so nothing else steers the plant.
    """

    rig: str
    zenoh_port: int
    can_port: int = 0
    key: bytes = b""
    telemetry_port: int = 0  # the live view's telemetry receiver (hil.live); 0: none
    zenoh_host: str = "127.0.0.1"
    can_host: str = "127.0.0.1"

    @classmethod
    def new(cls, rig: str, zenoh_port: int, can_port: int = 0, telemetry_port: int = 0, **hosts) -> "Session":
        return cls(rig=rig, zenoh_port=zenoh_port, can_port=can_port, key=os.urandom(16), telemetry_port=telemetry_port,
                   **hosts)

    def replace(self, **changes) -> "Session":
        return dataclasses.replace(self, **changes)

    def write(self, run_dir: Path) -> None:
        path = Path(run_dir) / SESSION_FILE
        tmp = path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # it holds the key
        with os.fdopen(fd, "w") as f:
            json.dump(dict(self.public(), key=self.key.hex()), f)
            f.write("\n")
        os.replace(tmp, path)

    @classmethod
    def read(cls, run_dir: Path, name: str | None = None) -> "Session":
        d = json.loads((Path(run_dir) / (name or SESSION_FILE)).read_text())
        return cls(rig=d["rig"], zenoh_port=int(d["zenoh_port"]), can_port=int(d.get("can_port") or 0),
                   key=bytes.fromhex(d.get("key", "")), telemetry_port=int(d.get("telemetry_port") or 0),
                   zenoh_host=d.get("zenoh_host") or "127.0.0.1", can_host=d.get("can_host") or "127.0.0.1")

    def public(self) -> dict:
        """What may go into logs and reports (everything but the key)."""
        return {"rig": self.rig, "zenoh_port": self.zenoh_port, "can_port": self.can_port,
                "telemetry_port": self.telemetry_port, "zenoh_host": self.zenoh_host, "can_host": self.can_host}


def _refuse(field: str, value, problem: str) -> ConfigError:
    """``field=value: problem``, as RunConfig's own errors read (the command line adds the option
    that sets the field, from its parser: the one map of fields to options)."""
    return ConfigError(f"{field}={value!r}: {problem}")


def channel_faults(cfg: RunConfig):
    """The run's faults, both directions (``--fault``; ``state.``/``cmd.`` prefixes pick one)."""
    from transport.faults import parse_channel_faults

    try:
        return parse_channel_faults(cfg.faults, seed=cfg.seed)
    except ValueError as exc:
        raise _refuse("faults", cfg.faults, exc) from None


def _model(cfg: RunConfig, field: str, parse):
    """The model the spec in ``cfg.<field>`` describes (``parse(spec)``), None without one; a bad
    spec refused naming the option."""
    spec = getattr(cfg, field)
    if not spec:
        return None
    try:
        return parse(spec)
    except ValueError as exc:
        raise _refuse(field, spec, exc) from None


def sensor_config(cfg: RunConfig):
    """The sensor model (``--sensor``), seeded by the run's seed unless the spec gives one; None: none."""
    from plant.sensors import SensorConfig

    return _model(cfg, "sensor", lambda spec: SensorConfig.from_spec(spec, seed=cfg.seed))


def actuator_config(cfg: RunConfig):
    """The actuator model (``--actuator``); None: commands take effect as given."""
    from plant.actuators import ActuatorConfig

    return _model(cfg, "actuator", ActuatorConfig.from_spec)


def target_cpu_config(cfg: RunConfig):
    """The target CPU (``--target-cpu``); a faster target (scale < 1) only in lockstep."""
    from controller.target_cpu import TargetCpuConfig

    tc = _model(cfg, "target_cpu", TargetCpuConfig.from_spec)
    if tc is not None and cfg.mode == "realtime" and tc.scale < 1.0:
        raise _refuse("target_cpu", cfg.target_cpu, "a scale below 1 (a faster target) can only be reported in lockstep")
    return tc


def clock_config(cfg: RunConfig):
    """The controller's clock against the plant's (``--clock``); None: the shared clock."""
    from transport.clocks import ClockConfig

    return _model(cfg, "clock", ClockConfig.from_spec)


def preflight(cfg: RunConfig) -> None:
    """Refuse, with one line, anything in ``cfg`` that would make a process fail later.

    Raises :class:`~hil.config.ConfigError` naming the option, the value and what was
    expected. The checks of an end that runs on this host (:func:`check_end`) run here; a
    remote node runs its own when it receives the run.
    """
    channel_faults(cfg)
    sensor_config(cfg)
    actuator_config(cfg)
    target_cpu_config(cfg)
    clock_config(cfg)
    if cfg.link == "shm":
        if cfg.controller_at or cfg.plant_at:
            raise _refuse("link", cfg.link, "shared memory joins two processes on one host; an end on another host "
                          "needs --link zenoh, can or both")
        if cfg.zenoh_config:
            raise _refuse("zenoh_config", cfg.zenoh_config, "--link shm keeps both ends on this host; a Zenoh config "
                          "(another host's endpoints) needs --link zenoh or both")
        from transport.shm_link import check_shm

        try:
            check_shm()
        except ConnectionError as exc:
            raise ConfigError(f"--link shm: {exc}") from None
    if (cfg.zenoh_protocol != "tcp" or cfg.zenoh_lease_ms is not None) and cfg.link not in ("zenoh", "both"):
        field = "zenoh_protocol" if cfg.zenoh_protocol != "tcp" else "zenoh_lease_ms"
        raise _refuse(field, getattr(cfg, field), f"this run's --link {cfg.link} has no Zenoh session (use --link zenoh or both)")
    if cfg.zenoh_config and cfg.link == "can":  # (shm is refused above with its own reason)
        raise _refuse("zenoh_config", cfg.zenoh_config, "this run's --link can has no Zenoh session (use --link zenoh or both)")
    if cfg.link in ("zenoh", "both") and cfg.zenoh_config:  # read here only: the run carries its content to both ends
        zenoh_settings(cfg)
    if cfg.can_host and cfg.link not in ("can", "both"):
        raise _refuse("can_host", cfg.can_host, f"names a CAN bus; this run's --link {cfg.link} has none (use --link can or both)")
    if cfg.bus_capture and not needs_vbus(cfg):
        raise _refuse("bus_capture", cfg.bus_capture, "only the virtual bus the launcher starts can capture; this run "
                      + ("has no CAN link" if cfg.link == "zenoh" else "uses a bus of its own (capture it with its own tools)"))
    for field, model in (("sensor", sensor_config(cfg)), ("actuator", actuator_config(cfg))):
        fits = PRESET_TASKS.get(getattr(model, "preset", "ideal"))
        if fits is not None and cfg.task not in fits:
            raise _refuse(field, getattr(cfg, field), f"preset {model.preset!r} models {' / '.join(fits)} hardware, "
                          f"not the {cfg.task} task's")
    if cfg.can_profile != "dbc" and cfg.link not in ("can", "both"):
        raise _refuse("can_profile", cfg.can_profile, f"a CAN profile needs a CAN link; this run's --link is {cfg.link!r} "
                      "(use --link can or --link both)")
    if cfg.can_profile == "dronecan":
        from transport.dronecan.profile import task_refusal

        why = task_refusal(cfg.task)
        if why:
            raise _refuse("can_profile", cfg.can_profile, why)
    if cfg.link in ("can", "both"):
        import can

        if cfg.can_interface not in can.VALID_INTERFACES:
            raise _refuse("can_interface", cfg.can_interface,
                          f"not a python-can interface; expected one of {', '.join(sorted(can.VALID_INTERFACES))}")
    ends = Ends.of(cfg)  # a malformed endpoint, a missing or world-readable key: refused here
    if ends.remote and cfg.live:
        raise _refuse("live", cfg.live, "the live view receives telemetry on this host's loopback; it cannot with a "
                      "remote end")
    for role in ("plant", "controller"):
        if ends.endpoints[role] is None:
            check_end(cfg, role)


def zenoh_settings(cfg: RunConfig) -> dict | None:
    """The content of the run's ``--zenoh-config`` file (a JSON object), read on the launcher's
    host and checked; None without one. The run carries it to both ends, which lay the run's
    agreed endpoint over it (:func:`transport.zenoh_link.overlay`). Refused, naming the option:
    a file that is missing, not JSON5 or not a Zenoh config, and a lease set both there and by
    ``--zenoh-lease-ms``."""
    if not cfg.zenoh_config or cfg.link not in ("zenoh", "both"):
        return None
    from transport.zenoh_link import read_user_config

    try:
        tree = read_user_config(cfg.zenoh_config)
    except ValueError as exc:
        raise _refuse("zenoh_config", cfg.zenoh_config, str(exc).split(": ", 1)[-1]) from None
    tx = ((tree.get("transport") or {}).get("link") or {}).get("tx") or {}
    if cfg.zenoh_lease_ms is not None and isinstance(tx, dict) and "lease" in tx:
        raise _refuse("zenoh_config", cfg.zenoh_config, f"sets transport.link.tx.lease={tx['lease']!r} and --zenoh-lease-ms "
                      f"{cfg.zenoh_lease_ms}; expected one of the two")
    return tree


def check_end(cfg: RunConfig, role: str) -> None:
    """What one end needs of its own host: the plant the task's world; the controller its
    plug-in (importable from the current folder, as its process will import it) and the
    core its ``--target-cpu`` pins it to. Raises :class:`~hil.config.ConfigError`."""
    if role == "plant":
        import importlib.util

        world = declared_task(cfg.task).world
        module = world.partition(":")[0]
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise _refuse("task", cfg.task, f"its world {world!r} cannot be found here (module {module!r})")
        return
    if cfg.controller:
        import sys

        from controller.api import load_controller

        # the controller process runs `python -m ...`, which puts the current folder first on sys.path:
        # look where it will look
        sys.path.insert(0, os.getcwd())
        try:
            load_controller(cfg.controller)
        except (ValueError, TypeError) as exc:
            raise _refuse("controller", cfg.controller, str(exc).removeprefix(f"controller spec {cfg.controller!r}: ")) from None
        finally:
            sys.path.remove(os.getcwd())
    tc = target_cpu_config(cfg)
    if tc is not None and tc.cpu is not None and hasattr(os, "sched_getaffinity") and tc.cpu not in os.sched_getaffinity(0):
        raise _refuse("target_cpu", cfg.target_cpu, f"cpu={tc.cpu}: expected one of the cores here, "
                      f"{sorted(os.sched_getaffinity(0))}")


def command_box(task: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The task's declared command box (:class:`plant.tasks.Task`), which DroneCAN's unitless
    actuator commands scale to."""
    t = declared_task(task)
    return tuple(float(v) for v in t.cmd_lo), tuple(float(v) for v in t.cmd_hi)


def can_signals(cfg: RunConfig, info: dict | None = None):
    """The names, units and command box of the run's DBC (:class:`transport.dbc.CanSignals`)
    when the run puts DBC frames on a CAN bus, None otherwise: from the plant's declared
    interface ``info`` (``plant_info.json``), by default the task's declaration's (each end
    has the declaration, so both lay out the same frames)."""
    from transport.dbc import CanSignals

    if cfg.link not in ("can", "both") or cfg.can_profile != "dbc":
        return None
    return CanSignals.of(info if info is not None else {**declared_task(cfg.task).interface(), "task": cfg.task})


@dataclass(frozen=True)
class Plan:
    """Each process's configuration for one run (see :func:`plan`). ``zenoh_user``: the content
    of the run's ``--zenoh-config`` as the run carried it (:func:`zenoh_settings`); None on the
    launcher's own host reads the file ``cfg`` names."""

    cfg: RunConfig
    session: Session
    zenoh_user: dict | None = None

    def link(self, role: str, run_dir: Path | None = None):
        """``role``'s end of the link; in realtime it injects the faults on what ``role`` sends.
        On a CAN bus the launcher does not run (no capture) the end records its frames into
        ``run_dir``'s ``bus-ROLE.log`` (:func:`hil.rundir.end_record`)."""
        from transport.faults import FaultConfig
        from transport.links import CanConfig, LinkConfig, ZenohConfig

        cfg, s = self.cfg, self.session
        faults = channel_faults(cfg).of(role) if cfg.mode == "realtime" else FaultConfig()
        box = command_box(cfg.task) if cfg.can_profile != "dbc" else ((), ())
        return LinkConfig(
            kind=cfg.link,
            rig=s.rig,
            zenoh=ZenohConfig(port=s.zenoh_port, host=s.zenoh_host, protocol=cfg.zenoh_protocol,
                              user_config=self.zenoh_user if self.zenoh_user is not None else zenoh_settings(cfg),
                              lease_ms=cfg.zenoh_lease_ms if cfg.zenoh_lease_ms is not None else
                              (1000 if cfg.zenoh_protocol == "udp" else 0)),
            can=CanConfig(interface=cfg.can_interface, channel=cfg.can_channel, host=s.can_host,
                          port=s.can_port or cfg.can_port or CanConfig.port,  # socketcand's usual 29536
                          profile=cfg.can_profile, plant_node_id=cfg.plant_node_id,
                          controller_node_id=cfg.controller_node_id, cmd_lo=box[0], cmd_hi=box[1],
                          signals=can_signals(cfg),
                          record=str(Path(run_dir) / end_record(role)) if run_dir is not None and cfg.link in ("can", "both")
                          and not needs_vbus(cfg) else ""),
            faults=faults,
            key=s.key,
        )

    def fault_streams(self) -> tuple[str, str]:
        """The fault streams' names as the realtime links name them (sender role / link kind)."""
        from transport.links import fault_streams

        return fault_streams(self.cfg.link)

    def plant_loop(self):
        from plant.process import PlantLoopConfig
        from transport.faults import ChannelFaults

        cfg = self.cfg
        return PlantLoopConfig(
            rate_hz=cfg.rate_hz,
            duration_s=cfg.duration_s,
            mode=cfg.mode,
            failsafe_silence_ticks=cfg.failsafe_silence_ticks,
            lockstep_timeout_s=cfg.lockstep_timeout_s,
            stop_on_success=cfg.stop_on_success,
            faults=channel_faults(cfg) if cfg.mode == "lockstep" else ChannelFaults(),
            fault_streams=self.fault_streams(),
            sensor=sensor_config(cfg),
            actuator=actuator_config(cfg),
        )

    def wrap_controller(self, controller):
        """The run's controller as the loop runs it: on the target's CPU when ``--target-cpu`` says so."""
        tc = target_cpu_config(self.cfg)
        if tc is None or tc.ideal:
            return controller
        from controller.target_cpu import TargetCPU, pin_to_cpu

        if tc.cpu is not None:
            pin_to_cpu(tc.cpu)
        return TargetCPU(controller, tc.scale, self.cfg.mode)

    def controller_loop(self):
        from controller.process import ControllerLoopConfig

        import time

        cfg = self.cfg
        clock = clock_config(cfg)
        return ControllerLoopConfig(
            clock=None if clock is None or clock.ideal else clock.model(epoch_ns=time.monotonic_ns()),
            rate_hz=cfg.rate_hz,
            deadline_s=cfg.effective_deadline_s,
            mode=cfg.mode,
            overrun=cfg.overrun,
            fallback_ticks=cfg.fallback_ticks,
            out_of_range=cfg.out_of_range,
        )

