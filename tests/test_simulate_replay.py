"""Replay of the real ReV-StED sample through the simulator (evidence of resemblance)."""

from pathlib import Path

import numpy as np
import pytest

SAMPLE = Path(__file__).parents[2] / "shared" / "data" / "revsted-sample" / "OBD_Sample.csv"


@pytest.fixture(scope="module")
def result():
    if not SAMPLE.is_file():
        pytest.skip(f"real ReV-StED sample not found at {SAMPLE}")
    from uahl.data.io import read_recording
    from uahl.simulate.replay import replay

    return replay(read_recording(SAMPLE))


def test_replay_follows_measured_yaw_rate_and_sideslip(result):
    m = result.metrics()
    # The real yaw rate is quantised to 1.28 °/s (RMS quantisation error 0.37 °/s) and
    # the sample spans −36 … +6 °/s; β spans 10.6°.
    assert m["yaw_rate_rmse_deg_s"] < 1.6
    assert m["beta_rmse_deg"] < 0.3
    assert m["beta_mae_deg"] < 0.2
    # Correlation over the tight turn and the straight.
    assert np.corrcoef(result.beta_sim, result.beta_real)[0, 1] > 0.99
    assert np.corrcoef(result.yaw_rate_sim, result.yaw_rate_real)[0, 1] > 0.99


def test_replay_captures_the_dynamics_beyond_kinematics(result):
    """In the tight turn (a_y ≈ 2 m/s²) the tyres' slip makes β smaller than kinematic;
    the simulator reproduces that, so it is closer to the Correvit there than VMM-1."""
    turn = np.abs(np.rad2deg(result.beta_real)) > 5.0
    assert turn.sum() > 100
    sim_err = np.abs(result.beta_sim - result.beta_real)[turn].mean()
    kin_err = np.abs(result.beta_kinematic - result.beta_real)[turn].mean()
    assert sim_err < kin_err


def test_replay_with_the_estimated_steering_offset():
    """The real sample holds ≈ +6° of steering on the straight at zero yaw rate (sensor
    zero offset or camber); removing it leaves mostly the 1.28 °/s quantisation."""
    if not SAMPLE.is_file():
        pytest.skip(f"real ReV-StED sample not found at {SAMPLE}")
    from uahl.data.io import read_recording
    from uahl.simulate.replay import estimate_steering_offset, replay

    rec = read_recording(SAMPLE)
    offset = estimate_steering_offset(rec)
    assert 4.0 < np.rad2deg(offset) < 9.0
    m = replay(rec, steering_offset=offset).metrics()
    assert m["yaw_rate_rmse_deg_s"] < 0.8
    assert m["beta_rmse_deg"] < 0.3
