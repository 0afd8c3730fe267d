"""Window dataset and normaliser: convention, boundaries, no β in the inputs, train-only stats."""

import numpy as np
import pytest
import torch

from uahl import signals
from uahl.data.recording import Recording, Scenario
from uahl.data.synthetic import synthetic_recording
from uahl.data.windows import Normalizer, WindowDataset
from uahl.errors import ConfigError, DataError

L, B, F = 100, 25, 5


@pytest.fixture(scope="module")
def recordings():
    # Scenario lengths 500 / 300 / 104 (too short for a window) / 105 (exactly one window).
    a = synthetic_recording(1200, name="a", seed=1, noise=0.01)
    a = Recording(
        name="a",
        time=a.time,
        inputs=a.inputs,
        target=a.target,
        scenarios=(
            Scenario("a/0", 0, 500, maneuver="slalom"),
            Scenario("a/1", 500, 800, maneuver="step_steer"),
            Scenario("a/2", 800, 904, maneuver="slalom"),
            Scenario("a/3", 904, 1009, maneuver="step_steer"),
        ),
    )
    b = synthetic_recording(900, name="b", seed=2, scenario_length=300, noise=0.01)
    return [a, b]


@pytest.fixture(scope="module")
def normalizer(recordings):
    return Normalizer.fit(recordings, ["a/0", "b/s0000"])


def _reference_window(rec: Recording, row_t: int, norm: Normalizer):
    """Independent implementation of docs/conventions.md's windows with plain slicing."""
    enc = norm.transform_inputs(rec.inputs[row_t - L + 1 : row_t + 1])
    dec = norm.transform_inputs(rec.inputs[row_t - B : row_t + F + 1]).copy()
    dec[B + 1 :] = 0.0
    y = rec.target[row_t : row_t + F + 1]
    return enc, dec, y


def test_shapes_and_counts(recordings, normalizer):
    ds = WindowDataset(recordings, normalizer=normalizer)
    item = ds[0]
    assert item["x_enc"].shape == (L, 9) and item["x_enc"].dtype == torch.float32
    assert item["x_dec"].shape == (B + F + 1, 9) == (31, 9)
    assert item["y"].shape == (F + 1,) == (6,)
    assert ds.decoder_length == 31
    # n - (L + F) + 1 windows per scenario; 0 for the 104-row one, 1 for the 105-row one.
    expected = {"a/0": 396, "a/1": 196, "a/2": 0, "a/3": 1, "b/s0000": 196}
    counts = np.bincount(ds.scenario_index, minlength=len(ds.scenario_ids))
    got = dict(zip(ds.scenario_ids, counts.tolist(), strict=True))
    for sid, n in expected.items():
        assert got[sid] == n
    assert len(ds) == 396 + 196 + 0 + 1 + 3 * 196


def test_windows_match_independent_slicing(recordings, normalizer):
    ds = WindowDataset(recordings, normalizer=normalizer)
    rng = np.random.default_rng(0)
    for i in rng.choice(len(ds), size=40, replace=False).tolist() + [0, len(ds) - 1]:
        rec_i, sid, row_t = ds.window_info(i)
        enc, dec, y = _reference_window(recordings[rec_i], row_t, normalizer)
        item = ds[i]
        np.testing.assert_allclose(item["x_enc"].numpy(), enc, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(item["x_dec"].numpy(), dec, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(item["y"].numpy(), y, rtol=1e-6, atol=1e-9)
        # Decoder's known part is the encoder's last B+1 rows (x_{L-B} ... x_L).
        torch.testing.assert_close(item["x_dec"][: B + 1], item["x_enc"][L - 1 - B :])


def test_decoder_future_is_exactly_zero(recordings, normalizer):
    ds = WindowDataset(recordings, normalizer=normalizer)
    batch = ds.get_batch(np.arange(len(ds)))
    assert torch.count_nonzero(batch["x_dec"][:, B + 1 :, :]) == 0
    # ...while the known part is not (normalised data is rarely exactly 0).
    assert torch.count_nonzero(batch["x_dec"][:, : B + 1, :]) > 0.99 * len(ds) * (B + 1) * 9
    # Zeroing the batch never touched the stored inputs.
    assert np.count_nonzero(ds.inputs == 0) == 0


def test_no_window_crosses_a_scenario_boundary(recordings, normalizer):
    ds = WindowDataset(recordings, normalizer=normalizer)
    for i in range(len(ds)):
        rec_i, sid, row_t = ds.window_info(i)
        sc = next(s for s in recordings[rec_i].scenarios if s.scenario_id == sid)
        assert sc.start <= row_t - (L - 1)  # first encoder row
        assert row_t + F < sc.stop  # last target / decoder row
    # Global view: all rows a window touches lie in one scenario segment of the array.
    seg_id = np.repeat(
        np.arange(len(ds.scenario_ids)),
        [s.n_samples for r in recordings for s in r.scenarios],
    )
    first, last = ds.starts, ds.starts + L + F - 1
    np.testing.assert_array_equal(seg_id[first], seg_id[last])


def test_target_is_never_an_input(recordings, normalizer):
    ds = WindowDataset(recordings, normalizer=normalizer)
    assert ds.inputs.shape[1] == signals.N_INPUTS == 9
    # Replace β by wild values: every input tensor stays identical, only y changes.
    changed = [
        Recording(
            name=r.name,
            time=r.time,
            inputs=r.inputs,
            target=r.target * 0 + 1234.5,
            scenarios=r.scenarios,
        )
        for r in recordings
    ]
    ds2 = WindowDataset(changed, normalizer=normalizer)
    idx = np.arange(len(ds))
    b1, b2 = ds.get_batch(idx), ds2.get_batch(idx)
    torch.testing.assert_close(b1["x_enc"], b2["x_enc"])
    torch.testing.assert_close(b1["x_dec"], b2["x_dec"])
    assert torch.all(b2["y"] == 1234.5)
    assert not torch.any(b2["x_enc"] == 1234.5)


def test_get_batch_equals_getitem_and_negative_index(recordings, normalizer):
    ds = WindowDataset(recordings, normalizer=normalizer)
    idx = np.array([5, 0, 77, len(ds) - 1, 5])
    batch = ds.get_batch(idx)
    for j, i in enumerate(idx):
        for key in ("x_enc", "x_dec", "y"):
            torch.testing.assert_close(batch[key][j], ds[int(i)][key])
    torch.testing.assert_close(ds[-1]["y"], ds[len(ds) - 1]["y"])
    with pytest.raises(IndexError):
        ds[len(ds)]
    with pytest.raises(IndexError):
        ds.get_batch(np.array([0, len(ds)]))
    batches = list(ds.iter_batches(64, shuffle=True, seed=1))
    assert sum(b["y"].shape[0] for b in batches) == len(ds)


def test_scenario_selection_and_stride(recordings, normalizer):
    ds = WindowDataset(recordings, scenario_ids={"a/1", "b/s0002"}, normalizer=normalizer)
    assert ds.scenario_ids == ["a/1", "b/s0002"]
    assert ds.inputs.shape == (300 + 300, 9)  # only the chosen scenarios are stored
    assert len(ds) == 2 * 196
    strided = WindowDataset(recordings, scenario_ids={"a/1"}, normalizer=normalizer, stride=10)
    assert len(strided) == 20  # 0, 10, ..., 190 of 196 starts
    np.testing.assert_array_equal(np.diff(strided.row_t), 10)
    table = strided.window_table()
    assert list(table.columns) == ["recording_index", "recording", "scenario_id", "row_t", "time_t"]
    assert table["row_t"].iloc[0] == 500 + L - 1
    assert table["time_t"].iloc[0] == recordings[0].time[500 + L - 1]
    with pytest.raises(DataError, match="unknown scenario"):
        WindowDataset(recordings, scenario_ids={"nope"}, normalizer=normalizer)


def test_bad_configuration_rejected(recordings, normalizer):
    with pytest.raises(ConfigError, match="shorter than the encoder"):
        WindowDataset(recordings, normalizer=normalizer, encoder_length=20, context_length=20)
    with pytest.raises(ConfigError, match="stride"):
        WindowDataset(recordings, normalizer=normalizer, stride=0)
    dup = Recording(
        name="c",
        time=recordings[0].time[:200],
        inputs=recordings[0].inputs[:200],
        target=recordings[0].target[:200],
        scenarios=(Scenario("a/0", 0, 200),),
    )
    with pytest.raises(DataError, match="twice"):
        WindowDataset([recordings[0], dup], normalizer=normalizer)


def test_normalizer_uses_train_rows_only(recordings):
    train = ["a/0", "b/s0001"]
    norm = Normalizer.fit(recordings, train)
    rows = np.concatenate([recordings[0].inputs[0:500], recordings[1].inputs[300:600]])
    beta = np.concatenate([recordings[0].target[0:500], recordings[1].target[300:600]])
    np.testing.assert_allclose(norm.input_mean, rows.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(norm.input_std, rows.std(axis=0), rtol=1e-10)
    assert norm.target_mean == pytest.approx(beta.mean(), rel=1e-12)
    assert norm.target_std == pytest.approx(beta.std(), rel=1e-10)
    assert norm.n_samples == 800
    # Changing a non-train scenario's data does not change the statistics.
    other = recordings[1].inputs.copy()
    other[600:] *= 10
    changed = [
        recordings[0],
        Recording(
            name="b",
            time=recordings[1].time,
            inputs=other,
            target=recordings[1].target,
            scenarios=recordings[1].scenarios,
        ),
    ]
    again = Normalizer.fit(changed, train)
    np.testing.assert_array_equal(again.input_mean, norm.input_mean)
    # Normalised train inputs have zero mean and unit variance.
    z = norm.transform_inputs(rows)
    np.testing.assert_allclose(z.mean(axis=0), 0, atol=1e-10)
    np.testing.assert_allclose(z.std(axis=0), 1, atol=1e-10)
    np.testing.assert_allclose(norm.inverse_inputs(z), rows, atol=1e-10)
    np.testing.assert_allclose(norm.inverse_target(norm.transform_target(beta)), beta, atol=1e-15)


def test_normalizer_constant_channel_and_json(tmp_path, recordings):
    rec = recordings[1]
    inputs = rec.inputs.copy()
    inputs[:, signals.IDX["brake_pressure"]] = 0.0  # never braked
    flat = Recording(name="f", time=rec.time, inputs=inputs, target=rec.target)
    norm = Normalizer.fit([flat])
    assert norm.input_std[signals.IDX["brake_pressure"]] == 1.0
    path = tmp_path / "norm.json"
    norm.save(path)
    back = Normalizer.load(path)
    np.testing.assert_array_equal(back.input_mean, norm.input_mean)
    np.testing.assert_array_equal(back.input_std, norm.input_std)
    assert (back.target_mean, back.target_std) == (norm.target_mean, norm.target_std)
    data = norm.to_dict()
    data["channels"] = list(reversed(data["channels"]))
    with pytest.raises(DataError, match="differ"):
        Normalizer.from_dict(data)
    with pytest.raises(DataError, match="format"):
        Normalizer.from_dict({"format": "x"})
    no_target = Recording(name="n", time=rec.time, inputs=rec.inputs)
    with pytest.raises(DataError, match="no target"):
        Normalizer.fit([no_target])


def test_recording_without_target_gives_nan_y(recordings, normalizer):
    rec = recordings[1]
    bare = Recording(name="n", time=rec.time, inputs=rec.inputs)
    ds = WindowDataset([bare], normalizer=normalizer)
    assert torch.isnan(ds[0]["y"]).all()
    assert torch.isfinite(ds[0]["x_enc"]).all()


def test_windows_with_nan_targets_are_skipped(recordings, normalizer):
    rec = recordings[1]
    beta = rec.target.copy()
    beta[450] = np.nan  # a reference dropout inside scenario b/s0001 (rows 300-600)
    holed = Recording(name="b", time=rec.time, inputs=rec.inputs, target=beta,
                      scenarios=rec.scenarios)  # fmt: skip
    full = WindowDataset([rec], normalizer=normalizer)
    ds = WindowDataset([holed], normalizer=normalizer)
    # Windows with row_t in 450-F ... 450 contain the NaN among their F+1 targets.
    dropped = set(full.row_t.tolist()) - set(ds.row_t.tolist())
    assert dropped == set(range(450 - F, 451))
    assert not torch.isnan(ds.get_batch(np.arange(len(ds)))["y"]).any()
    kept = WindowDataset([holed], normalizer=normalizer, skip_nan_target=False)
    assert len(kept) == len(full)
    norm = Normalizer.fit([holed])
    assert np.isfinite(norm.target_mean) and np.isfinite(norm.target_std)


def test_recordings_of_different_rates_are_refused(recordings, normalizer):
    fast = synthetic_recording(600, name="fast", seed=3, rate_hz=100.0)
    with pytest.raises(DataError, match="sample rate 100 Hz differs from the 50 Hz") as info:
        WindowDataset([*recordings, fast], normalizer=normalizer)
    assert info.value.file == "fast" and info.value.column == "time"
    # Jitter (±20 % per step, the median is what counts) is one rate.
    rec = recordings[1]
    rng = np.random.default_rng(0)
    jittered = Recording(
        name="j",
        time=rec.time + rng.uniform(-0.004, 0.004, len(rec)),
        inputs=rec.inputs,
        target=rec.target,
    )
    assert len(WindowDataset([recordings[0], jittered], normalizer=normalizer)) > 0


def test_windows_refuse_a_rate_other_than_the_models():
    from uahl.data import resample

    rec = synthetic_recording(400, seed=1, rate_hz=100.0)
    norm = Normalizer.fit([rec])
    with pytest.raises(DataError, match="the model's 50 Hz"):
        WindowDataset([rec], normalizer=norm, expected_rate_hz=50.0)
    at_50, _ = resample(rec)
    same = WindowDataset([at_50], normalizer=norm, expected_rate_hz=50.0)
    free = WindowDataset([at_50], normalizer=norm)
    assert len(at_50) == 200 and len(same) == len(free) == 200 - 100 - 5 + 1


def _two_scenarios(nan_rows=()):
    """30 rows at 50 Hz: scenarios s0 = rows 0-17, s1 = rows 18-29; β NaN at ``nan_rows``."""
    target = np.zeros(30)
    target[list(nan_rows)] = np.nan
    return Recording(
        name="r",
        time=np.arange(30) / 50.0,
        inputs=np.zeros((30, signals.N_INPUTS)),
        target=target,
        scenarios=(Scenario("s0", 0, 18), Scenario("s1", 18, 30)),
    )


def test_window_rows_are_every_strideth_start_inside_a_scenario_without_nan_targets():
    from uahl.data.window_rows import scenario_segments, window_rows

    rec = _two_scenarios(nan_rows=(12,))
    segments = scenario_segments([rec])
    # L = 5, F = 2: s0 has 18 - 7 + 1 = 12 starts (t = L at rows 4 … 15), s1 has 6 (22 … 27).
    rows = window_rows([rec], segments, 5, 2, stride=2)
    # β NaN at row 12 removes the windows whose targets t … t+2 include it: t = 10, 12.
    assert rows.row.tolist() == [4, 6, 8, 14, 22, 24, 26]
    assert rows.segment.tolist() == [0, 0, 0, 0, 1, 1, 1]
    assert rows.recording.tolist() == [0] * 7
    kept = window_rows([rec], segments, 5, 2, stride=2, skip_nan_target=False)
    assert kept.row.tolist() == [4, 6, 8, 10, 12, 14, 22, 24, 26]
    ds = WindowDataset([rec], encoder_length=5, context_length=1, forecast_length=2,
                       normalizer=Normalizer.fit([rec]), stride=2)  # fmt: skip
    assert ds.row_t.tolist() == rows.row.tolist()
    # The start index into the concatenated rows: t = L - 1 rows after it.
    assert ds.starts.tolist() == [0, 2, 4, 10, 18, 20, 22]


def test_window_set_refuses_unknown_and_repeated_scenarios():
    from uahl.data.window_rows import window_set

    rec = _two_scenarios()
    assert window_set([rec], (5, 1, 2), scenario_ids=["s1"]).row.tolist() == list(range(22, 28))
    with pytest.raises(DataError, match="unknown scenario id"):
        window_set([rec], (5, 1, 2), scenario_ids=["s1", "s9"])
    with pytest.raises(DataError, match="occurs twice"):
        window_set([rec, rec], (5, 1, 2))
    with pytest.raises(DataError, match="ground-truth"):
        window_set([Recording("n", rec.time, rec.inputs)], (5, 1, 2))


def test_one_rate_tolerance_and_the_measured_periods():
    from uahl.data.recording import RATE_TOLERANCE, common_rate, same_rate

    assert RATE_TOLERANCE == 0.01
    assert same_rate(50.49, 50.0) and same_rate(49.51, 50.0)
    assert not same_rate(50.51, 50.0) and not same_rate(49.49, 50.0)
    # Time stamps written in float32 steps: the period to 1 ns is what a model stores.
    rec = Recording("f", np.arange(100) * 0.019999980926513672, np.zeros((100, 9)))
    assert rec.sample_period == 0.019999980926513672 and rec.stored_period == 0.019999981
    assert rec.measured_rate == 1.0 / 0.019999980926513672
    one = Recording("one", [0.0], np.zeros((1, 9)))
    assert one.measured_rate is None and one.stored_period is None
    with pytest.raises(DataError, match="time does not increase"):
        _ = Recording("flat", np.zeros(5), np.zeros((5, 9))).stored_period
    fast = Recording("fast", np.arange(10) / 100.0, np.zeros((10, 9)))
    assert common_rate([rec, fast, fast]) == pytest.approx(100.0)
    assert common_rate([one]) == signals.SAMPLE_RATE_HZ
