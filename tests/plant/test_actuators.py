"""The actuator model (plant/actuators.py): exact first-order lag, slew limit, saturation, presets;
and both realism models between a real world and a controller (step_through)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.actuators import PRESETS, Actuator, ActuatorConfig, step_through
from plant.sensors import PRESETS as SENSORS
from plant.sensors import Sensor


def step_response(cfg: ActuatorConfig, dt: float, n: int, u: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(y after each substep, input applied over each substep) for a step to ``u`` at t = 0."""
    act = Actuator(cfg, 1, dt)
    applied, ys = [], []
    for _ in range(n):
        applied.append(act.step([u])[0])
        ys.append(act.y[0])
    return np.array(ys), np.array(applied)


def test_ideal_returns_the_command_bit_for_bit() -> None:
    act = Actuator(PRESETS["ideal"], 3, 1e-3)
    assert act.ideal and PRESETS["ideal"].ideal
    rng = np.random.default_rng(0)
    for _ in range(100):
        u = rng.standard_normal(3) * 10.0 ** rng.integers(-300, 300, 3)
        u[0] = -0.0
        out = act.step(u)
        assert out.tobytes() == u.tobytes() and act.y.tobytes() == u.tobytes()


def test_step_response_reaches_one_minus_one_over_e_at_tau() -> None:
    tau, dt = 0.08, 1e-3
    y, _ = step_response(ActuatorConfig(tau_s=tau), dt, 400)
    assert y[79] == pytest.approx(1.0 - math.exp(-1.0), abs=1e-12)  # after 80 substeps: t = tau
    t = dt * np.arange(1, 401)
    assert np.allclose(y, 1.0 - np.exp(-t / tau), rtol=0, atol=1e-12)


def test_the_lag_does_not_depend_on_the_physics_rate() -> None:
    cfg = ActuatorConfig(tau_s=0.05)
    fine, _ = step_response(cfg, 1e-3, 100)
    coarse, _ = step_response(cfg, 1 / 240, 24)
    assert coarse[-1] == pytest.approx(fine[-1], abs=1e-12)  # both at t = 0.1 s


def test_the_applied_input_delivers_the_continuous_impulse() -> None:
    tau, dt, n = 0.08, 1e-3, 300
    _, applied = step_response(ActuatorConfig(tau_s=tau), dt, n)
    T = n * dt
    assert applied.sum() * dt == pytest.approx(T - tau * (1 - math.exp(-T / tau)), abs=1e-12)
    assert np.all(np.diff(applied) > 0) and 0 < applied[0] < 1 - math.exp(-dt / tau)


def test_a_rate_limit_ramps_exactly_and_holds_the_target() -> None:
    r, dt = 5.0, 1e-3
    y, applied = step_response(ActuatorConfig(rate_limit=r), dt, 300, u=1.0)
    t = dt * np.arange(1, 301)
    assert np.allclose(y, np.minimum(r * t, 1.0), atol=1e-12)  # reaches 1 at 0.2 s, then holds
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], y]))) <= r * dt + 1e-15)
    assert applied[0] == pytest.approx(r * dt / 2)


def test_a_rate_limited_lag_slews_then_decays_as_the_closed_form_says() -> None:
    tau, r, dt = 0.08, 10.0, 1e-3  # a unit step: slew until the error is r·tau = 0.8, i.e. for 20 ms
    y, _ = step_response(ActuatorConfig(tau_s=tau, rate_limit=r), dt, 300)
    t = dt * np.arange(1, 301)
    t1 = (1.0 - r * tau) / r
    expected = np.where(t <= t1, r * t, 1.0 - r * tau * np.exp(-(t - t1) / tau))
    assert np.allclose(y, expected, atol=1e-12)
    slopes = np.diff(np.concatenate([[0.0], y])) / dt
    assert slopes.max() <= r + 1e-9


def test_saturation_holds_whatever_is_commanded() -> None:
    act = Actuator(ActuatorConfig(tau_s=0.02, limit=3.0), 2, 1e-3)
    for k in range(500):
        out = act.step([100.0, -100.0] if k < 250 else [-7.0, 2.5])
        assert np.all(np.abs(out) <= 3.0) and np.all(np.abs(act.y) <= 3.0)
    assert act.y == pytest.approx([-3.0, 2.5], abs=1e-3)
    act.reset([50.0, 0.0])
    assert act.y.tolist() == [3.0, 0.0]


rates = st.floats(0.5, 100.0)
taus = st.floats(0.0, 0.3)


@settings(max_examples=60, deadline=None)
@given(tau=taus, r=st.one_of(st.just(math.inf), rates), u1=st.floats(-5, 5), u2=st.floats(-5, 5),
       n_fine=st.sampled_from([600, 1200]), n_coarse=st.sampled_from([60, 150, 200]))
def test_exact_in_any_step_size(tau, r, u1, u2, n_fine, n_coarse) -> None:
    """Over 0.6 s (u1 for 0.3 s, then u2) the realised input and the delivered impulse
    come out the same whatever the substep: the integration is exact, not an approximation
    that improves with smaller steps. And the same inputs give the same bits."""
    cfg = ActuatorConfig(tau_s=tau, rate_limit=r)

    def run(n: int) -> tuple[float, float, bytes]:
        act, dt, impulse, trace = Actuator(cfg, 1, 0.6 / n), 0.6 / n, 0.0, []
        for k in range(n):
            a = act.step([u1 if k < n // 2 else u2])[0]
            impulse += a * dt
            trace.append(a)
            assert abs(a) <= max(abs(u1), abs(u2)) + 1e-12
        return act.y[0], impulse, np.array(trace).tobytes()

    y_f, imp_f, bits_f = run(n_fine)
    y_c, imp_c, _ = run(n_coarse)
    assert y_c == pytest.approx(y_f, abs=1e-9)
    assert imp_c == pytest.approx(imp_f, abs=1e-9)
    assert run(n_fine)[2] == bits_f


def test_per_channel_overrides_and_errors() -> None:
    act = Actuator(ActuatorConfig(), 3, 1e-3, tau_s=[0.08, 0.08, 0.03])
    for _ in range(30):
        act.step([1.0, 1.0, 1.0])
    y = act.y
    assert y[0] == y[1] == pytest.approx(1 - math.exp(-0.03 / 0.08), abs=1e-12)
    assert y[2] == pytest.approx(1 - math.exp(-1.0), abs=1e-12)
    with pytest.raises(ValueError, match=r"tau_s has shape \(2,\): expected a number or \(3,\)"):
        Actuator(ActuatorConfig(), 3, 1e-3, tau_s=[0.1, 0.1])
    with pytest.raises(ValueError, match=r"u_cmd has 2 entries: expected 3"):
        act.step([1.0, 2.0])
    with pytest.raises(ValueError, match=r"Actuator.dt_s=0.0: expected a number in \(0, 60\]"):
        Actuator(ActuatorConfig(), 3, 0.0)


def test_presets_are_the_stated_values() -> None:
    hb, servo = PRESETS["hummingbird"], PRESETS["servo"]
    assert (hb.tau_s, hb.rate_limit, hb.limit) == pytest.approx((0.080, 9.81 * 3.0, 3.0))
    assert (servo.tau_s, servo.rate_limit, servo.limit) == (0.030, 5.0, 0.35)
    assert not hb.ideal and not servo.ideal


def test_spec_starts_from_the_preset_and_round_trips() -> None:
    cfg = ActuatorConfig.from_spec("preset=hummingbird,tau=100ms,rate=inf")
    assert cfg == ActuatorConfig(preset="hummingbird", tau_s=0.1, rate_limit=math.inf, limit=3.0)
    assert ActuatorConfig.from_spec(cfg.to_spec()) == cfg
    assert ActuatorConfig.from_spec("preset=servo,rate=300deg/s,limit=20deg") == ActuatorConfig(
        preset="servo", tau_s=0.03, rate_limit=math.radians(300), limit=math.radians(20))
    assert ActuatorConfig.from_spec("limit=2.5m/s^2").limit == 2.5 == ActuatorConfig.from_spec("limit=2.5").limit
    assert ActuatorConfig.from_spec("") == PRESETS["ideal"]
    assert PRESETS["servo"].to_spec() == "preset=servo"


@pytest.mark.parametrize("spec, message", [
    ("preset=dynamixel", r"preset='dynamixel': expected one of ideal, hummingbird, servo"),
    ("tau=80", r"tau='80': give a unit"),
    ("tau=-1ms", r"tau_s=-0.001: expected a number in \[0, 60\]"),
    ("rate=0", r"rate_limit=0.0: expected a number in \(0, inf\]"),
    ("limit=3furlongs", r"limit='3furlongs': unknown unit 'furlongs'"),
    ("limit=nan", r"limit=nan: expected a number"),
    ("lag=80ms", r"unknown key 'lag'.*preset, tau, rate, limit"),
])
def test_spec_errors_name_the_key_the_value_and_what_was_expected(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ActuatorConfig.from_spec(spec)


@settings(max_examples=50, deadline=None)
@given(preset=st.sampled_from(sorted(PRESETS)), tau=st.floats(0.0, 60.0, allow_subnormal=False),
       rate=st.one_of(st.just(math.inf), st.floats(1e-6, 1e6)), limit=st.one_of(st.just(math.inf), st.floats(1e-6, 1e6)))
def test_spec_round_trips_exactly(preset, tau, rate, limit) -> None:
    from dataclasses import replace

    cfg = replace(PRESETS[preset], tau_s=tau, rate_limit=rate, limit=limit)
    assert ActuatorConfig.from_spec(cfg.to_spec()) == cfg


# -- the models between a real world and a controller (step_through) ------------------


START = np.array([0.3, -0.2, 0.1, 0.0, 0.1, 0.0, 0.05, -0.03, 0.0, 0.1])


@pytest.fixture(scope="module")
def world():
    from plant.quadrotor import QuadrotorWorld

    w = QuadrotorWorld()
    yield w
    w.close()


def fly_closed_loop(world, sensor_cfg, actuator_cfg, seed: int, models: bool = True,
                    ticks: int = 100) -> tuple[bytes, bytes]:
    """A 50 Hz PD hover on what the sensor gives, through the actuator, driven as a lockstep
    plant loop would drive the models; returns the bits of the true and the sensed states."""
    world.reset(START)
    sensor = Sensor.for_world(sensor_cfg, world, seed=seed) if models else None
    actuator = Actuator.for_world(actuator_cfg, world) if models else None
    n_sub = 20
    u = np.zeros(3)
    truth, sensed = [], []
    for _ in range(ticks):
        if models:
            step_through(world, u, n_sub, actuator, sensor)
        else:
            world.step(u, n_sub / world.physics_hz)
        obs = world.observe()
        measured = obs
        if models:
            t = world.t_sim_s
            if sensor.due(t):
                sensor.sample(t, obs)
            got = sensor.read(t)
            measured = got[0] if got is not None else obs
        truth.append(obs.tobytes())
        sensed.append(measured.tobytes())
        u = np.clip(-2.0 * measured[0:3] - 2.5 * measured[3:6], -3.0, 3.0)
    return b"".join(truth), b"".join(sensed)


def test_ideal_models_fly_the_same_bits_as_no_models(world) -> None:
    bare_truth, _ = fly_closed_loop(world, SENSORS["ideal"], PRESETS["ideal"], seed=0, models=False)
    truth, sensed = fly_closed_loop(world, SENSORS["ideal"], PRESETS["ideal"], seed=0)
    assert truth == bare_truth and sensed == bare_truth


def test_a_sampled_ideal_sensor_splits_the_chunks_without_changing_the_physics(world) -> None:
    from dataclasses import replace

    world.reset(START)
    world.step([1.0, -0.5, 0.2], 0.1)
    chunked = world.observe()
    world.reset(START)
    sensor = Sensor.for_world(replace(SENSORS["ideal"], rate_hz=100.0), world)
    seg = step_through(world, [1.0, -0.5, 0.2], 100, Actuator.for_world(PRESETS["ideal"], world), sensor)
    assert world.observe().tobytes() == chunked.tobytes()
    assert seg.samples == 10 and sensor.stats()["samples"] == 10
    assert seg.applied_mean.tolist() == [1.0, -0.5, 0.2] and not seg.clipped


def test_all_presets_on_one_seed_gives_one_run_and_another_seed_another(world) -> None:
    a = fly_closed_loop(world, SENSORS["mocap"], PRESETS["hummingbird"], seed=1)
    b = fly_closed_loop(world, SENSORS["mocap"], PRESETS["hummingbird"], seed=1)
    c = fly_closed_loop(world, SENSORS["mocap"], PRESETS["hummingbird"], seed=2)
    assert a == b
    assert a[0] != c[0] and a[1] != c[1]  # the sensed noise differs, and so does the flight it steers
    bare_truth, _ = fly_closed_loop(world, SENSORS["ideal"], PRESETS["ideal"], seed=1, models=False)
    assert a[0] != bare_truth


def test_the_world_receives_the_lagged_input(world) -> None:
    world.reset(np.zeros(10))
    actuator = Actuator.for_world(PRESETS["hummingbird"], world)
    assert 2.0 < PRESETS["hummingbird"].rate_limit * 0.08  # a 2 m/s^2 step stays below the slew limit
    seg = step_through(world, [2.0, 0.0, 0.0], 80, actuator)  # 80 ms = tau
    assert seg.y_end[0] == pytest.approx(2.0 * (1 - math.exp(-1)), abs=1e-12)
    # what the world got: the mean of 2 (1 - exp(-t/tau)) over [0, tau], i.e. 2/e
    assert seg.applied_mean[0] == pytest.approx(2.0 / math.e, abs=1e-12)
    assert seg.substeps == 80 and seg.samples == 0
