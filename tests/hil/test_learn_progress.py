"""What learning says on the terminal: a line when it starts and one when it ends (a bar too when
stderr is a terminal), and on a cache hit the file, task, policy and key it used."""

from __future__ import annotations

import io
import json
import shutil

import pytest

from hil import learn_lmdp
from hil.cli import main
from hil.config import RunConfig
from hil.learn import LearnSettings, cache_path, cached_params, params_for, stderr_line, store_params

TINY = ["--states", "200", "--max-iterations", "4", "--window", "2"]
TINY_SETTINGS = LearnSettings(states_per_iteration=200, max_iterations=4, window=2)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _key(path) -> str:
    return path.stem.rsplit("-", 1)[1]


def test_hil_learn_says_it_learns_then_names_the_cached_file_it_used(cache, capsys):
    path = cache_path("cargo", "manhattan", TINY_SETTINGS)
    rc = main(["learn", "--task", "cargo", "--policy", "manhattan", *TINY])
    out = capsys.readouterr().out
    stable = json.loads(path.read_text())["stable"]
    assert rc == (0 if stable else 1)
    assert f"learning manhattan parameters for cargo with CAFVI, at most 4 iterations (cached afterwards as {path})..." in out
    assert "learned in " in out and "4 iterations" in out
    assert "using cached" not in out

    rc = main(["learn", "--task", "cargo", "--policy", "manhattan", *TINY])
    out = capsys.readouterr().out
    assert rc == (0 if stable else 1)
    assert f"using cached parameters: task cargo, policy manhattan, key {_key(path)}: {path}" in out
    assert "learning manhattan" not in out


def test_without_a_terminal_a_run_gets_start_and_end_lines_on_stderr_and_no_bar(cache, capsys):
    cached_params("cargo", "convex-sum", TINY_SETTINGS, progress=True, announce=stderr_line)
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("learning convex-sum parameters for cargo") and lines[1].startswith("learned in ")
    assert "\r" not in err and "it/s" not in err  # no bar in a log file


def test_on_a_terminal_the_wait_shows_a_bar(cache, monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    params = cached_params("cargo", "axial-sum", TINY_SETTINGS, progress=True)
    bar = term.getvalue()
    assert "CAFVI" in bar and f"{params['iterations']}/4" in bar  # tqdm's bar, counting the iterations


def test_hil_run_says_which_cached_parameters_it_flies(cache, capsys):
    cfg = RunConfig(task="cargo", policy="convex-sum")
    path = cache_path(cfg.task, cfg.policy, LearnSettings())  # the key a run uses: the default settings
    store_params(path, cached_params("cargo", "convex-sum", TINY_SETTINGS))
    capsys.readouterr()
    params = params_for(cfg, progress=True)
    err = capsys.readouterr().err
    assert params == json.loads(path.read_text())
    assert err == f"using cached parameters: task cargo, policy convex-sum, key {_key(path)}: {path}\n"
    params_for(cfg)  # without progress (a library call): nothing on the terminal
    assert capsys.readouterr().err == ""


def test_the_quadruped_says_it_learns_every_lmdp_policy_and_then_names_the_cache(cache, capsys):
    settings = learn_lmdp.learn_settings(quick=True)
    path = cache_path("quadruped", "lmdp", settings)
    assert main(["learn", "--task", "quadruped", "--quick"]) == 0
    out = capsys.readouterr().out
    n = learn_lmdp.episodes_flown(settings)
    assert (f"learning every LMDP policy (lmdp-*) for quadruped: {n} episodes through the runtime loops "
            f"(cached afterwards as {path})...") in out
    learned = json.loads(path.read_text())
    assert f"learned in {learned['learn_s']:.1f} s from {n} episodes" in out
    assert learned["diagnostics"]["learning_episodes"] == n  # the bar's total is the episodes flown

    assert main(["learn", "--task", "quadruped", "--quick"]) == 0
    assert f"using cached parameters: task quadruped, policy every LMDP policy (lmdp-*), key {_key(path)}: {path}" in (
        capsys.readouterr().out)

    # hil run --policy lmdp-* reads the full budget's file: the same announcement names it
    full = cache_path("quadruped", "lmdp", learn_lmdp.learn_settings())
    shutil.copy(path, full)
    params_for(RunConfig(task="quadruped", policy="lmdp-scratch"), progress=True)
    assert capsys.readouterr().err == (f"using cached parameters: task quadruped, policy every LMDP policy (lmdp-*), "
                                       f"key {_key(full)}: {full}\n")


def test_an_experiments_cache_hit_names_its_file(cache, caplog):
    from hil.experiments.learning_cache import LearnJob, learn_job, learned_path

    job = LearnJob(task="cargo", policy="manhattan", seed=1, states_per_iteration=200, max_iterations=4, window=2, eval_trials=0)
    first = learn_job(job)
    assert first["cached"] is False and "cache_file" not in first
    with caplog.at_level("INFO", logger="hil.experiments.learning_cache"):
        again = learn_job(job)
    path = learned_path(job)
    assert again["cached"] is True and again["cache_file"] == str(path) and again["theta"] == first["theta"]
    assert (f"using cached parameters: task cargo, policy manhattan, learning seed 1, key {_key(path)}: {path}"
            in caplog.text)
