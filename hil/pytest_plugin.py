"""pytest plugin: test your controller in a two-process run, in a few lines.

Installed with the package and registered through the ``pytest11`` entry point, so it
is active in any test suite once the package is installed::

    def test_my_controller_keeps_its_deadlines(hil_run):
        result = hil_run(task="cargo", controller="mypkg.ctrl:MyController", duration_s=5)
        result.expect(completed=True, deadline_miss_rate=0.0, no_lost_messages=True, no_failsafe=True)

``hil_run(scenario=None, **options)`` starts the plant and controller processes exactly as
``hil run`` does (options are :class:`hil.config.RunConfig` fields; ``scenario`` is a
TOML/JSON scenario file they override) and returns a :class:`RunOutcome`. Runs are
**lockstep** by default, so the outcome is deterministic for a seed; pass
``mode="realtime"`` or run pytest with ``--hil-realtime`` to fly against the wall clock.
The runs of a test session are flown by one plant process and one controller process
(:class:`hil.lifecycle.pair.ProcessPair`, the ``hil_pair`` fixture), which cuts each short run's cost
to the run itself and leaves the same logs as new processes would (bit for bit in
lockstep); ``--hil-fresh-processes`` starts a new pair of processes for every run instead.
Both ends being on this host, the runs go through shared memory (``link="shm"``) unless the
options or the scenario name a link (or ``--hil-controller-at`` puts the controller elsewhere).
Both processes are stopped at the end of the session; a run's folder is deleted after its
test unless pytest is given ``--hil-keep-runs``.

Assertions quote the measured figures and the run folder when they fail:

- ``result.expect(...)`` with any of ``completed``, ``deadline_miss_rate`` (maximum),
  ``latency_p99_us`` (maximum), ``no_lost_messages``, ``no_failsafe``, ``max_failsafe_ticks``;
- or the single helpers ``assert_completed(result)``, ``assert_deadline_miss_rate(result, x)``,
  ``assert_latency_p99_us(result, y)``, ``assert_no_lost_messages(result)``,
  ``assert_no_failsafe(result)``.

``result.run`` is the :func:`hil.logs.load` view of the run (pandas DataFrames).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from hil.signals import describe


@dataclass
class RunOutcome:
    """What one ``hil_run`` produced: the run folder, its metrics and how it ended."""

    run_dir: Path
    metrics: dict
    stopped_by: str
    controller_died: bool
    exit_codes: dict
    _run: Any = field(default=None, repr=False)

    @property
    def run(self):
        """The run loaded with :func:`hil.logs.load` (plant, controller, joined DataFrames)."""
        if self._run is None:
            from hil import logs

            self._run = logs.load(self.run_dir)
        return self._run

    def _figures(self) -> str:
        m = self.metrics
        lat = m.get("latency_us") or {}
        return (
            f"ticks {m.get('ticks')}, deadline misses {m.get('deadline_misses')} "
            f"(rate {m.get('deadline_miss_rate')}), latency p50/p99/max {lat.get('p50')}/{lat.get('p99')}/{lat.get('max')} µs, "
            f"lost messages {m.get('lost_messages')}, failsafe ticks {m.get('failsafe_ticks')}, "
            f"task completed {m.get('completed')}, time to goal {m.get('time_to_goal_s')} s, run ended: {describe(self.stopped_by)}; "
            f"run folder {self.run_dir}"
        )

    def _fail(self, what: str) -> None:
        raise AssertionError(f"{what}\n  measured: {self._figures()}")

    def expect(self, *, completed: bool | None = None, deadline_miss_rate: float | None = None,
               latency_p99_us: float | None = None, no_lost_messages: bool = False,
               no_failsafe: bool = False, max_failsafe_ticks: int | None = None) -> RunOutcome:
        """Check all the given conditions, reporting every one that fails at once."""
        m = self.metrics
        failures = []
        if completed is not None and bool(m.get("completed")) != completed:
            failures.append(f"completed is {m.get('completed')}, expected {completed}")
        if deadline_miss_rate is not None:
            rate = m.get("deadline_miss_rate")
            if rate is None or rate > deadline_miss_rate:
                failures.append(f"deadline_miss_rate {rate} > {deadline_miss_rate} ({m.get('deadline_misses')} misses in {m.get('controller_ticks')} ticks)")
        if latency_p99_us is not None:
            p99 = (m.get("latency_us") or {}).get("p99")
            if p99 is None or p99 > latency_p99_us:
                failures.append(f"latency_us.p99 {p99} > {latency_p99_us}")
        if no_lost_messages and m.get("lost_messages") != 0:
            failures.append(f"lost_messages is {m.get('lost_messages')}, expected 0 ({m.get('lost')})")
        if no_failsafe and m.get("failsafe_ticks") != 0:
            failures.append(f"failsafe entered on {m.get('failsafe_ticks')} ticks, expected never")
        if max_failsafe_ticks is not None and (m.get("failsafe_ticks") or 0) > max_failsafe_ticks:
            failures.append(f"failsafe_ticks {m.get('failsafe_ticks')} > {max_failsafe_ticks}")
        if self.controller_died:
            failures.append(f"the controller process died (exit {self.exit_codes.get('controller')}); see {self.run_dir / 'controller.log'}")
        if failures:
            self._fail("hil run did not meet expectations:\n  - " + "\n  - ".join(failures))
        return self


def assert_completed(result: RunOutcome) -> None:
    result.expect(completed=True)


def assert_deadline_miss_rate(result: RunOutcome, at_most: float) -> None:
    result.expect(deadline_miss_rate=at_most)


def assert_latency_p99_us(result: RunOutcome, at_most: float) -> None:
    result.expect(latency_p99_us=at_most)


def assert_no_lost_messages(result: RunOutcome) -> None:
    result.expect(no_lost_messages=True)


def assert_no_failsafe(result: RunOutcome) -> None:
    result.expect(no_failsafe=True)


def pytest_addoption(parser) -> None:
    group = parser.getgroup("hil", "hil two-process runs")
    group.addoption("--hil-realtime", action="store_true", help="hil_run: realtime mode by default instead of lockstep")
    group.addoption("--hil-keep-runs", action="store_true", help="hil_run: keep run folders after the tests")
    group.addoption("--hil-fresh-processes", action="store_true",
                    help="hil_run: start a new plant and controller process for every run (default: one pair per session)")
    group.addoption("--hil-controller-at", metavar="tcp/ADDR:PORT",
                    help="hil_run: fly every run's controller on this node (hil node controller ...; docs/deploy.md)")
    group.addoption("--hil-key", metavar="FILE", help="hil_run: the pairing key of --hil-controller-at's node")


@pytest.fixture(scope="session")
def hil_pair(request, tmp_path_factory):
    """The session's :class:`hil.lifecycle.pair.ProcessPair` (None with ``--hil-fresh-processes``)."""
    if request.config.getoption("--hil-fresh-processes"):
        yield None
        return
    from hil.lifecycle.pair import ProcessPair

    with ProcessPair(tmp_path_factory.mktemp("hil-pair")) as pair:
        yield pair


@pytest.fixture
def hil_run(request, tmp_path_factory, hil_pair):
    """Factory: ``hil_run(scenario=None, **RunConfig options) -> RunOutcome`` (see the module docs)."""
    from hil.config import RunConfig, from_mapping, load_scenario, resolve_link
    from hil.lifecycle.pair import launch
    from hil.learn import params_for

    keep = request.config.getoption("--hil-keep-runs")
    default_mode = "realtime" if request.config.getoption("--hil-realtime") else "lockstep"
    remote = {k: v for k, v in (("controller_at", request.config.getoption("--hil-controller-at")),
                                ("key_file", request.config.getoption("--hil-key"))) if v}
    made: list[Path] = []

    def run(scenario: str | Path | None = None, *, plots: bool = False, **options) -> RunOutcome:
        base = load_scenario(scenario).to_dict() if scenario else RunConfig().to_dict()
        if "mode" not in options and not scenario:
            options["mode"] = default_mode
        options.setdefault("realtime_sched", options.get("mode", base.get("mode")) == "realtime")
        cfg = from_mapping({**base, **remote, **options}, source="hil_run options")
        # both ends this session's, on this host: shared memory unless a link is asked for
        cfg = resolve_link(cfg, same_host_harness=not (cfg.controller_at or cfg.plant_at))
        run_dir = tmp_path_factory.mktemp("hil-run")
        made.append(run_dir)
        # a controller on another host: each run pairs with its node (the session's pair is local)
        fly = launch if hil_pair is None or cfg.controller_at or cfg.plant_at else hil_pair.run
        result = fly(cfg, run_dir, params=params_for(cfg), plots=plots)
        return RunOutcome(run_dir, result.metrics or {}, result.stopped_by, result.controller_died, result.exit_codes)

    yield run
    if not keep:
        for d in made:
            shutil.rmtree(d, ignore_errors=True)
