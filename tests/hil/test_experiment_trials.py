"""The experiments' shared trial machinery: what a lockstep/realtime trial's row says when its
run left no usable logs."""

from __future__ import annotations

import pytest

from hil.experiments import trials

THETA = (-98.9, -1.86, -335.9, -2.55)
FIXED_START = (0.0, -3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class _Result:
    stopped_by = "plant exited"
    controller_died = False


@pytest.mark.parametrize("error", [ValueError("metrics: no ticks"), KeyError("t_sim_s"), OSError("disk full")])
def test_a_logless_trial_names_the_error_it_met(error, tmp_path, monkeypatch):
    """The row of a run whose logs could not be read names the exception's own type."""
    import hil.launch
    import hil.report

    monkeypatch.setattr(hil.launch, "launch", lambda cfg, run_dir, **kw: _Result())

    def build(run_dir, plots=False):
        raise error

    monkeypatch.setattr(hil.report, "build", build)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "plant.log").write_text("starting\nplant: boom\n")
    row = trials.run_trial(trials.Trial(task="cargo", stage="lockstep", policy="convex-sum", theta=THETA, trial=0,
                                        x0=FIXED_START, seed=0, horizon_s=1.0, run_dir=str(tmp_path / "run"),
                                        params={"theta": list(THETA)}))
    assert row["error"].startswith(f"{type(error).__name__}: ")
    assert "plant.log ends: plant: boom" in row["error"]
    assert not row["completed"] and row["stopped_by"] == "plant exited"
