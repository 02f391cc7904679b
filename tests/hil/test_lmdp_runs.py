"""The quadruped's LMDP policies flown by the harness like CAFVI's: two processes, lockstep,
the CPG and hip servos on the robot side, the LMDP decisions in the controller process."""

from __future__ import annotations

import pytest

from controller.lmdp_controller import LMDP_POLICIES
from hil import config
from hil.config import ConfigError, RunConfig
from hil.lifecycle.pair import launch


@pytest.fixture(scope="module")
def params():
    from hil.learn_lmdp import learn

    return learn(seed=0, quick=True)


def test_the_run_config_knows_every_lmdp_policy():
    assert config.LMDP_POLICIES == LMDP_POLICIES


@pytest.mark.parametrize("policy", LMDP_POLICIES)
def test_each_lmdp_policy_flies_through_the_two_processes(tmp_path, params, policy):
    cfg = RunConfig(task="quadruped", policy=policy, mode="lockstep", rate_hz=10.0, physics_hz=250.0, duration_s=8.0,
                    link="zenoh", seed=1, realtime_sched=False)
    r = launch(cfg, tmp_path / policy, params=params, plots=False)
    m = r.metrics
    assert r.ok and m["controller_ticks"] == m["ticks"] == 80
    assert m["controller_errors"] == 0 and m["lost_messages"] == 0 and m["task_metrics_note"] is None
    extra = m["task_extra"]
    assert len(extra["distance_to_landmark_m"]) == 3 and m["final_distance_m"] == extra["distance_to_composite_target_m"]
    assert m["final_distance_m"] >= 0 and isinstance(m["completed"], bool)


def test_lmdp_decisions_are_exact_in_lockstep(tmp_path, params):
    import pandas as pd

    from hil import logs

    cfg = RunConfig(task="quadruped", policy="lmdp-composite", mode="lockstep", rate_hz=10.0, physics_hz=250.0,
                    duration_s=6.0, link="zenoh", seed=2, realtime_sched=False)
    a = logs.load(launch(cfg, tmp_path / "a", params=params, plots=False).run_dir)
    b = logs.load(launch(cfg, tmp_path / "b", params=params, plots=False).run_dir)
    cols = [c for c in a.plant.columns if c.startswith(("x_", "u_"))]
    pd.testing.assert_frame_equal(a.plant[cols], b.plant[cols])


def test_a_policy_for_another_task_is_refused_with_what_to_pass():
    with pytest.raises(ConfigError, match="use an LMDP policy"):
        RunConfig(task="quadruped", policy="convex-sum")
    with pytest.raises(ConfigError, match="--policy zero or your own --controller"):
        RunConfig(task="ground", policy="convex-sum")
