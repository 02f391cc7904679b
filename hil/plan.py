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

import json
import os
from dataclasses import dataclass
from pathlib import Path

from hil.config import ConfigError, RunConfig

# RunConfig field -> the command-line option a user typed (scenario files use the field names)
OPTION = {"faults": "--fault", "controller": "--controller", "zenoh_config": "--zenoh-config",
          "can_interface": "can_interface", "policy": "--policy", "task": "--task", "sensor": "--sensor",
          "actuator": "--actuator", "target_cpu": "--target-cpu", "clock": "--clock"}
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
    zenoh_port:  where the plant's Zenoh session listens (127.0.0.1).
    can_port:    the virtual CAN bus's port, 0 when the run uses none.
    key:         the run's secret (16 random bytes): Zenoh payloads are signed with it and
                 CAN frames sealed with a CRC keyed by it, so nothing else steers the plant.
    """

    rig: str
    zenoh_port: int
    can_port: int = 0
    key: bytes = b""
    telemetry_port: int = 0  # the live view's telemetry receiver (hil.live); 0: none

    @classmethod
    def new(cls, rig: str, zenoh_port: int, can_port: int = 0, telemetry_port: int = 0) -> "Session":
        return cls(rig=rig, zenoh_port=zenoh_port, can_port=can_port, key=os.urandom(16), telemetry_port=telemetry_port)

    def write(self, run_dir: Path) -> None:
        path = Path(run_dir) / SESSION_FILE
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # it holds the key
        with os.fdopen(fd, "w") as f:
            json.dump({"rig": self.rig, "zenoh_port": self.zenoh_port, "can_port": self.can_port,
                       "telemetry_port": self.telemetry_port, "key": self.key.hex()}, f)
            f.write("\n")

    @classmethod
    def read(cls, run_dir: Path) -> "Session":
        d = json.loads((Path(run_dir) / SESSION_FILE).read_text())
        return cls(rig=d["rig"], zenoh_port=int(d["zenoh_port"]), can_port=int(d.get("can_port") or 0),
                   key=bytes.fromhex(d.get("key", "")), telemetry_port=int(d.get("telemetry_port") or 0))

    def public(self) -> dict:
        """What may go into logs and reports (everything but the key)."""
        return {"rig": self.rig, "zenoh_port": self.zenoh_port, "can_port": self.can_port,
                "telemetry_port": self.telemetry_port}


def _refuse(field: str, value, problem: str) -> ConfigError:
    text = str(problem)
    return ConfigError(f"{OPTION.get(field, field)} {value!r}: {text}")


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
    expected. Imports the plug-in controller (in this process) to check it.
    """
    channel_faults(cfg)
    sensor_config(cfg)
    actuator_config(cfg)
    target_cpu_config(cfg)
    clock_config(cfg)
    if cfg.controller:
        import sys

        from controller.api import load_controller

        # the controller process runs `python -m hil.process_main`, which puts the current folder first
        # on sys.path: look where it will look
        sys.path.insert(0, os.getcwd())
        try:
            load_controller(cfg.controller)
        except (ValueError, TypeError) as exc:
            raise _refuse("controller", cfg.controller, str(exc).removeprefix(f"controller spec {cfg.controller!r}: ")) from None
        finally:
            sys.path.remove(os.getcwd())
    if cfg.link == "shm":
        if cfg.zenoh_config:  # the seam where a remote end (another host) would be named: shm has none
            raise _refuse("zenoh_config", cfg.zenoh_config, "--link shm keeps both ends on this host; a Zenoh config "
                          "(another host's endpoints) needs --link zenoh or both")
        from transport.shm_link import check_shm

        try:
            check_shm()
        except ConnectionError as exc:
            raise ConfigError(f"--link shm: {exc}") from None
    if cfg.link in ("zenoh", "both") and cfg.zenoh_config:
        from transport.links import ZenohConfig
        from transport.zenoh_link import session_config

        try:
            session_config(ZenohConfig(config_file=cfg.zenoh_config), listen=True)
        except ValueError as exc:
            raise _refuse("zenoh_config", cfg.zenoh_config, str(exc).split(": ", 1)[-1]) from None
    if cfg.bus_capture and not needs_vbus(cfg):
        raise _refuse("bus_capture", cfg.bus_capture, "only the virtual bus the launcher starts can capture; this run "
                      + ("has no CAN link" if cfg.link == "zenoh" else "uses a bus of its own (capture it with its own tools)"))
    for field, model in (("sensor", sensor_config(cfg)), ("actuator", actuator_config(cfg))):
        fits = PRESET_TASKS.get(getattr(model, "preset", "ideal"))
        if fits is not None and cfg.task not in fits:
            raise _refuse(field, getattr(cfg, field), f"preset {model.preset!r} models {' / '.join(fits)} hardware, "
                          f"not the {cfg.task} task's")
    tc = target_cpu_config(cfg)
    if tc is not None and tc.cpu is not None and hasattr(os, "sched_getaffinity") and tc.cpu not in os.sched_getaffinity(0):
        raise _refuse("target_cpu", cfg.target_cpu, f"cpu={tc.cpu}: expected one of the cores here, "
                      f"{sorted(os.sched_getaffinity(0))}")
    if cfg.link in ("can", "both"):
        import can

        if cfg.can_interface not in can.VALID_INTERFACES:
            raise _refuse("can_interface", cfg.can_interface,
                          f"not a python-can interface; expected one of {', '.join(sorted(can.VALID_INTERFACES))}")
    from plant import WORLDS

    if cfg.task not in WORLDS:
        raise _refuse("task", cfg.task, f"expected one of {', '.join(WORLDS)}")


@dataclass(frozen=True)
class Plan:
    """Each process's configuration for one run (see :func:`plan`)."""

    cfg: RunConfig
    session: Session

    def link(self, role: str):
        """``role``'s end of the link; in realtime it injects the faults on what ``role`` sends."""
        from transport.faults import FaultConfig
        from transport.links import CanConfig, LinkConfig, ZenohConfig

        cfg, s = self.cfg, self.session
        faults = channel_faults(cfg).of(role) if cfg.mode == "realtime" else FaultConfig()
        return LinkConfig(
            kind=cfg.link,
            rig=s.rig,
            zenoh=ZenohConfig(port=s.zenoh_port, config_file=cfg.zenoh_config),
            can=CanConfig(interface=cfg.can_interface, channel=cfg.can_channel, host="127.0.0.1",
                          port=s.can_port or cfg.can_port or CanConfig.port),  # socketcand's usual 29536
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

