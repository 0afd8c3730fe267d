"""Synchronisation by the closest preceding sample, and the Eq.-16 lever arm."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uahl.data.sync import (
    PrecedingSampleSync,
    correvit_to_cog,
    lever_arm,
    preceding_indices,
    sideslip_from_velocity,
    sync_to_reference,
)
from uahl.errors import DataError


@pytest.fixture(scope="module")
def streams():
    rng = np.random.default_rng(7)
    duration = 20.0
    # CAN 50 Hz with +-4 ms jitter, starting late enough that every stream has a sample.
    can = np.arange(0.05, duration, 0.02)
    can = can + rng.uniform(-0.004, 0.004, can.size)
    adma = np.arange(0.0, duration + 0.01, 0.01) + 0.0013  # 100 Hz, offset
    correvit = np.arange(0.0, duration + 0.002, 0.002) + 0.0007  # 500 Hz
    return can, adma, correvit


def _brute_force(t_ref, t_stream, values):
    out = []
    for t in t_ref:
        past = np.flatnonzero(t_stream <= t)
        out.append(values[past[-1]])
    return np.array(out)


def test_no_look_ahead_with_a_ramp(streams):
    can, adma, correvit = streams
    # The value of a ramp is its own timestamp: any future sample would exceed t_ref.
    synced = sync_to_reference(
        can, {"adma": (adma, adma.copy()), "correvit": (correvit, correvit.copy())}
    )
    for name, t_stream, period in (("adma", adma, 0.01), ("correvit", correvit, 0.002)):
        got = synced[name]
        assert got.shape == can.shape
        assert np.all(got <= can)  # never a future sample
        assert np.all(can - got < period + 1e-12)  # and the closest of the past ones
        np.testing.assert_array_equal(got, _brute_force(can, t_stream, t_stream))


def test_multichannel_values_and_exact_timestamp_counts_as_past():
    t_stream = np.array([0.0, 1.0, 2.0, 3.0])
    values = np.array([[0, 10], [1, 11], [2, 12], [3, 13]])
    t_ref = np.array([0.0, 0.999, 1.0, 2.5, 7.0])
    out = sync_to_reference(t_ref, {"s": (t_stream, values)})["s"]
    np.testing.assert_array_equal(out, [[0, 10], [0, 10], [1, 11], [2, 12], [3, 13]])
    np.testing.assert_array_equal(preceding_indices(t_ref, t_stream), [0, 0, 1, 2, 3])


def test_reference_before_first_sample():
    t_stream = np.array([1.0, 2.0, 3.0])
    t_ref = np.array([0.5, 0.9, 1.5, 2.5])
    with pytest.raises(DataError) as info:
        sync_to_reference(t_ref, {"adma": (t_stream, t_stream)})
    assert info.value.column == "adma" and info.value.row == 1
    assert "2 such reference row(s)" in str(info.value)
    out = sync_to_reference(t_ref, {"adma": (t_stream, t_stream)}, before_first="nan")["adma"]
    np.testing.assert_array_equal(np.isnan(out), [True, True, False, False])
    np.testing.assert_array_equal(out[2:], [1.0, 2.0])


def test_stalled_stream_max_age():
    t_stream = np.array([0.0, 0.01, 0.02])
    t_ref = np.array([0.015, 0.025, 0.5])
    with pytest.raises(DataError, match="max_age") as info:
        sync_to_reference(t_ref, {"c": (t_stream, t_stream)}, max_age=0.05)
    assert info.value.row == 3
    out = sync_to_reference(t_ref, {"c": (t_stream, t_stream)}, max_age=0.05, before_first="nan")
    assert np.isnan(out["c"][2]) and out["c"][1] == 0.02


def test_bad_stream_time():
    with pytest.raises(DataError, match="strictly increasing"):
        sync_to_reference(np.array([1.0]), {"s": (np.array([0.0, 0.5, 0.5]), np.zeros(3))})
    with pytest.raises(DataError, match="timestamps but"):
        sync_to_reference(np.array([1.0]), {"s": (np.array([0.0, 0.5]), np.zeros(3))})


def test_streaming_sync_equals_batch(streams):
    can, adma, correvit = streams
    sync = PrecedingSampleSync()
    batch = sync_to_reference(can, {"adma": (adma, adma), "correvit": (correvit, correvit)})
    # Messages arrive interleaved and up to 30 ms ahead of the reference.
    events = sorted(
        [(t, "adma") for t in adma] + [(t, "correvit") for t in correvit], key=lambda e: e[0]
    )
    k = 0
    for i, t_ref in enumerate(can):
        while k < len(events) and events[k][0] <= t_ref + 0.03:
            sync.push(events[k][1], events[k][0], events[k][0])
            k += 1
        now = sync.sample(t_ref)
        assert now["adma"] == batch["adma"][i]
        assert now["correvit"] == batch["correvit"][i]
    with pytest.raises(DataError, match="not after"):
        sync.push("adma", 0.0, 0.0)


# ------------------------------------------------------------------ lever arm


def test_lever_arm_matches_finite_difference_rigid_body():
    """Independent: positions of two body points under a known 3-D rotation, differentiated."""
    rng = np.random.default_rng(3)
    p_cog = np.array([0.0, 0.0, 0.5])  # body frame
    p_poi = np.array([1.62, -0.41, 0.35])  # Correvit ahead, right, lower
    for _ in range(20):
        omega = rng.normal(0, 0.6, 3)  # rad/s, body frame
        v_origin = rng.normal(0, 8, 3)
        h = 1e-6

        def world(p, t, omega=omega, v_origin=v_origin):
            # Body frame coincides with the world frame at t = 0.
            return v_origin * t + Rotation.from_rotvec(omega * t).apply(p)

        v_poi = (world(p_poi, h) - world(p_poi, -h)) / (2 * h)
        v_cog_true = (world(p_cog, h) - world(p_cog, -h)) / (2 * h)
        v_cog = correvit_to_cog(v_poi[None], omega[None], lever_arm(p_poi, p_cog))[0]
        np.testing.assert_allclose(v_cog, v_cog_true, atol=1e-6)
        # The wrong direction of r would be far off (guards the sign convention).
        wrong = correvit_to_cog(v_poi[None], omega[None], p_poi - p_cog)[0]
        assert np.linalg.norm(wrong - v_cog_true) > 1e-3


def test_planar_turn_sideslip_at_cog_and_poi():
    """Vehicle on a circle of radius R about (0, R): β at the CoG is 0 by construction."""
    R, yaw_rate = 25.0, 0.4
    v_cog = np.array([yaw_rate * R, 0.0])
    p_poi = np.array([1.5, 0.0])  # Correvit 1.5 m ahead of the CoG
    # Velocity of the PoI about the instantaneous centre: ω × (p - c).
    v_poi = yaw_rate * np.array([-(p_poi[1] - R), p_poi[0]])
    beta_poi = sideslip_from_velocity(v_poi)
    assert beta_poi == pytest.approx(np.arctan(1.5 / R))
    back = correvit_to_cog(v_poi[None], np.array([yaw_rate]), np.array([-1.5, 0.0]))
    np.testing.assert_allclose(back[0, :2], v_cog, atol=1e-12)
    assert sideslip_from_velocity(back)[0] == pytest.approx(0.0, abs=1e-12)


def test_sideslip_from_velocity_conventions():
    v = np.array([[10.0, 1.0], [10.0, -1.0], [0.0, 0.0], [-5.0, 0.0]])
    beta = sideslip_from_velocity(v)
    np.testing.assert_allclose(beta[:2], [np.arctan(0.1), -np.arctan(0.1)])  # positive left
    beta = sideslip_from_velocity(v, min_speed=0.5)
    assert np.isnan(beta[2]) and not np.isnan(beta[3])
