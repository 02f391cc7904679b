"""``hil bench sessions``: many short lockstep runs, a new pair of processes per run against one
persistent pair (:mod:`hil.lifecycle.pair`), in the same command.

The runs are cargo deliveries flown by Convex Sum with its learned θ (learned first if the
cache has none), each from the start state its seed gives, in lockstep over shared memory
(both ends are the bench's own, on this host; ``--link`` picks another), without
a report (``--report`` adds one to every run of both arms). The two arms alternate run by
run so that the machine's load falls on both alike: run ``i`` is flown by ``hil.lifecycle.pair.launch``
(two new processes) and by one :class:`~hil.lifecycle.pair.ProcessPair` kept for the whole bench.
Reported: each arm's runs per minute (runs over the sum of their wall times, launcher
side, from the call to its return; the pair's arm also pays for starting the pair), the ratio pair / new, and whether every run's logs are
the same in both arms (every column but wall-clock stamps, bit for bit).

``--baseline-rev REV`` adds a third arm: the same runs flown by the launcher of an older
revision of this checkout (``git archive REV``, unpacked beside the bench), called run after
run from one long-lived worker process of that revision, as its experiments called it. The
worker gets the same θ and the same configuration, over Zenoh (a revision before the shm
link has no other); its runs are timed from this side (request
to answer) and checked to complete, and whether their logs match today's is reported, not
required (an older revision may differ in bits). Issue 15's throughput target is measured
against ``--baseline-rev c451ac8``, the harness before persistent sessions.

``--vs-command N`` then flies N trials the way an experiment flies them
(:func:`hil.experiments.trials.fly_two_process`: this process's shared pair, the link the
trial resolves, ``hil report``'s metrics) alternating with the same trials as standalone
``hil run --scenario TRIAL.json`` commands (a new interpreter, Zenoh unless asked, the
report), and reports the trial's wall time over the command's.

Re-run: ``hil bench sessions [--trials 100] [--duration 15] [--link shm] [--baseline-rev c451ac8]
[--vs-command 10] [--out FILE]``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from hil.signals import AS_PLANNED

PLANNED = AS_PLANNED + ("completed",)  # an older revision's launcher said "completed" for both
HELP = "throughput of many short lockstep runs: a new pair of processes per run vs one persistent pair"


def add_arguments(parser) -> None:
    parser.add_argument("--trials", type=int, default=100, help="runs per arm")
    parser.add_argument("--duration", type=float, default=15.0, help="simulated seconds per run")
    parser.add_argument("--policy", default="convex-sum")
    parser.add_argument("--report", action="store_true", help="build every run's report (both arms)")
    parser.add_argument("--link", choices=("zenoh", "can", "both", "shm"),
                        help="the link of the new and the pair arm (default: shm, both ends on this host)")
    parser.add_argument("--out", help="write the results as JSON here")
    parser.add_argument("--keep", help="keep the run folders under this directory")
    parser.add_argument("--vs-command", type=int, default=0, metavar="N",
                        help="also fly N trials as an experiment does against the same as standalone `hil run` commands")
    parser.add_argument("--baseline-rev", metavar="REV",
                        help="also fly every run with the launcher of this git revision (e.g. c451ac8)")


# The baseline worker: the revision's own launcher, one run per request line, in one process.
_BASELINE_WORKER = r"""
import json, sys
from pathlib import Path
from hil.config import RunConfig
from hil.lifecycle.pair import launch
params = json.loads(sys.stdin.readline())
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    req = json.loads(line)
    try:
        r = launch(RunConfig(**req["config"]), Path(req["run_dir"]), params=params, report=req["report"], plots=False)
        print(json.dumps({"stopped_by": r.stopped_by, "error": r.child_error}), flush=True)
    except Exception as exc:  # this revision cannot fly the run: say why, one line
        print(json.dumps({"stopped_by": None, "error": f"{type(exc).__name__}: {exc}"}), flush=True)
"""


class BaselineWorker:
    """A process of an older revision that flies runs with that revision's ``launch``."""

    def __init__(self, revision: str, folder: Path) -> None:
        """Unpack ``revision``'s tree (ValueError if git cannot); :meth:`start` starts the worker."""
        from hil.bench.revision import CHECKOUT

        tree = folder / f"rev-{revision}"
        tree.mkdir(parents=True)
        archive = folder / "rev.tar"
        try:
            with archive.open("wb") as out:
                subprocess.run(["git", "archive", "--format=tar", revision], cwd=CHECKOUT, check=True, stdout=out,
                               stderr=subprocess.PIPE)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = (getattr(exc, "stderr", b"") or b"").decode(errors="replace").strip() or exc
            raise ValueError(f"--baseline-rev={revision!r}: git cannot archive it from {CHECKOUT} ({detail})") from None
        with tarfile.open(archive) as tar:
            tar.extractall(tree, filter="data")
        archive.unlink()
        self.revision, self.tree, self.proc = revision, tree, None

    def start(self, params: dict | None) -> None:
        env = {**os.environ, "PYTHONPATH": str(self.tree)}
        tree, revision = self.tree, self.revision
        self.proc = subprocess.Popen([sys.executable, "-c", _BASELINE_WORKER], cwd=tree, env=env, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._ask(params)
        if "ready" not in self._answer():
            raise RuntimeError(f"the {revision} worker did not start")

    def _ask(self, obj) -> None:
        self.proc.stdin.write(json.dumps(obj) + "\n")
        self.proc.stdin.flush()

    def _answer(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.revision} worker exited (rc {self.proc.wait()})")
        return json.loads(line)

    def run(self, config: dict, run_dir: Path, report: bool) -> dict:
        """Fly the run ``config`` (RunConfig fields that revision's RunConfig takes) into ``run_dir``:
        ``{"stopped_by", "error"}``."""
        self._ask({"config": config, "run_dir": str(run_dir), "report": report})
        return self._answer()

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def same_logs(a: Path, b: Path) -> bool:
    """Whether two run folders hold the same logs but for wall-clock stamps, bit for bit."""
    from hil import logs

    ra, rb = logs.load(a), logs.load(b)
    for name in ("plant", "plant_rx", "controller"):
        da, db = getattr(ra, name), getattr(rb, name)
        cols = [c for c in da.columns if not c.endswith("_ns") and not (c.startswith("t_") and "sim" not in c)]
        if list(da.columns) != list(db.columns) or not da[cols].equals(db[cols]):
            return False
    return True


def main(args) -> int:
    from hil.config import RunConfig, resolve_link
    from hil.learn import params_for

    if args.trials < 1 or args.duration <= 0:
        print(f"error: --trials {args.trials} / --duration {args.duration}: expected at least 1 run of a positive "
              "duration", file=sys.stderr)
        return 2
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hil-bench-sessions-"))
    settings = {"task": "cargo", "policy": args.policy, "mode": "lockstep", "duration_s": args.duration,
                "link": "zenoh", "realtime_sched": False}  # what every revision's RunConfig takes
    try:
        # the new and the pair arm: the bench starts both ends on this host, so shm unless --link says
        settings["link"] = resolve_link(RunConfig(**{**settings, "link": args.link}), same_host_harness=True).link
        base = RunConfig(**settings)
        baseline = BaselineWorker(args.baseline_rev, root / "baseline") if args.baseline_rev else None
    except ValueError as exc:  # a bad --policy (ConfigError), or a revision git cannot archive
        print(f"error: {exc}", file=sys.stderr)
        rc = 2
    else:
        try:
            params = params_for(base, progress=True)
            rc = _fly_arms(args, root, settings, params, baseline)
            if rc == 0 and args.vs_command > 0:
                rc = trial_vs_command(args, root / "vs-command", params)
        finally:
            if baseline:
                baseline.close()
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)
    return rc


def trial_vs_command(args, root: Path, params: dict) -> int:
    """``args.vs_command`` trials flown as an experiment flies them against the same trials as
    standalone ``hil run`` commands, alternating; prints and returns 0 when every run completed."""
    import statistics

    from hil.experiments.trials import Trial, fly_two_process, run_config, start_states

    starts = start_states("cargo", args.vs_command, seed=0)
    walls: dict[str, list[float]] = {"trial": [], "command": []}
    links = {}
    for i, x0 in enumerate(starts):
        trial = Trial(task="cargo", stage="lockstep", policy=args.policy, theta=tuple(params.get("theta", ())), trial=i,
                      x0=tuple(float(v) for v in x0), seed=i,
                      horizon_s=args.duration, params=params, realtime_sched=False)
        extra = {"link": args.link} if args.link else {}
        for arm in (("trial", "command") if i % 2 == 0 else ("command", "trial")):
            run_dir = root / arm / f"run-{i:03d}"
            t0 = time.monotonic()
            if arm == "trial":
                row = fly_two_process(trial, run_dir, **extra)
                ok = row["stopped_by"] in PLANNED and not row["error"]
            else:
                scenario = root / f"trial-{i:03d}.json"
                scenario.parent.mkdir(parents=True, exist_ok=True)
                d = run_config(trial, **extra).to_dict()
                if not args.link:
                    d.pop("link")  # not asked: what `hil run` flies then (Zenoh)
                scenario.write_text(json.dumps(d))
                (root / "params.json").write_text(json.dumps(params))
                r = subprocess.run([sys.executable, "-m", "hil", "run", "--scenario", str(scenario), "--params",
                                    str(root / "params.json"), "--out", str(run_dir)], capture_output=True, text=True)
                ok = r.returncode == 0
            walls[arm].append(time.monotonic() - t0)
            if not ok:
                print(f"error: trial {i} ({arm}) did not complete; see {run_dir}", file=sys.stderr)
                return 1
            links[arm] = json.loads((run_dir / "config.json").read_text())["link"]
    med = {arm: statistics.median(w) for arm, w in walls.items()}
    ratio = med["trial"] / med["command"]
    print(f"a lockstep trial inside an experiment ({links['trial']}, the shared pair, metrics) against the same trial "
          f"as a standalone `hil run` ({links['command']}, new processes, report), {args.vs_command} each, median wall: "
          f"{med['trial']:.2f} s vs {med['command']:.2f} s, ratio {ratio:.2f} (target <= 0.2)")
    args.vs_command_result = {"median_wall_s": med, "ratio": ratio, "links": links, "walls_s": walls}
    if args.out:
        out = Path(args.out)
        data = json.loads(out.read_text()) if out.exists() else {}
        out.write_text(json.dumps({**data, "trial_vs_command": args.vs_command_result}, indent=2) + "\n")
    return 0


def _fly_arms(args, root: Path, settings: dict, params, baseline: BaselineWorker | None) -> int:
    from hil.config import RunConfig
    from hil.lifecycle.pair import launch
    from hil.lifecycle.pair import ProcessPair

    if baseline:
        try:
            baseline.start(params)
            # the worker's first run pays for its imports, as the pair's start does: fly one untimed
            first = baseline.run({**settings, "link": "zenoh", "seed": 10**6}, root / "baseline" / "warm-up", args.report)
        except RuntimeError as exc:  # the worker died: that revision cannot run here
            first = {"stopped_by": None, "error": str(exc)}
        if first["stopped_by"] not in PLANNED:
            print(f"error: --baseline-rev={args.baseline_rev!r}: its launcher cannot fly the bench's run "
                  f"({first['stopped_by'] or 'refused'}: {first['error']})", file=sys.stderr)
            return 2
    arms = ["new", "pair"] + ([args.baseline_rev] if baseline else [])
    walls = {arm: [] for arm in arms}
    same = same_as_baseline = 0
    t_pair_start = time.monotonic()
    with ProcessPair() as pair:
        pair_start_s = time.monotonic() - t_pair_start
        for i in range(args.trials):
            cfg = RunConfig(**settings, seed=i)
            dirs = {}
            for arm in arms[i % len(arms):] + arms[:i % len(arms)]:  # each arm goes first in turn
                run_dir = root / arm / f"run-{i:03d}"
                t0 = time.monotonic()
                if arm == "new" or arm == "pair":
                    fly = launch if arm == "new" else pair.run
                    r = fly(cfg, run_dir, params=params, report=args.report, plots=False)
                    stopped, error = r.stopped_by, r.child_error
                else:
                    answer = baseline.run({**settings, "link": "zenoh", "seed": i}, run_dir, args.report)
                    stopped, error = answer["stopped_by"], answer["error"]
                walls[arm].append(time.monotonic() - t0)
                if stopped not in PLANNED:
                    print(f"error: run {i} ({arm}) stopped: {stopped} {error or ''}")
                    return 1
                dirs[arm] = run_dir
            same += same_logs(dirs["new"], dirs["pair"])
            if baseline:
                same_as_baseline += same_logs(dirs[args.baseline_rev], dirs["pair"])
            if (i + 1) % 10 == 0 or i + 1 == args.trials:
                print(f"{i + 1} of {args.trials}: " + ", ".join(f"{a} {sum(walls[a]):.1f} s" for a in arms), flush=True)
        starts = dict(pair.starts)
    total = {arm: sum(w) for arm, w in walls.items()}
    total["pair"] += pair_start_s  # the pair's start is its cost too
    per_min = {arm: 60.0 * len(walls[arm]) / total[arm] for arm in walls}
    load = os.getloadavg()
    results = {
        "trials": args.trials, "duration_s": args.duration, "policy": args.policy, "report": args.report,
        "link": settings["link"],
        "runs_per_min": per_min, "ratio_pair_over_new": per_min["pair"] / per_min["new"],
        "wall_s": total, "pair_start_s": pair_start_s,
        "processes_started_by_pair": starts, "same_logs": same,
        "load_average": load,
    }
    if baseline:
        results.update({"baseline_rev": args.baseline_rev,
                        "ratio_pair_over_baseline": per_min["pair"] / per_min[args.baseline_rev],
                        "same_logs_as_baseline": same_as_baseline})
    print(f"{'arm':8} {'runs':>5} {'wall s':>8} {'runs/min':>9}")
    for arm in arms:
        print(f"{arm:8} {len(walls[arm]):5d} {total[arm]:8.1f} {per_min[arm]:9.1f}")
    print(f"link of the new and the pair arm: {settings['link']}" + (", the baseline's: zenoh" if baseline else ""))
    print(f"throughput pair / new: {results['ratio_pair_over_new']:.2f}x (the pair's own start, {pair_start_s:.1f} s, "
          f"counted; processes it started: {starts}); same logs: {same} of {args.trials}; "
          f"load average {load[0]:.2f} at the end")
    if baseline:
        print(f"throughput pair / {args.baseline_rev}'s launcher: {results['ratio_pair_over_baseline']:.2f}x "
              f"(its worker's import and first run not counted); its logs the same as the pair's: "
              f"{same_as_baseline} of {args.trials}")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    return 0 if same == args.trials else 1
