"""``hil run``: start the plant and controller processes (and the virtual CAN bus when the
run needs one), supervise them, stop everything cleanly, and leave a complete run folder.

Before anything starts, the whole configuration is checked (:func:`hil.plan.preflight`):
a bad option raises :class:`~hil.config.ConfigError` naming it, and ``hil run`` exits 2
with that one line. If a process fails later, :class:`RunResult` carries that process's
own last error line (``child_error``).

Run folder: ``config.json`` (re-run it with ``hil run --scenario DIR/config.json``),
``ports.json`` (the run's session: rig, ports and the key that binds the two ends,
readable by its owner only), ``plant_info.json`` (the plant's declared interface), ``params.json``
(learned parameters, when the policy has any), ``plant.parquet``, ``plant_rx.parquet``,
``controller.parquet``, ``plant.log`` / ``controller.log`` (each process's stderr),
``run.json`` (how it ended), then what ``hil report`` writes (``metrics.json``, plots,
``report.md``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hil.config import FIELDS, RunConfig, from_mapping, load_scenario, resolve_link
from hil.plan import Session, needs_vbus, preflight

log = logging.getLogger(__name__)

HELP = "run a plant process and a controller process over Zenoh / CAN, then write the report"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def plant_info(cfg: RunConfig) -> dict:
    """The plant's declared interface (:class:`plant.world.PlantInterface`) and the control rate."""
    from plant import make_world
    from plant.world import PlantInterface

    with make_world(cfg.task, physics_hz=cfg.physics_hz) as world:
        return {**PlantInterface.of(world, cfg.task).as_dict(), "rate_hz": cfg.rate_hz}


@dataclass(frozen=True)
class RunResult:
    run_dir: Path
    exit_codes: dict
    stopped_by: str
    controller_died: bool
    wall_s: float
    metrics: dict | None
    child_error: str | None = None  # the failing process's own last error line, if one failed


def prepare_run_dir(cfg: RunConfig, run_dir: Path, params: dict | None, info: dict | None = None) -> Path:
    """Check ``cfg`` (:func:`~hil.plan.preflight`) and lay out ``run_dir`` for one run: its
    config, parameters and the plant's declared interface (``info``, else built here).
    Raises :class:`~hil.config.ConfigError` before anything starts if ``cfg`` cannot run."""
    preflight(cfg)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("run.json", "metrics.json", "progress"):
        (run_dir / stale).unlink(missing_ok=True)
    cfg.write(run_dir / "config.json")
    if params is not None:
        (run_dir / "params.json").write_text(json.dumps(params) + "\n")
    (run_dir / "plant_info.json").write_text(json.dumps(info if info is not None else plant_info(cfg), indent=2) + "\n")
    return run_dir


def default_timeout_s(cfg: RunConfig) -> float:
    """How long a run may take in wall time before the launcher stops it."""
    return 120.0 + (cfg.duration_s * 3 if cfg.mode == "realtime" else cfg.duration_s * 20)


def open_live(cfg: RunConfig, stack: contextlib.ExitStack):
    """The run's live view (``--live``), closed with ``stack``; None without one."""
    if not cfg.live:
        return None
    from hil.live import LiveView

    live = LiveView(cfg.live, cfg.task)  # ValueError (a ConfigError's base) if it cannot serve
    stack.callback(live.close)
    return live


def open_bus(cfg: RunConfig, run_dir: Path, stack: contextlib.ExitStack):
    """The virtual CAN bus the run needs (:func:`~hil.plan.needs_vbus`), stopped with ``stack``
    after its statistics are written to ``vbus.json``; None when the run needs none."""
    if not needs_vbus(cfg):
        return None
    from transport.vbus import VirtualCanBus

    # The bus is part of the wire: in realtime its thread gets SCHED_FIFO like the two
    # processes (threads inherit the policy of the thread that creates them); the
    # launcher's own thread goes back to normal scheduling right after.
    with _fifo_for_new_threads(cfg.mode == "realtime" and cfg.realtime_sched):
        name = "bus.log" if cfg.bus_capture is None else cfg.bus_capture
        capture = run_dir / name if name else None
        bus = VirtualCanBus(host="127.0.0.1", port=0, bitrate=cfg.can_bitrate, capture=capture)
        bus.start()

    def stop() -> None:
        bus.stop()  # flushes and closes the capture
        (run_dir / "vbus.json").write_text(json.dumps(bus.stats(), default=str, indent=2) + "\n")

    stack.callback(stop)
    return bus


def launch(cfg: RunConfig, run_dir: Path, *, params: dict | None = None, progress: bool = False, report: bool = True,
           plots: bool = True, kill_controller_after_s: float | None = None, timeout_s: float | None = None) -> RunResult:
    """Run one two-process experiment into ``run_dir``, with a new plant and controller process.

    ``kill_controller_after_s`` SIGKILLs the controller that long after the plant starts
    ticking (to test the failsafe); ``timeout_s`` bounds the whole run's wall time.
    Raises :class:`~hil.config.ConfigError` before starting anything if ``cfg`` cannot run.
    (:class:`hil.pair.ProcessPair` flies many runs with one pair of processes.)
    """
    cfg = resolve_link(cfg, same_host_harness=False)  # a run that shows the transport: Zenoh unless asked
    run_dir = prepare_run_dir(cfg, run_dir, params)
    if timeout_s is None:
        timeout_s = default_timeout_s(cfg)
    rig = f"r{os.getpid()}x{time.monotonic_ns() % 100000}"
    zenoh_port = cfg.zenoh_port or free_port()

    t_start = time.monotonic()
    stopped_by = "completed"
    codes: dict[str, int | None] = {"plant": None, "controller": None}
    controller_died = False
    with contextlib.ExitStack() as stack:
        live = open_live(cfg, stack)
        bus = open_bus(cfg, run_dir, stack)
        Session.new(rig, zenoh_port, bus.port if bus else 0, live.telemetry_port if live else 0).write(run_dir)
        procs = {
            "plant": _spawn("plant", run_dir),
            "controller": _spawn("controller", run_dir),
        }
        stack.callback(_stop_all, procs)
        killed_at = None

        def step() -> str | None:
            nonlocal codes, controller_died, killed_at
            time.sleep(0.05)
            codes = {name: p.poll() for name, p in procs.items()}
            if codes["plant"] is not None:
                return "completed" if codes["plant"] == 0 else "child_crash"
            if codes["controller"] is not None and not (run_dir / "progress").exists():
                controller_died = True
                log.error("the controller process exited with %s before the run started; see %s",
                          codes["controller"], run_dir / "controller.log")
                return "controller_failed_to_start"
            if codes["controller"] is not None and not controller_died:
                controller_died = True
                log.warning("controller process exited with %s; the plant keeps running (failsafe)", codes["controller"])
            if kill_controller_after_s is not None and killed_at is None and (run_dir / "progress").exists():
                if _ticks(run_dir) * cfg.period_s >= kill_controller_after_s:
                    procs["controller"].kill()
                    killed_at = time.monotonic()
            return None

        stopped_by = watch(step, run_dir, t_start, timeout_s, progress)
        _stop_all(procs)
        codes = {name: p.returncode for name, p in procs.items()}
        if codes["controller"] not in (0, None) and stopped_by == "completed":
            controller_died = True
    return finish_run(cfg, run_dir, codes, stopped_by, controller_died, time.monotonic() - t_start,
                      report=report, plots=plots)


def watch(step, run_dir: Path, t_start: float, timeout_s: float, progress: bool) -> str:
    """Call ``step()`` until it says how the run ended (it returns None while the run goes
    on, and waits a little each call), the run exceeds ``timeout_s`` of wall time
    (``"timeout"``) or the user interrupts (``"interrupt"``); with ``progress``, a progress
    bar from ``run_dir/progress`` meanwhile."""
    bar = _progress_bar(progress and sys.stderr.isatty())
    try:
        while True:
            stopped_by = step()
            _update_bar(bar, run_dir)
            if stopped_by is not None:
                return stopped_by
            if time.monotonic() - t_start > timeout_s:
                log.error("run exceeded %.0f s of wall time; stopping it", timeout_s)
                return "timeout"
    except KeyboardInterrupt:
        return "interrupt"
    finally:
        if bar is not None:
            bar.close()


def finish_run(cfg: RunConfig, run_dir: Path, codes: dict, stopped_by: str, controller_died: bool, wall_s: float, *,
               report: bool, plots: bool) -> RunResult:
    """Complete a run folder once both processes have stopped: recover unclosed logs, write
    ``run.json`` (how it ended, the failing process's own error line), then the report and
    the MCAP file when asked. Raises KeyboardInterrupt after writing if the run was interrupted."""
    _recover_logs(run_dir)
    run_info = {"exit": codes, "controller_died": controller_died, "stopped_by": stopped_by, "wall_s": wall_s}
    plant_summary = _plant_summary(run_dir)
    if plant_summary:
        run_info["plant_stopped_by"] = plant_summary.get("stopped_by")
        if stopped_by == "completed" and plant_summary.get("stopped_by") in ("no_controller", "state_unsendable", "error"):
            stopped_by = run_info["stopped_by"] = plant_summary["stopped_by"]
    child_error = None
    if stopped_by != "completed" or controller_died:
        child_error = _child_error(run_dir, "controller" if controller_died else "plant")
        if child_error:
            run_info["child_error"] = child_error
    (run_dir / "run.json").write_text(json.dumps(run_info, indent=2) + "\n")
    metrics = None
    if report and (run_dir / "plant.parquet").exists():
        from hil.logs import LogError
        from hil.report import build

        try:
            metrics = build(run_dir, plots=plots)
        except LogError as exc:  # e.g. the controller died before it opened its log
            log.error("no report for %s: %s (see controller.log / plant.log there)", run_dir, exc)
            run_info["report_error"] = str(exc)
            (run_dir / "run.json").write_text(json.dumps(run_info, indent=2) + "\n")
    if cfg.mcap and (run_dir / "plant.parquet").exists():
        from hil.export import export_mcap
        from hil.logs import LogError

        try:
            run_info["mcap"] = str(export_mcap(run_dir))
        except (LogError, OSError) as exc:
            log.error("no MCAP for %s: %s", run_dir, exc)
            run_info["mcap_error"] = str(exc)
        (run_dir / "run.json").write_text(json.dumps(run_info, indent=2) + "\n")
    if stopped_by == "interrupt":
        raise KeyboardInterrupt
    return RunResult(run_dir, codes, stopped_by, controller_died, wall_s, metrics, child_error)


def _child_error(run_dir: Path, first: str) -> str | None:
    """The failing process's own last error line: its ``error:`` line, else the last line of a
    traceback, from ``first``'s log, then the other's."""
    for role in (first, "plant" if first == "controller" else "controller"):
        try:
            lines = (run_dir / f"{role}.log").read_text(errors="replace").splitlines()
        except OSError:
            continue
        for line in reversed(lines):
            if line.startswith("error: "):
                return line[len("error: "):]
        for i in range(len(lines) - 1, -1, -1):
            if lines[i].startswith("Traceback (most recent call last)"):
                tail = [ln for ln in lines[i + 1:] if ln.strip() and not ln.startswith(" ")]
                if tail:
                    return f"{role}: {tail[-1]}"
    return None


@contextlib.contextmanager
def _fifo_for_new_threads(enable: bool):
    """Threads started inside this block run under SCHED_FIFO where the OS allows it."""
    from transport.pacing import normal_scheduling, try_realtime

    rt = try_realtime(enable)
    try:
        yield
    finally:
        if rt.sched == "SCHED_FIFO":
            normal_scheduling()


def _spawn(role: str, run_dir: Path) -> subprocess.Popen:
    err = open(run_dir / f"{role}.log", "wb")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "hil.process_main", role, str(run_dir)],
        stdin=subprocess.DEVNULL, stdout=err, stderr=subprocess.STDOUT, env=env,
        start_new_session=True,  # Ctrl-C reaches the launcher only; it stops the children in order
    )


def _stop_all(procs: dict[str, subprocess.Popen]) -> None:
    """SIGTERM (both processes flush their logs on it), then SIGKILL after a grace period."""
    for name in ("controller", "plant"):
        p = procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 10.0
    for p in procs.values():
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


def _recover_logs(run_dir: Path) -> None:
    from transport.tick_log import recover

    for stream in run_dir.glob("*.arrows"):
        recover(stream, "the process ended without closing its log")


def _plant_summary(run_dir: Path) -> dict:
    from transport.tick_log import read_header

    path = run_dir / "plant.parquet"
    return read_header(path).get("summary", {}) if path.exists() else {}


def _ticks(run_dir: Path) -> int:
    try:
        return int((run_dir / "progress").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0


def _progress_bar(enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=1, unit="tick", desc="run", leave=False, file=sys.stderr)


def _update_bar(bar, run_dir: Path) -> None:
    if bar is None:
        return
    try:
        k, n = (int(v) for v in (run_dir / "progress").read_text().split())
    except (OSError, ValueError):
        return
    if bar.n == k and bar.total == n:
        return
    bar.total = n
    bar.n = k
    bar.refresh()


# -- CLI -------------------------------------------------------------------------------
def add_run_options(parser) -> None:
    parser.add_argument("--scenario", help="TOML scenario (or a run's config.json); options below override it")
    parser.add_argument("--task", choices=("cargo", "ground", "rendezvous", "quadruped"))
    parser.add_argument("--policy", help="built-in policy: convex-sum, manhattan, axial-sum, discrete, hoot, zero")
    parser.add_argument("--controller", help="plug-in controller 'package.module:Name'")
    parser.add_argument("--params", help="learned parameters (JSON from `hil learn`); default: learn or use the cache")
    parser.add_argument("--mode", choices=("realtime", "lockstep"))
    parser.add_argument("--rate", dest="rate_hz", type=float, help="control rate, Hz")
    parser.add_argument("--duration", dest="duration_s", type=float, help="simulated seconds")
    parser.add_argument("--link", choices=("zenoh", "can", "both", "shm"),
                        help="both: state over Zenoh, commands over CAN; shm: shared memory on this host (default zenoh)")
    parser.add_argument("--fault", dest="faults", help="e.g. latency=2ms,jitter=1ms,drop=0.01")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--deadline", dest="deadline_s", type=float, help="controller deadline, s (default: one period)")
    parser.add_argument("--overrun", choices=("late", "skip", "fallback"))
    parser.add_argument("--stop-on-success", dest="stop_on_success", action="store_const", const=True)
    parser.add_argument("--gui", action="store_const", const=True)
    parser.add_argument("--zenoh-config", dest="zenoh_config", help="Zenoh JSON5 config overriding the loopback default")
    parser.add_argument("--sensor", help="what the controller is sent, e.g. preset=mocap or preset=mocap,latency=10ms "
                                         "(default: the true state; docs/realism.md)")
    parser.add_argument("--actuator", help="commanded -> realised input, e.g. preset=hummingbird or tau=50ms "
                                           "(default: as commanded; docs/realism.md)")
    parser.add_argument("--target-cpu", dest="target_cpu", help="compute as if on a slower CPU, e.g. scale=4")
    parser.add_argument("--mcap", action="store_const", const=True, help="also write RUN/run.mcap for Foxglove / PlotJuggler")
    parser.add_argument("--live", nargs="?", type=int, const=8765, metavar="PORT",
                        help="watch the run in Foxglove while it flies: ws://127.0.0.1:PORT (default 8765)")
    parser.add_argument("--clock", help="the controller's clock against the plant's, e.g. offset=5ms,drift=50ppm "
                                        "(hil report aligns the logs)")


def config_from_args(args, base: RunConfig | None = None) -> RunConfig:
    cfg = load_scenario(args.scenario) if getattr(args, "scenario", None) else (base or RunConfig())
    overrides = {k: v for k, v in vars(args).items() if k in FIELDS and v is not None}
    return from_mapping({**cfg.to_dict(), **overrides}, source="command line")


def add_arguments(parser) -> None:
    add_run_options(parser)
    parser.add_argument("--out", required=True, help="run folder to create (with --repeat: the folder of the runs)")
    parser.add_argument("--no-report", action="store_true", help="skip `hil report` at the end")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="fly N runs, seeds SEED, SEED+1, ..., into OUT/run-000, OUT/run-001, ... with one "
                             "plant and one controller process (hil.pair)")
    # a RunConfig error names the field ("rate_hz=-5.0: ..."); the CLI adds the option that sets it
    parser.set_defaults(_options={a.dest: a.option_strings[0] for a in parser._actions
                                  if a.option_strings and a.dest != "help"})


def with_option(message: str, options: dict[str, str]) -> str:
    """``message`` with the command-line option that sets its field named after the value:
    ``rate_hz=-5.0: expected ...`` becomes ``rate_hz=-5.0 (--rate): expected ...``; a field
    no option sets, or a message that names none, is left as it is."""
    field, eq, rest = message.partition("=")
    value, colon, tail = rest.partition(": ")
    option = options.get(field) if eq and colon and field.isidentifier() else None
    if option is None or option == "--" + field:
        return message
    return f"{field}={value} ({option}): {tail}"


def main(args) -> int:
    from hil.learn import params_for

    try:
        if args.repeat < 1:
            raise ValueError(f"--repeat {args.repeat}: expected a positive number of runs")
        cfg = resolve_link(config_from_args(args), same_host_harness=False)
        preflight(cfg)
        params = params_for(cfg, progress=True)
        if args.repeat > 1:
            return _repeat(cfg, Path(args.out), args.repeat, params, report=not args.no_report)
        result = launch(cfg, Path(args.out), params=params, progress=True, report=not args.no_report)
    except ValueError as exc:  # ConfigError, or a params file that is not what it should be
        print(f"error: {with_option(str(exc), getattr(args, '_options', {}))}", file=sys.stderr)
        return 2
    print(f"run folder: {result.run_dir}  (stopped: {result.stopped_by}, wall {result.wall_s:.1f} s)")
    if result.child_error:
        print(f"error: {result.child_error}", file=sys.stderr)
    if result.controller_died:
        print("the controller process died during the run; the plant entered failsafe (see plant.parquet)")
    if result.metrics:
        from hil.report import summary_text

        print(summary_text(result.metrics))
    return 0 if result.stopped_by == "completed" else 1


def _repeat(cfg: RunConfig, out: Path, n: int, params: dict | None, *, report: bool) -> int:
    """``hil run --repeat N``: N runs, one seed each, through one pair of processes."""
    from hil.pair import ProcessPair

    failed = 0
    t0 = time.monotonic()
    with ProcessPair() as pair:
        for i in range(n):
            c = from_mapping({**cfg.to_dict(), "seed": cfg.seed + i}, source="--repeat")
            result = pair.run(c, out / f"run-{i:03d}", params=params, report=report, plots=False)
            m = result.metrics or {}
            failed += result.stopped_by != "completed"
            line = f"{result.run_dir}: seed {c.seed}, stopped: {result.stopped_by}, wall {result.wall_s:.2f} s"
            if m:
                line += f", completed {m.get('completed')}, deadline misses {m.get('deadline_misses')}"
            print(line + (f"  error: {result.child_error}" if result.child_error else ""))
    print(f"{n} runs in {time.monotonic() - t0:.1f} s with one pair of processes ({pair.starts['plant']} plant, "
          f"{pair.starts['controller']} controller process started); {failed} did not complete")
    return 0 if failed == 0 else 1
