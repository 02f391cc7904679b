"""``hil run``: fly a run (or ``--repeat N`` runs) and leave a complete run folder each.

The lifecycle itself is :mod:`hil.lifecycle.pair` (:func:`hil.lifecycle.pair.launch` for one run, a
:class:`hil.lifecycle.pair.ProcessPair` for many): this module is the command line around it. Before
anything starts, the whole configuration is checked (:func:`hil.lifecycle.plan.preflight`) and the
run folder claimed (:mod:`hil.rundir`): a bad option raises :class:`~hil.config.ConfigError`
naming it, and ``hil run`` exits 2 with that one line. If a process fails later, the
result carries that process's own last error line.

Run folder: ``config.json`` (re-run it with ``hil run --scenario DIR/config.json``),
``ports.json`` (the run's session: rig, ports and the key that binds the two ends,
readable by its owner only), ``plant_info.json`` (the plant's declared interface), ``params.json``
(learned parameters, when the policy has any), ``plant.parquet``, ``plant_rx.parquet``,
``controller.parquet``, ``plant.log`` / ``controller.log`` (each end's own output),
``clock_sync.json`` (with a controller on another host), ``run.json`` (how it ended), then
what ``hil report`` writes (``metrics.json``, plots, ``report.md``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from hil import rundir
from hil.config import FIELDS, ConfigError, RunConfig, from_mapping, load_scenario, resolve_link
from hil.lifecycle.pair import ProcessPair, RunResult
from hil.lifecycle.plan import preflight
from hil.lifecycle.session import Ends
from hil.signals import AS_PLANNED, describe, exit_code

HELP = "run a plant process and a controller process over Zenoh / CAN, then write the report"


# -- CLI -------------------------------------------------------------------------------
def add_run_options(parser) -> None:
    parser.add_argument("--scenario", help="TOML scenario (or a run's config.json); options below override it")
    parser.add_argument("--task", metavar="TASK", help="a registered task (hil tasks lists them: cargo, ground, rendezvous, "
                        "quadruped and any installed package's) or 'package.module:name'")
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
    parser.add_argument("--zenoh-config", dest="zenoh_config", help="Zenoh JSON5 settings for both ends, under the run's endpoints (docs/deploy.md)")
    parser.add_argument("--zenoh-protocol", dest="zenoh_protocol", choices=("tcp", "udp"),
                        help="the Zenoh link's transport (udp: a cut link loses, but never delivers stale; docs/deploy.md)")
    parser.add_argument("--zenoh-lease-ms", dest="zenoh_lease_ms", type=int, metavar="MS",
                        help="the Zenoh session's lease (default: 10 s over tcp, 1000 ms over udp)")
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
    parser.add_argument("--link-ports", dest="link_ports", metavar="LO-HI",
                        help="the ports this host's end of the links listens on, for a firewall (default: any free)")
    parser.add_argument("--clock", help="the controller's clock against the plant's, e.g. offset=5ms,drift=50ppm "
                                        "(hil report aligns the logs)")
    parser.add_argument("--can-profile", dest="can_profile",
                        help="how messages become CAN frames: dbc (default, the project's DBC) or dronecan "
                             "(DroneCAN transfers, docs/dronecan.md)")
    parser.add_argument("--plant-node-id", dest="plant_node_id", type=int, help="the plant's DroneCAN node ID (default 10)")
    parser.add_argument("--controller-node-id", dest="controller_node_id", type=int,
                        help="the controller's DroneCAN node ID (default 20)")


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
                             "plant and one controller process (hil.lifecycle.pair)")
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

    options = getattr(args, "_options", {})
    try:
        if args.repeat < 1:
            raise ValueError(f"--repeat {args.repeat}: expected a positive number of runs")
        if args.resume and args.repeat == 1:
            raise ValueError("--resume: continues a --repeat series; expected --repeat N with N > 1")
        cfg = resolve_link(config_from_args(args), same_host_harness=False)  # a run that shows the transport
        ends = Ends.of(cfg)  # a malformed --controller-at / --plant-at, a bad key: refused before anything
        out = Path(args.out)
        if args.repeat > 1:
            series = rundir.claim_series(out, args.repeat, cfg.to_dict(), overwrite=args.overwrite, resume=args.resume)
        else:
            left = rundir.claim(out, overwrite=args.overwrite)
        preflight(cfg)
        params = params_for(cfg, progress=True)
        # a remote node that refuses this launcher: refused here; the runs it kept are taken (a line each)
        pair = ProcessPair(ends=ends).start()
    except ValueError as exc:  # ConfigError, or a params file that is not what it should be
        print(f"error: {with_option(str(exc), options)}", file=sys.stderr)
        return 2
    try:
        with pair:
            if args.repeat > 1:
                _say_left(series.left, out)
                return _repeat(pair, cfg, series, args.repeat, params, report=not args.no_report)
            _say_left(left, out)
            result = pair.run(cfg, out, params=params, progress=True, report=not args.no_report, reraise=False, checked=True)
    except ConfigError as exc:  # a node that cannot fly the run refused it before either end started it
        print(f"error: {exc}", file=sys.stderr)
        return 2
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
