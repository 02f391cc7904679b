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
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hil import rundir
from hil.config import FIELDS, ConfigError, RunConfig, from_mapping, load_scenario
from hil.plan import needs_vbus, preflight
from hil.signals import AS_PLANNED, Stopped, describe, ending_of, exit_code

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
    stopped_by: str  # how the run ended: a key of hil.signals.ENDINGS
    controller_died: bool
    wall_s: float
    metrics: dict | None
    child_error: str | None = None  # the failing process's own last error line, if one failed

    @property
    def ok(self) -> bool:
        """The run ended as its configuration said it would (its duration, or stop on success);
        whether the task was completed is in ``metrics``."""
        return self.stopped_by in AS_PLANNED


def prepare_run_dir(cfg: RunConfig, run_dir: Path, params: dict | None, info: dict | None = None) -> Path:
    """Check ``cfg`` (:func:`~hil.plan.preflight`) and lay out ``run_dir`` for one run: its
    config, parameters and the plant's declared interface (``info``, else built here). The
    previous run's files in ``run_dir`` are removed first (:func:`hil.rundir.clear`); the
    command line refuses such a folder unless ``--overwrite`` (:func:`hil.rundir.claim`).
    Raises :class:`~hil.config.ConfigError` before anything starts if ``cfg`` cannot run."""
    preflight(cfg)
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"run folder {str(run_dir)!r}: is a file; expected a folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    rundir.clear(run_dir)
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


def open_bus(cfg: RunConfig, run_dir: Path, stack: contextlib.ExitStack, host: str = "127.0.0.1"):
    """The virtual CAN bus the run needs (:func:`~hil.plan.needs_vbus`), listening on ``host``
    (loopback, or this host's address toward a remote node), stopped with ``stack`` after its
    statistics are written to ``vbus.json``; None when the run needs none."""
    if not needs_vbus(cfg):
        return None
    from transport.vbus import VirtualCanBus

    # The bus is part of the wire: in realtime its thread gets SCHED_FIFO like the two
    # processes (threads inherit the policy of the thread that creates them); the
    # launcher's own thread goes back to normal scheduling right after.
    with _fifo_for_new_threads(cfg.mode == "realtime" and cfg.realtime_sched):
        name = "bus.log" if cfg.bus_capture is None else cfg.bus_capture
        capture = run_dir / name if name else None
        bus = VirtualCanBus(host=host, port=0, bitrate=cfg.can_bitrate, capture=capture)
        bus.start()

    def stop() -> None:
        bus.stop()  # flushes and closes the capture
        (run_dir / "vbus.json").write_text(json.dumps(bus.stats(), default=str, indent=2) + "\n")

    stack.callback(stop)
    return bus


def launch(cfg: RunConfig, run_dir: Path, *, params: dict | None = None, progress: bool = False, report: bool = True,
           plots: bool = True, kill_controller_after_s: float | None = None, timeout_s: float | None = None,
           reraise: bool = True) -> RunResult:
    """Fly one run into ``run_dir`` with a new pair of nodes (:class:`hil.pair.ProcessPair`):
    started here for a local run, or the remote ones ``cfg.controller_at`` / ``cfg.plant_at``
    name. ``kill_controller_after_s`` SIGKILLs a local controller that long after the plant
    starts ticking (to test the failsafe); ``timeout_s`` bounds the run's wall time. Ctrl-C,
    SIGTERM and SIGHUP (under :func:`hil.signals.as_exceptions`) stop both ends in order and
    complete the run folder; the report is then left for ``hil report``. With ``reraise``
    the KeyboardInterrupt or :class:`~hil.signals.Stopped` goes on up after that; without,
    the returned result says how the run ended. Raises :class:`~hil.config.ConfigError`
    before starting anything if ``cfg`` cannot run.
    """
    from hil.pair import Ends, ProcessPair

    preflight(cfg)
    with ProcessPair(ends=Ends.of(cfg)) as pair:
        return pair.run(cfg, run_dir, params=params, progress=progress, report=report, plots=plots,
                        kill_controller_after_s=kill_controller_after_s, timeout_s=timeout_s, reraise=reraise)


def _reraise(result: RunResult) -> RunResult:
    """``result``, or the KeyboardInterrupt / Stopped that ended it, raised again."""
    code = exit_code(result.stopped_by)
    if code == 130:
        raise KeyboardInterrupt
    if code is not None:
        raise Stopped(code - 128)
    return result


class Deaths:
    """The processes of a run that died before their run ended: exit code or signal, the tick
    of the run they died at, and their own last error line (for run.json and the terminal)."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.codes: dict[str, int | None] = {}
        self.ticks: dict[str, int | None] = {}  # None: it died before the plant's first tick
        self.remote: dict[str, str] = {}  # role -> "tcp/ADDR:PORT: why" for a node on another host

    def died(self, role: str, code: int | None, remote: str | None = None) -> str:
        """Note that ``role`` ended with ``code`` (negative: the signal that killed it; None for
        a ``remote`` node, ``"tcp/ADDR:PORT: why"``, whose session ended) at the plant's current
        tick; returns the ending word a plant death gives a run."""
        self.codes.setdefault(role, code)
        if remote:
            self.remote.setdefault(role, remote)
        self.ticks.setdefault(role, _ticks(self.run_dir) if (self.run_dir / "progress").exists() else None)
        return "plant_died"

    @property
    def controller_died(self) -> bool:
        return "controller" in self.codes

    def records(self) -> dict:
        """``{role: {"exit", "signal", "tick", "error"}}`` for run.json (after the logs are recovered)."""
        out = {}
        for role, code in self.codes.items():
            tick = self.ticks[role]
            out[role] = {"exit": code, "signal": _signal_name(code),
                         "tick": None if tick is None else _last_tick(self.run_dir, role, tick),
                         "error": _own_error(self.run_dir, role), "node": self.remote.get(role)}
        return out

    def line(self) -> str | None:
        """One line naming each dead process: how it ended, at which tick, its own last error."""
        parts = []
        for role, r in self.records().items():
            when = "before the run started" if r["tick"] is None else f"at tick {r['tick']}"
            if r["node"]:
                at, _, why = r["node"].partition(": ")
                text = f"the {role} node at {at} went away {when} ({why})"
            else:
                how = f"was killed by {r['signal']}" if r["signal"] else f"exited with code {r['exit']}"
                text = f"the {role} process {how} {when}"
            parts.append(text + (f" ({r['error']})" if r["error"] else ""))
        return "; ".join(parts) or None


def _signal_name(code: int | None) -> str | None:
    if code is None or code >= 0:
        return None
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def _last_tick(run_dir: Path, role: str, fallback: int) -> int:
    """The run's tick when ``role`` died: the last state the controller answered, or the plant's
    last logged tick; ``fallback`` (the progress counter when the death was seen) without a log."""
    import pyarrow.parquet as pq

    path, column = (run_dir / "plant_rx.parquet", "state_seq") if role == "controller" else (run_dir / "plant.parquet", "tick")
    try:
        values = pq.read_table(path, columns=[column]).column(column).to_pylist()
    except Exception:  # no log, or one the process could not finish: what the launcher saw instead
        return fallback
    return int(max(values)) if values else fallback


def watch(step, run_dir: Path, t_start: float, timeout_s: float, progress: bool) -> str:
    """Call ``step()`` until it says how the run ended (it returns None while the run goes
    on, and waits a little each call), the run exceeds ``timeout_s`` of wall time
    (``"timeout"``) or a signal stops it (``"interrupted"``, ``"terminated"``, ``"hangup"``:
    :mod:`hil.signals`); with ``progress``, a progress bar from ``run_dir/progress`` meanwhile."""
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
    except (KeyboardInterrupt, Stopped) as exc:
        return ending_of(exc)
    finally:
        if bar is not None:
            bar.close()


def finish_run(cfg: RunConfig, run_dir: Path, codes: dict, stopped_by: str, deaths: Deaths, wall_s: float, *,
               report: bool, plots: bool) -> RunResult:
    """Complete a run folder once both processes have stopped: recover unclosed logs, write
    ``run.json`` (how it ended; which process died, how, at which tick, its own error line),
    then the report and the MCAP file when asked. A run ended by a signal leaves the report
    for ``hil report`` (run.json says so)."""
    _recover_logs(run_dir)
    plant_summary = _plant_summary(run_dir)
    if stopped_by == "duration" and plant_summary.get("stopped_by") in ("success", "no_controller", "state_unsendable"):
        stopped_by = plant_summary["stopped_by"]
    run_info = {"stopped_by": stopped_by, "ended": describe(stopped_by), "exit": codes,
                "controller_died": deaths.controller_died, "wall_s": wall_s}
    if plant_summary:
        run_info["plant_stopped_by"] = plant_summary.get("stopped_by")
    if deaths.codes:
        run_info["died"] = deaths.records()
    child_error = deaths.line()
    if child_error is None and stopped_by not in AS_PLANNED:
        child_error = _child_error(run_dir, "plant")
    if child_error:
        run_info["child_error"] = child_error
    by_signal = exit_code(stopped_by) is not None
    if by_signal and report:
        run_info["report"] = f"not written: the run was {stopped_by}; `hil report {run_dir}` writes it"
    _write_run_json(run_dir, run_info)
    metrics = None
    if report and not by_signal and (run_dir / "plant.parquet").exists():
        from hil.logs import LogError
        from hil.report import build

        try:
            metrics = build(run_dir, plots=plots)
        except LogError as exc:  # e.g. the controller died before it opened its log
            log.error("no report for %s: %s (see controller.log / plant.log there)", run_dir, exc)
            run_info["report_error"] = str(exc)
            _write_run_json(run_dir, run_info)
    if cfg.mcap and not by_signal and (run_dir / "plant.parquet").exists():
        from hil.export import export_mcap
        from hil.logs import LogError

        try:
            run_info["mcap"] = str(export_mcap(run_dir))
        except (LogError, OSError) as exc:
            log.error("no MCAP for %s: %s", run_dir, exc)
            run_info["mcap_error"] = str(exc)
        _write_run_json(run_dir, run_info)
    return RunResult(run_dir, codes, stopped_by, deaths.controller_died, wall_s, metrics, child_error)


def _write_run_json(run_dir: Path, run_info: dict) -> None:
    tmp = run_dir / "run.json.tmp"
    tmp.write_text(json.dumps(run_info, indent=2) + "\n")
    os.replace(tmp, run_dir / "run.json")


def _own_error(run_dir: Path, role: str) -> str | None:
    """``role``'s own last error line in its log: its ``error:`` line, else a traceback's last line."""
    try:
        lines = (run_dir / f"{role}.log").read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.startswith("error: "):
            return line[len("error: "):]
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].startswith("Traceback (most recent call last)"):
            tail = [ln for ln in lines[i + 1:] if ln.strip() and not ln.startswith(" ")]
            if tail:
                return f"{role}: {tail[-1]}"
    return None


def _child_error(run_dir: Path, first: str) -> str | None:
    """The failing process's own last error line, from ``first``'s log, then the other's."""
    for role in (first, "plant" if first == "controller" else "controller"):
        line = _own_error(run_dir, role)
        if line:
            return line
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
    parser.add_argument("--link", choices=("zenoh", "can", "both"), help="both: state over Zenoh, commands over CAN")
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
    parser.add_argument("--controller-at", dest="controller_at", metavar="tcp/ADDR:PORT",
                        help="fly the controller on a node on another host (hil node controller --listen ...; docs/deploy.md)")
    parser.add_argument("--plant-at", dest="plant_at", metavar="tcp/ADDR:PORT", help="the same for the plant end")
    parser.add_argument("--key", dest="key_file", metavar="FILE", help="the remote nodes' pairing key (hil key new FILE)")
    parser.add_argument("--clock", help="the controller's clock against the plant's, e.g. offset=5ms,drift=50ppm "
                                        "(hil report aligns the logs)")


def config_from_args(args, base: RunConfig | None = None) -> RunConfig:
    cfg = load_scenario(args.scenario) if getattr(args, "scenario", None) else (base or RunConfig())
    overrides = {k: v for k, v in vars(args).items() if k in FIELDS and v is not None}
    return from_mapping({**cfg.to_dict(), **overrides}, source="command line")


def add_arguments(parser) -> None:
    add_run_options(parser)
    parser.add_argument("--out", required=True, help="run folder to create (with --repeat: the folder of the runs)")
    parser.add_argument("--overwrite", action="store_true",
                        help="OUT may hold an earlier run: remove that run's files first (other files are left)")
    parser.add_argument("--resume", action="store_true",
                        help="with --repeat: keep the runs in OUT that finished and fly the rest")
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
    from hil.pair import ProcessPair
    from hil.session import Ends

    options = getattr(args, "_options", {})
    try:
        if args.repeat < 1:
            raise ValueError(f"--repeat {args.repeat}: expected a positive number of runs")
        if args.resume and args.repeat == 1:
            raise ValueError("--resume: continues a --repeat series; expected --repeat N with N > 1")
        cfg = config_from_args(args)
        out = Path(args.out)
        if args.repeat > 1:
            series = rundir.claim_series(out, args.repeat, cfg.to_dict(), overwrite=args.overwrite, resume=args.resume)
        else:
            left = rundir.claim(out, overwrite=args.overwrite)
        preflight(cfg)
        params = params_for(cfg, progress=True)
        pair = ProcessPair(ends=Ends.of(cfg)).start()  # a remote node that refuses this launcher: refused here
    except ValueError as exc:  # ConfigError, or a params file that is not what it should be
        print(f"error: {with_option(str(exc), options)}", file=sys.stderr)
        return 2
    with pair:
        if args.repeat > 1:
            _say_left(series.left, out)
            return _repeat(pair, cfg, series, args.repeat, params, report=not args.no_report)
        _say_left(left, out)
        result = pair.run(cfg, out, params=params, progress=True, report=not args.no_report, reraise=False)
    print_result(result)
    code = exit_code(result.stopped_by)
    return code if code is not None else 0 if result.ok else 1


def _say_left(left, out: Path) -> None:
    if left:
        print(f"left in {out}: {', '.join(str(Path(p).relative_to(out)) for p in left)} (not a run's files)")


def print_result(result: RunResult) -> None:
    """The terminal's lines for one run: where it is, how it ended, what failed, the summary."""
    print(f"run folder: {result.run_dir}  (ended: {describe(result.stopped_by)}; wall {result.wall_s:.1f} s)")
    if result.child_error:
        print(f"error: {result.child_error}", file=sys.stderr)
    if result.controller_died and result.stopped_by in AS_PLANNED:
        print("the controller process died during the run; the plant entered failsafe (see plant.parquet)")
    if exit_code(result.stopped_by) is not None:
        print(f"the report was not written: `hil report {result.run_dir}` writes it")
    if result.metrics:
        from hil.report import summary_text

        print(summary_text(result.metrics))


def _repeat(pair, cfg: RunConfig, series: rundir.Series, n: int, params: dict | None, *, report: bool) -> int:
    """``hil run --repeat N``: N runs, one seed each, through one pair of nodes; runs that
    ``series`` keeps (``--resume``) are not flown again."""
    ended: dict[str, int] = {}
    not_completed = 0
    t0 = time.monotonic()
    stopped = None
    for i in range(n):
        c = from_mapping({**cfg.to_dict(), "seed": cfg.seed + i}, source="--repeat")
        if i in series.kept:
            print(f"{series.run_dir(i)}: seed {c.seed}, kept (finished before; --resume)")
            continue
        result = pair.run(c, series.run_dir(i), params=params, report=report, plots=False, reraise=False)
        m = result.metrics or {}
        ended[result.stopped_by] = ended.get(result.stopped_by, 0) + 1
        not_completed += bool(m) and not m.get("completed")
        line = f"{result.run_dir}: seed {c.seed}, ended: {describe(result.stopped_by)}, wall {result.wall_s:.2f} s"
        if m:
            line += f"; task {'completed' if m.get('completed') else 'not completed'}, deadline misses {m.get('deadline_misses')}"
        print(line + (f"  error: {result.child_error}" if result.child_error else ""))
        if exit_code(result.stopped_by) is not None:
            stopped = result.stopped_by
            break
    flown = sum(ended.values())
    endings = ", ".join(f"{k} {describe(w)}" for w, k in sorted(ended.items(), key=lambda kv: -kv[1]))
    print(f"{flown} runs flown in {time.monotonic() - t0:.1f} s with one pair of nodes ({pair.starts['plant']} plant, "
          f"{pair.starts['controller']} controller node started or paired with), {len(series.kept)} kept: {endings or 'none flown'}"
          + (f"; task not completed in {not_completed}" if report else ""))
    if stopped is not None:
        print(f"the series stopped early; `hil run ... --repeat {n} --out {series.out} --resume` flies the rest")
        return exit_code(stopped)
    return 0 if all(w in AS_PLANNED for w in ended) else 1
