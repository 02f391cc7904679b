"""The default CAFVI settings learn a flying θ on every learning seed (issue 18), guarded on a
learning seed where the former defaults (3,000 states, a 20-iterate window) learned a θ under
which Manhattan completed 0% of the cargo trials. The full measurement, 8 or more seeds x 3
policies x 100 trials, is ``hil bench learn --sweep`` (docs/cafvi-defaults.md)."""

from __future__ import annotations

import numpy as np
import pytest

from hil import learn
from hil.experiments import learning_cache, trials

STARTS = trials.start_states("cargo", 20, 0)  # the first 20 start states of `hil experiment cargo`
FORMER_DEFAULTS = learn.LearnSettings(states_per_iteration=3000, max_iterations=1500, tol=1e-3, window=20)


def completed_pct(policy: str, settings: learn.LearnSettings) -> float:
    params = learn.learn_params("cargo", policy, settings)
    assert params["stable"], params["verdict"]
    reached = trials.model_completion("cargo", policy, params["theta"], STARTS)
    return 100.0 * float(np.isfinite(reached).mean())


def test_manhattan_flies_with_the_defaults_where_the_former_defaults_did_not():
    # learning seed 0: the former defaults' θ completed 0% of 100 trials, the check must see that ...
    assert completed_pct("manhattan", FORMER_DEFAULTS) < 95.0
    # ... and the defaults' θ flies from the same seed
    assert completed_pct("manhattan", learn.LearnSettings(seed=0)) >= 95.0


def test_batched_model_trials_are_the_model_trials():
    theta = (-97.4, -1.0, -270.9, -1.12)
    reached = trials.model_completion("cargo", "manhattan", theta, STARTS[:2])
    for i, x0 in enumerate(STARTS[:2]):
        row = trials.model_trial(trials.Trial(task="cargo", stage="model", policy="manhattan", theta=theta, trial=i,
                                    x0=tuple(x0), seed=0, horizon_s=30.0))
        assert row["completed"] and row["time_to_goal_s"] == pytest.approx(reached[i], abs=1e-9)
    # a θ that does not hold the load (velocity weight too small) reaches nothing: NaN, not a time
    assert np.isnan(trials.model_completion("cargo", "manhattan", (-97.7, -0.5, -275.0, -1.25), STARTS[:2])).all()


def test_every_entry_point_learns_with_the_defaults():
    import argparse

    from hil.experiments import cargo, rendezvous

    defaults = learn.LearnSettings()
    for module in (learn, cargo, rendezvous):
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        args = parser.parse_args(["--out", "x"] if module is not learn else [])
        assert (args.states, args.max_iterations, args.window) == (
            defaults.states_per_iteration, defaults.max_iterations, defaults.window)
    job = learning_cache.LearnJob(task="cargo", policy="convex-sum", seed=3)
    assert job.settings() == learn.LearnSettings(seed=3)
    assert learn.cache_path("cargo", "convex-sum") == learn.cache_path("cargo", "convex-sum", learn.LearnSettings())
