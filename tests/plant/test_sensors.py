"""The sensor model (plant/sensors.py): sample rate, latency, noise, dropouts, seeds, presets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.sensors import PRESETS, ChannelNoise, Sensor, SensorConfig
from plant.tasks import CARGO_UNITS

DT = 1e-3  # physics substep, s (1 kHz)
QUADRUPED_UNITS = ("rad",) * 4 + ("m", "m")


def signal(t: float) -> np.ndarray:
    """A smooth 10-D cargo-like state, different in every channel."""
    return np.array([math.sin(t + i) * (1 + i) for i in range(10)])


def fly(sensor: Sensor, n_steps: int, x_of_t=signal, units_dim: int = 10) -> list:
    """Drive the sensor at every substep as the plant loop would; read at every substep."""
    out = []
    for j in range(n_steps):
        t = j * DT
        if sensor.due(t):
            sensor.sample(t, x_of_t(t))
        out.append(sensor.read(t))
    return out


def test_ideal_is_the_identity_bit_for_bit() -> None:
    sensor = Sensor(PRESETS["ideal"], CARGO_UNITS)
    assert PRESETS["ideal"].ideal and SensorConfig().ideal
    rng = np.random.default_rng(0)
    for j in range(200):
        x = rng.standard_normal(10) * 10.0 ** rng.integers(-300, 300, 10)
        x[j % 10] = -0.0  # adding 0.0 noise would turn this into +0.0
        assert sensor.sample(j * DT, x)
        got, t_sample = sensor.read(j * DT)
        assert got.tobytes() == x.tobytes() and t_sample == j * DT
    assert sensor.stats() == {"samples": 200, "dropped": 0, "reads": 200, "empty_reads": 0}


def test_a_latency_shifts_the_sensed_signal_by_exactly_that() -> None:
    cfg = SensorConfig(rate_hz=1000.0, latency_s=0.005)
    got = fly(Sensor(cfg, CARGO_UNITS), 100)
    assert got[:5] == [None] * 5  # nothing has arrived during the first 5 ms
    for j in range(5, 100):
        x, t_sample = got[j]
        assert t_sample == pytest.approx((j - 5) * DT, abs=1e-12)
        assert x.tobytes() == signal((j - 5) * DT).tobytes()


def test_the_sample_rate_holds_values_between_samples() -> None:
    cfg = SensorConfig(rate_hz=100.0)  # 100 Hz sensor on 1 kHz physics
    sensor = Sensor(cfg, CARGO_UNITS)
    got = fly(sensor, 1000)
    for j, (x, t_sample) in enumerate(got):
        held = (j // 10) * 10 * DT  # the newest 10 ms instant at or before t
        assert t_sample == pytest.approx(held, abs=1e-12)
        assert x.tobytes() == signal((j // 10) * 10 * DT).tobytes()
    assert sensor.stats()["samples"] == 100
    assert sensor.next_due_s() == pytest.approx(1.0)


def test_samples_land_on_the_first_substep_after_an_instant_when_rates_do_not_divide() -> None:
    sensor = Sensor(SensorConfig(rate_hz=300.0), ("kg",))
    taken = [j * DT for j in range(30) if sensor.sample(j * DT, [j * DT])]
    # instants at 0, 3.33, 6.67, 10 ms ... -> substeps 0, 4, 7, 10, 14, 17, 20, 24, 27 ms
    assert taken == pytest.approx([k * DT for k in (0, 4, 7, 10, 14, 17, 20, 24, 27)])


@settings(max_examples=40, deadline=None)
@given(rate_hz=st.sampled_from([50.0, 100.0, 200.0, 250.0, 500.0, 1000.0]),
       latency_ms=st.integers(0, 30), read_every=st.integers(1, 25))
def test_a_read_is_always_the_newest_sample_old_enough(rate_hz: float, latency_ms: int, read_every: int) -> None:
    """Whatever the rate, latency and read rate: the value read at t was sampled in
    (t − latency − period, t − latency], and it is the true value at its stamp."""
    cfg = SensorConfig(rate_hz=rate_hz, latency_s=latency_ms * 1e-3)
    sensor = Sensor(cfg, ("kg",))  # a unit without noise: the measurement is the true value
    period = 1.0 / rate_hz
    for j in range(400):
        t = j * DT
        sensor.sample(t, [t])
        if j % read_every:
            continue
        got = sensor.read(t)
        if t < latency_ms * 1e-3 - 1e-9:
            assert got is None
            continue
        x, t_sample = got
        assert x[0] == t_sample
        assert t - latency_ms * 1e-3 - period - 1e-9 < t_sample <= t - latency_ms * 1e-3 + 1e-9


def test_mocap_noise_has_the_stated_standard_deviations() -> None:
    cfg = PRESETS["mocap"]
    sensor = Sensor(replace_drop(cfg, 0.0), CARGO_UNITS, seed=7)
    zero = np.zeros(10)
    errors = []
    for k in range(20000):
        sensor.sample(k * 0.01, zero)
        errors.append(sensor.read(k * 0.01 + 0.005)[0])
    e = np.array(errors)
    stated = [cfg.pos.noise] * 3 + [cfg.vel.noise] * 3 + [cfg.ang.noise] * 2 + [cfg.rate.noise] * 2
    # 20000 samples: the sample std is within about 1 % (3 sigma); allow 4 %
    assert e.std(axis=0) == pytest.approx(stated, rel=0.04)
    assert np.all(np.abs(e.mean(axis=0)) < 0.03 * np.array(stated))
    # the stated derivations (docs/realism.md): 0.5 mm, 5.5 mm/s, 1.14 mrad, 12.6 mrad/s
    assert (cfg.pos.noise, cfg.vel.noise, cfg.ang.noise, cfg.rate.noise) == pytest.approx(
        (0.5e-3, 5.505e-3, 1.1405e-3, 12.556e-3), rel=1e-3)
    assert math.degrees(cfg.ang.noise) == pytest.approx(0.065, abs=0.001)


def replace_drop(cfg: SensorConfig, drop: float) -> SensorConfig:
    from dataclasses import replace

    return replace(cfg, drop=drop)


def test_bias_random_walk_grows_as_stated() -> None:
    walk = 0.01  # m/sqrt(s)
    cfg = SensorConfig(rate_hz=100.0, pos=ChannelNoise(walk=walk))
    sensor = Sensor(cfg, ("m",), seed=3)
    errs = []
    for k in range(20000):
        sensor.sample(k * 0.01, [0.0])
        errs.append(sensor.read(k * 0.01)[0][0])
    steps = np.diff(errs)
    assert steps.std() == pytest.approx(walk * math.sqrt(0.01), rel=0.04)
    assert steps.mean() == pytest.approx(0.0, abs=0.03 * walk * math.sqrt(0.01))


def test_constant_bias_is_drawn_once_per_reset() -> None:
    sensor = Sensor(SensorConfig(rate_hz=100.0, pos=ChannelNoise(bias=0.01)), ("m", "m/s"), seed=4)
    seen = set()
    for k in range(50):
        sensor.sample(k * 0.01, [1.0, 2.0])
        x, _ = sensor.read(k * 0.01)
        seen.add(x[0])
        assert x[1] == 2.0  # the velocity channel has no bias configured
    assert len(seen) == 1 and seen != {1.0}
    biases = []
    for seed in range(400):
        sensor.reset(seed)
        sensor.sample(0.0, [0.0, 0.0])
        biases.append(sensor.read(0.0)[0][0])
    assert np.std(biases) == pytest.approx(0.01, rel=0.15)


def test_encoder_quantisation_rounds_to_whole_counts() -> None:
    cfg = PRESETS["imu_encoder"]
    q = cfg.ang.quant
    assert q == pytest.approx(2 * math.pi / 4096)
    sensor = Sensor(cfg, QUADRUPED_UNITS, seed=5)
    rng = np.random.default_rng(1)
    for k in range(500):
        x = np.concatenate([rng.uniform(-0.7, 0.7, 4), [0.1 * k * 0.005, 0.0]])
        sensor.sample(k * 0.005, x)
        got, _ = sensor.read(k * 0.005 + 0.002)
        counts = got[:4] / q
        assert np.allclose(counts, np.round(counts), atol=1e-9)
        assert np.all(np.abs(got[:4] - x[:4]) <= q / 2 + 1e-12)


def test_odometry_drifts_and_encoders_do_not() -> None:
    from dataclasses import replace

    # the walk's spread after 10 s does not depend on the sample rate: sample at 10 Hz to keep this fast
    sensor = Sensor(replace(PRESETS["imu_encoder"], rate_hz=10.0), QUADRUPED_UNITS, seed=6)
    x = np.array([0.1, -0.2, 0.3, -0.4, 0.0, 0.0])
    finals = []
    for seed in range(200):
        sensor.reset(seed)
        for k in range(101):  # 10 s
            sensor.sample(k * 0.1, x)
        got, _ = sensor.read(10.0 + 0.002)
        finals.append(got)
    finals = np.array(finals)
    # position error after 10 s: walk·sqrt(10) = 3.2 cm random walk plus 2 mm white noise
    expected = math.hypot(0.010 * math.sqrt(10.0), 0.002)
    assert finals[:, 4:].std() == pytest.approx(expected, rel=0.12)  # 400 draws: 3 sigma is 11 %
    assert np.all(np.abs(finals[:, :4] - x[:4]) <= 2 * math.pi / 4096 / 2 + 1e-12)


def test_dropouts_at_the_stated_rate_and_the_previous_sample_is_held() -> None:
    cfg = SensorConfig(rate_hz=100.0, drop=0.05)
    sensor = Sensor(cfg, ("kg",), seed=8)
    delivered = []
    for k in range(20000):
        t = k * 0.01
        sensor.sample(t, [t])
        x, t_sample = sensor.read(t)
        assert x[0] == t_sample  # a held value keeps its own (older) stamp
        delivered.append(t_sample == pytest.approx(t, abs=1e-9))
    rate = 1 - np.mean(delivered)
    assert rate == pytest.approx(0.05, abs=0.006)  # 3 sigma is 0.0046
    assert sensor.stats()["dropped"] == round(rate * 20000)


def run_lengths(missing: np.ndarray) -> np.ndarray:
    edges = np.diff(np.concatenate([[0], missing.astype(int), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def test_burst_dropouts_keep_the_rate_and_have_the_stated_mean_length() -> None:
    cfg = SensorConfig(rate_hz=100.0, drop=0.05, burst=4.0)
    sensor = Sensor(cfg, ("kg",), seed=9)
    missing = []
    for k in range(40000):
        sensor.sample(k * 0.01, [0.0])
        missing.append(sensor.read(k * 0.01)[1] != pytest.approx(k * 0.01, abs=1e-9) if k else False)
    missing = np.array(missing)
    assert missing.mean() == pytest.approx(0.05, abs=0.012)
    assert run_lengths(missing).mean() == pytest.approx(4.0, rel=0.12)
    independent = Sensor(SensorConfig(rate_hz=100.0, drop=0.05), ("kg",), seed=9)
    miss2 = []
    for k in range(40000):
        independent.sample(k * 0.01, [0.0])
        miss2.append(independent.read(k * 0.01)[1] != pytest.approx(k * 0.01, abs=1e-9) if k else False)
    assert run_lengths(np.array(miss2)).mean() == pytest.approx(1 / 0.95, rel=0.05)


def trace(cfg: SensorConfig, seed: int, n: int = 500) -> bytes:
    sensor = Sensor(cfg, CARGO_UNITS, seed=seed)
    got = fly(sensor, n)
    return b"".join(x.tobytes() + np.float64(t).tobytes() for x, t in filter(None, got))


def test_same_seed_same_bits_and_another_seed_differs() -> None:
    cfg = replace_drop(PRESETS["mocap"], 0.05)
    assert trace(cfg, 11) == trace(cfg, 11)
    assert trace(cfg, 11) != trace(cfg, 12)
    sensor = Sensor(cfg, CARGO_UNITS, seed=11)
    fly(sensor, 300)
    sensor.reset()  # restarts the same streams
    again = fly(sensor, 500)
    assert b"".join(x.tobytes() + np.float64(t).tobytes() for x, t in filter(None, again)) == trace(cfg, 11)


def test_a_noise_level_does_not_move_the_dropouts() -> None:
    def stamps(noise: float) -> list:
        cfg = SensorConfig(rate_hz=100.0, drop=0.1, pos=ChannelNoise(noise=noise))
        sensor = Sensor(cfg, ("m",), seed=13)
        return [r[1] if r else None for r in fly(sensor, 2000, x_of_t=lambda t: [t])]

    assert stamps(0.001) == stamps(0.01)


def test_channels_take_their_noise_by_unit_and_other_units_pass_through() -> None:
    cfg = SensorConfig(pos=ChannelNoise(noise=1.0))
    sensor = Sensor(cfg, ("m", "kg", "m/s"), seed=0)
    sensor.sample(0.0, [0.0, 5.0, 6.0])
    x, _ = sensor.read(0.0)
    assert x[0] != 0.0 and x[1] == 5.0 and x[2] == 6.0


def test_sample_refuses_a_state_of_the_wrong_length() -> None:
    with pytest.raises(ValueError, match=r"x_true has shape \(3,\): expected \(10,\)"):
        Sensor(PRESETS["mocap"], CARGO_UNITS).sample(0.0, [1.0, 2.0, 3.0])


# -- specs ---------------------------------------------------------------------------


def test_spec_starts_from_the_preset_and_overrides_keys() -> None:
    cfg = SensorConfig.from_spec("preset=mocap,latency=10ms,noise_pos=1mm,walk_ang=0.1deg/sqrt(s),drop=1%,seed=3")
    mocap = PRESETS["mocap"]
    assert cfg.rate_hz == 100.0 and cfg.latency_s == pytest.approx(0.010)
    assert cfg.pos.noise == pytest.approx(1e-3) and cfg.vel == mocap.vel
    assert cfg.ang.noise == mocap.ang.noise and cfg.ang.walk == pytest.approx(math.radians(0.1))
    assert cfg.drop == pytest.approx(0.01) and cfg.seed == 3
    assert SensorConfig.from_spec(cfg.to_spec()) == cfg
    assert SensorConfig.from_spec("preset=mocap") == mocap and mocap.to_spec() == "preset=mocap"
    assert SensorConfig.from_spec("") == PRESETS["ideal"] == SensorConfig.from_spec("none")
    assert SensorConfig.from_spec("preset=imu_encoder", seed=5).seed == 5


@pytest.mark.parametrize("spec, message", [
    ("preset=vicon", r"preset='vicon': expected one of ideal, mocap, imu_encoder"),
    ("latency=5", r"latency='5': give a unit"),
    ("latency=5m", r"latency='5m': unknown unit 'm': expected one of s, ms"),
    ("noise_pos=0.5deg", r"noise_pos='0.5deg': unknown unit 'deg': expected one of m, cm, mm"),
    ("rate=-5Hz", r"rate_hz=-5.0: expected a number in \[0, 1e\+06\]"),
    ("drop=2", r"drop=2.0: expected a number in \[0, 1\]"),
    ("drop=0.9,burst=2", r"drop=0.9 with burst=2.0: expected drop <= burst / \(burst \+ 1\)"),
    ("burst=0.5", r"burst=0.5: expected a number in \[1, 1e\+06\]"),
    ("seed=-1", r"seed='-1': expected an integer >= 0"),
    ("noise=1mm", r"unknown key 'noise'"),
    ("rate=100Hz,rate=200Hz", r"key 'rate' given twice"),
    ("latency", r"'latency' in 'latency': expected key=value"),
])
def test_spec_errors_name_the_key_the_value_and_what_was_expected(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SensorConfig.from_spec(spec)


finite = st.floats(0.0, 1e3, allow_nan=False, allow_subnormal=False)


@settings(max_examples=60, deadline=None)
@given(preset=st.sampled_from(sorted(PRESETS)), rate=finite, latency=st.floats(0.0, 60.0, allow_subnormal=False),
       noise=finite, walk=finite, quant=finite, drop=st.floats(0.0, 0.5, allow_subnormal=False),
       burst=st.floats(1.0, 100.0), seed=st.integers(0, 2**32))
def test_spec_round_trips_exactly(preset, rate, latency, noise, walk, quant, drop, burst, seed) -> None:
    from dataclasses import replace

    base = PRESETS[preset]
    cfg = replace(base, rate_hz=rate, latency_s=latency, vel=ChannelNoise(noise=noise, walk=walk),
                  rate=ChannelNoise(quant=quant, bias=noise), drop=drop, burst=burst, seed=seed)
    assert SensorConfig.from_spec(cfg.to_spec()) == cfg
