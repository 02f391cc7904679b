"""The pytest plugin, used the way a user would: a test suite in a fresh folder, with its own
controller module, that only uses the public API (the ``hil_run`` fixture and ``expect``)."""

from __future__ import annotations

import textwrap

USER_CONTROLLER = textwrap.dedent(
    '''
    import numpy as np

    class Hover:
        """PD on position, the user's own controller."""

        def reset(self, info):
            self.lo, self.hi = np.asarray(info["cmd_lo"]), np.asarray(info["cmd_hi"])

        def act(self, observation, t_s):
            return np.clip(-1.2 * observation[0:3] - 1.8 * observation[3:6], self.lo, self.hi)

    class Sluggish(Hover):
        """Misses its 20 ms deadline on every tenth tick."""

        def act(self, observation, t_s):
            import time
            if round(t_s * 50) % 10 == 9:
                time.sleep(0.05)
            return super().act(observation, t_s)
    '''
)

USER_TESTS = textwrap.dedent(
    '''
    import pytest
    from hil.pytest_plugin import assert_no_lost_messages

    START = (0.3, 0.0, 0.2, 0, 0, 0, 0, 0, 0, 0)

    def test_hover_holds_its_deadlines(hil_run):
        result = hil_run(task="cargo", controller="my_ctrl:Hover", duration_s=1.0, start_state=START)
        result.expect(deadline_miss_rate=0.0, no_lost_messages=True, no_failsafe=True)
        assert_no_lost_messages(result)
        assert len(result.run.plant) == 50
        assert result.run_dir.exists()

    def test_sluggish_is_caught(hil_run):
        result = hil_run(task="cargo", controller="my_ctrl:Sluggish", duration_s=1.0, start_state=START)
        result.expect(deadline_miss_rate=0.0)
    '''
)


def test_a_user_suite_passes_and_fails_with_the_figures(pytester):
    pytester.makepyfile(my_ctrl=USER_CONTROLLER, test_user=USER_TESTS)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", timeout=300)
    result.assert_outcomes(passed=1, failed=1)
    out = result.stdout.str()
    # the failure quotes the measured figures and the run folder
    assert "deadline_miss_rate 0.1 > 0.0 (5 misses in 50 ticks)" in out
    assert "run folder" in out and "hil-run" in out
    # run folders are cleaned up after each test
    assert not list(pytester.path.glob("**/plant.parquet"))


def test_keep_runs_keeps_the_folder(pytester):
    pytester.makepyfile(my_ctrl=USER_CONTROLLER, test_user=USER_TESTS)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--hil-keep-runs", "-k", "holds", timeout=300)
    result.assert_outcomes(passed=1, deselected=1)
    assert len(list(pytester.path.glob("**/hil-run[0-9]*/plant.parquet"))) == 1


PID_TESTS = textwrap.dedent(
    '''
    from transport.tick_log import read_header

    START = (0.3, 0.0, 0.2, 0, 0, 0, 0, 0, 0, 0)

    def test_two_runs(hil_run):
        runs = [hil_run(task="cargo", controller="my_ctrl:Hover", duration_s=0.4, start_state=START) for _ in range(2)]
        pids = [(read_header(r.run_dir / "plant.parquet")["pid"], read_header(r.run_dir / "controller.parquet")["pid"])
                for r in runs]
        same = pids[0] == pids[1]
        print(f"SAME_PROCESSES={same}")
        assert runs[0].run.plant.equals(runs[1].run.plant.assign(**{c: runs[0].run.plant[c] for c in runs[0].run.plant
                                                                      if c.endswith("_ns")}))
    '''
)


def test_a_session_flies_its_runs_with_one_pair_of_processes_unless_told_otherwise(pytester):
    pytester.makepyfile(my_ctrl=USER_CONTROLLER, test_pids=PID_TESTS)
    shared = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-s", timeout=300)
    shared.assert_outcomes(passed=1)
    assert "SAME_PROCESSES=True" in shared.stdout.str()
    fresh = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-s", "--hil-fresh-processes", timeout=300)
    fresh.assert_outcomes(passed=1)
    assert "SAME_PROCESSES=False" in fresh.stdout.str()


def test_a_suite_flies_its_controller_on_a_node_with_hil_controller_at(pytester):
    """A user suite with every controller on a node (here on this host; across hosts in
    tests/hil/test_nodes.py): the node has the user's controller module, the launcher its tests."""
    from hil.lifecycle.session import new_key
    from tests.hil.nodes import NodeProc

    pytester.makepyfile(my_ctrl=USER_CONTROLLER, test_user=textwrap.dedent(
        '''
        START = (0.3, 0.0, 0.2, 0, 0, 0, 0, 0, 0, 0)

        def test_hover_flies_on_the_node(hil_run):
            result = hil_run(task="cargo", controller="my_ctrl:Hover", duration_s=1.0, start_state=START)
            result.expect(no_lost_messages=True, no_failsafe=True)
            assert len(result.run.plant) == 50 and result.run.config["controller_at"]

        def test_sluggish_is_caught_on_the_node(hil_run):
            result = hil_run(task="cargo", controller="my_ctrl:Sluggish", duration_s=1.0, start_state=START)
            result.expect(deadline_miss_rate=0.0)
        '''))
    key = new_key(pytester.path / "pair.key")
    node = NodeProc("controller", "tcp/127.0.0.1:0", key, pytester.path / "home", cwd=pytester.path)
    try:
        result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--hil-controller-at", node.at, "--hil-key", str(key),
                                               timeout=300)
    finally:
        log = node.stop()
    result.assert_outcomes(passed=1, failed=1)
    assert "test_sluggish_is_caught_on_the_node" in result.stdout.str() and "misses in 50 ticks" in result.stdout.str()
    assert log.count("paired with the launcher") == 2  # both tests' runs flew on the node
