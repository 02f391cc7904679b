"""Each task's report: its own plots (with their own axes), and report.md holding at least
what the terminal says, from real two-process runs of every task."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from hil import logs, report
from hil.config import RunConfig
from hil.lifecycle.pair import launch

TASKS = ("cargo", "ground", "rendezvous", "quadruped")
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[+-]\d+)?")


@pytest.fixture(scope="module")
def task_runs(tmp_path_factory):
    runs = {}
    for task in TASKS:
        cfg = RunConfig(task=task, policy="zero", mode="lockstep", rate_hz=50.0, duration_s=1.0, link="zenoh", seed=1,
                        realtime_sched=False)
        r = launch(cfg, tmp_path_factory.mktemp(task) / "run", plots=False)
        assert r.ok
        runs[task] = r.run_dir
    return runs


EXPECTED_PLOTS = {  # what each built-in declares (plant.tasks, plant.quadruped_tasks), between the common plots
    "cargo": ("trajectory.png", "swing.png", "latency.png", "compute.png"),
    "ground": ("trajectory.png", "path.png", "latency.png", "compute.png"),
    "rendezvous": ("trajectory.png", "swing.png", "rendezvous.png", "latency.png", "compute.png"),
    "quadruped": ("trajectory.png", "landmarks.png", "hips.png", "latency.png", "compute.png"),
}


def test_each_task_gets_its_own_plots(task_runs):
    for task, run_dir in task_runs.items():
        m = report.build(run_dir)
        assert m["plots"] == list(EXPECTED_PLOTS[task]) == list(report.plot_names(task)), task
        md = (run_dir / "report.md").read_text()
        for name in report._DRAW:
            assert (run_dir / name).exists() == (name in m["plots"]), (task, name)
            assert (f"]({name})" in md) == (name in m["plots"]), (task, name)
    assert report.plot_names("no-such-task") == report.plot_names(None) == report.COMMON_PLOTS


def test_a_plot_the_task_no_longer_draws_is_not_left_beside_the_new_report(task_runs):
    run_dir = task_runs["quadruped"]
    (run_dir / "swing.png").write_bytes(b"an older report's plot")
    m = report.build(run_dir)
    assert "swing.png" not in m["plots"] and not (run_dir / "swing.png").exists()


def _labels(fig) -> list[tuple[str, str, str]]:
    return [(ax.get_title(), ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes]


def test_the_plots_are_labelled_with_the_tasks_own_quantities(task_runs):
    import matplotlib.pyplot as plt

    labels = {}
    for task, run_dir in task_runs.items():
        run = logs.load(run_dir)
        m = report.metrics(run)
        for name, fig in report.figures(run, m):
            labels[task, name] = _labels(fig)
            plt.close(fig)
    (title, x, y), = labels["cargo", "swing.png"]
    assert title.startswith("load swing") and (x, y) == ("simulated time (s)", "load angle (°)")
    assert labels["rendezvous", "swing.png"][0][2] == "load angle (°)"
    top, closing = labels["rendezvous", "rendezvous.png"]
    assert top[1:] == ("x (m)", "y (m)") and closing[1:] == ("simulated time (s)", "load to hand-over point (m)")
    (title, x, y), = labels["ground", "path.png"]
    assert "path to the goal" in title and (x, y) == ("x (m)", "y (m)")
    (title, x, y), = labels["quadruped", "landmarks.png"]
    assert title.startswith("position toward the landmarks") and (x, y) == ("x (m)", "y (m)")
    angles, offsets = labels["quadruped", "hips.png"]
    assert angles[0] == "hip angles" and angles[2] == "hip angle (°)" and offsets[1:] == ("simulated time (s)", "hip offset u (°)")
    for (task, name), axes in labels.items():  # no load where a task has none
        if task in ("ground", "quadruped"):
            assert not any("load" in text for ax in axes for text in ax), (task, name, axes)


def test_report_md_holds_every_figure_the_summary_prints(task_runs, tmp_path):
    # a realtime run over Zenoh and CAN adds the bus's, the harness's and the compute replay's lines
    cfg = RunConfig(task="cargo", policy="zero", mode="realtime", rate_hz=50.0, duration_s=1.0, link="both", seed=1,
                    realtime_sched=False)
    r = launch(cfg, tmp_path / "realtime", plots=False)
    assert r.ok
    for task, run_dir in {**task_runs, "cargo, realtime over both": r.run_dir}.items():
        m = report.build(run_dir, plots=False)
        terminal, md = report.summary_text(m), (run_dir / "report.md").read_text()
        missing = [n for n in NUMBER.findall(terminal) if n not in NUMBER.findall(md)]
        assert not missing, (task, missing, terminal)
        assert report.task_text(m).removeprefix("task: ") in md
    assert m["bus"] and m["harness_overhead_us"] and "CAN bus" in terminal and "harness overhead" in terminal


def test_the_quadruped_runs_terminal_lines_are_in_its_report(tmp_path):
    """As the issue found it: `hil run --task quadruped --policy lmdp-composite` printed the
    landmark figures that its report.md lacked."""
    hil = [sys.executable, "-m", "hil"]
    params = tmp_path / "q.json"
    subprocess.run(hil + ["learn", "--task", "quadruped", "--quick", "--out", str(params)], check=True,
                   capture_output=True, timeout=300)
    out = tmp_path / "run"
    done = subprocess.run(hil + ["run", "--task", "quadruped", "--policy", "lmdp-composite", "--params", str(params),
                                 "--mode", "lockstep", "--duration", "3", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    task_line = next(line for line in done.stdout.splitlines() if line.startswith("task: "))
    assert "landmarks" in task_line and "g'" in task_line
    md = (out / "report.md").read_text()
    assert task_line.removeprefix("task: ") in md
    for i in (1, 2, 3):
        assert re.search(rf"\| landmark {i} \| at \(1\.5, -?0\.?\d*\) m, [0-9.]+ cm away at the end; terminal cost g_{i} [0-9.]+ \|", md), md
    assert "landmarks.png" in md and "hips.png" in md and "swing.png" not in md
