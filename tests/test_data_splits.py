"""Scenario-level splits: no leakage, fractions by duration, stratification, determinism."""

import json

import numpy as np
import pytest

from uahl.data.recording import Recording, Scenario
from uahl.data.splits import (
    SplitManifest,
    read_split,
    split_fusion,
    split_scenarios,
    write_split,
)
from uahl.data.synthetic import synthetic_recording
from uahl.data.windows import Normalizer, WindowDataset
from uahl.errors import ConfigError, DataError

MANEUVERS = ("slalom", "step_steer", "constant_radius", "double_lane", "sine_dwell")


@pytest.fixture(scope="module")
def recordings():
    """6 recordings, 120 scenarios of varying length (10-40 s) over 5 maneuvers."""
    rng = np.random.default_rng(0)
    recs = []
    for r in range(6):
        lengths = rng.integers(500, 2000, size=20)
        rec = synthetic_recording(int(lengths.sum()), name=f"rec{r}", seed=r)
        bounds = np.concatenate(([0], np.cumsum(lengths)))
        scenarios = tuple(
            Scenario(f"rec{r}/{k}", int(a), int(b), maneuver=MANEUVERS[(r + k) % 5])
            for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True))
        )
        recs.append(Recording(rec.name, rec.time, rec.inputs, rec.target, scenarios=scenarios))
    return recs


def test_disjoint_complete_and_fractions_by_duration(recordings):
    split = split_scenarios(recordings, seed=0)
    all_ids = {s.scenario_id for r in recordings for s in r.scenarios}
    train, val, test = set(split.train), set(split.validation), set(split.test)
    assert not (train & val) and not (train & test) and not (val & test)
    assert train | val | test == all_ids
    total = sum(split.durations.values())
    longest = max(split.durations.values())
    for name, target in zip(("train", "validation", "test"), (0.7, 0.1, 0.2), strict=True):
        assert split.duration(name) / total == pytest.approx(target, abs=longest / total + 1e-9)
        assert abs(split.duration(name) / total - target) < 0.02
    # Durations are the scenarios' lengths at 50 Hz.
    first = recordings[0].scenarios[0]
    assert split.durations[first.scenario_id] == pytest.approx(first.n_samples / 50.0, rel=1e-4)


def test_stratified_by_maneuver(recordings):
    split = split_scenarios(recordings, seed=3)
    for maneuver in MANEUVERS:
        ids = [s for s, m in split.maneuvers.items() if m == maneuver]
        total = sum(split.durations[s] for s in ids)
        longest = max(split.durations[s] for s in ids)
        for name, target in zip(("train", "validation", "test"), (0.7, 0.1, 0.2), strict=True):
            got = sum(split.durations[s] for s in getattr(split, name) if s in ids)
            # Each maneuver within about one scenario (plus carried rounding) of the target.
            assert abs(got / total - target) <= 2 * longest / total


def test_deterministic_and_seeded(recordings):
    a, b = split_scenarios(recordings, seed=11), split_scenarios(recordings, seed=11)
    assert a.to_dict() == b.to_dict()
    c = split_scenarios(recordings, seed=12)
    assert set(c.test) != set(a.test)


def test_fusion_split_of_validation(recordings):
    split = split_scenarios(recordings, seed=1)
    assert split.fusion_fit and split.fusion_check
    assert set(split.fusion_fit) | set(split.fusion_check) == set(split.validation)
    assert not set(split.fusion_fit) & set(split.fusion_check)
    fit, check = split_fusion(recordings, split.validation, seed=1)
    assert (fit, check) == (split.fusion_fit, split.fusion_check)
    one_fit, one_check = split_fusion(recordings, split.validation[:1])
    assert one_fit == split.validation[:1] and one_check == []


def test_manifest_json_round_trip_and_validation(tmp_path, recordings):
    split = split_scenarios(recordings, seed=5)
    path = write_split(tmp_path / "split.json", split)
    back = read_split(path)
    assert back.to_dict() == split.to_dict()
    assert back.split_of(split.test[0]) == "test"
    data = json.loads(path.read_text())
    data["validation"].append(data["train"][0])
    path.write_text(json.dumps(data))
    with pytest.raises(DataError, match="leakage") as info:
        read_split(path)
    assert info.value.file == str(path)
    path.write_text('{"format": "other"}')
    with pytest.raises(DataError, match="not a split manifest"):
        read_split(path)
    with pytest.raises(DataError, match="does not exist"):
        read_split(tmp_path / "missing.json")


def test_small_dataset_fills_every_split():
    rec = synthetic_recording(3000, name="r", scenario_length=1000, maneuvers=("slalom",))
    split = split_scenarios([rec], seed=0)
    assert len(split.train) == len(split.validation) == len(split.test) == 1


def test_bad_arguments(recordings):
    with pytest.raises(ConfigError, match="fractions"):
        split_scenarios(recordings, fractions=(0.5, 0.1, 0.2))
    dup = Recording(
        "d", recordings[0].time[:600], recordings[0].inputs[:600], recordings[0].target[:600],
        scenarios=(Scenario("rec0/0", 0, 600),),
    )  # fmt: skip
    with pytest.raises(DataError, match="twice"):
        split_scenarios([recordings[0], dup])
    with pytest.raises(DataError, match="both"):
        SplitManifest(train=["a"], validation=["a"], test=[])


def test_windows_of_a_split_stay_in_their_scenarios(recordings):
    split = split_scenarios(recordings, seed=2)
    norm = Normalizer.fit(recordings, split.train)
    train = WindowDataset(recordings, scenario_ids=split.train, normalizer=norm, stride=7)
    test = WindowDataset(recordings, scenario_ids=split.test, normalizer=norm, stride=7)
    assert set(train.scenario_ids) == set(split.train)
    assert {train.scenario_ids[i] for i in np.unique(train.scenario_index)} <= set(split.train)

    # Rows touched by train windows and by test windows never coincide.
    def rows(ds):
        out = set()
        L, F = ds.encoder_length, ds.forecast_length
        for i in range(len(ds)):
            rec_i, _, row_t = ds.window_info(i)
            out.update((rec_i, r) for r in (row_t - L + 1, row_t + F))
        return out

    assert not rows(train) & rows(test)
    # Normaliser saw train rows only.
    n_train = sum(
        s.n_samples for r in recordings for s in r.scenarios if s.scenario_id in split.train
    )
    assert norm.n_samples == n_train


def test_scenarios_of_gives_each_scenario_as_its_own_recording_in_the_order_asked():
    from uahl.data.splits import scenarios_of

    rec = synthetic_recording(900, name="r", seed=3, scenario_length=300)
    ids = [sc.scenario_id for sc in rec.scenarios]
    got = scenarios_of([rec], [ids[2], ids[0]])
    assert [r.name for r in got] == [ids[2], ids[0]]
    np.testing.assert_array_equal(got[0].inputs, rec.inputs[600:900])
    assert got[0].scenarios[0].start == 0 and len(got[0]) == 300
    with pytest.raises(DataError, match="not in the data"):
        scenarios_of([rec], [ids[0], "nope"])


def _rare_maneuver_recording():
    """60 long cruise scenarios and four rare maneuvers of 3-5 short scenarios each: the
    global running deficits leave some rare maneuver out of the 10 % validation share."""
    spec = [("cruise", 60, 1500)] + [(f"rare{k}", n, 400) for k, n in enumerate((3, 4, 5, 3))]
    scenarios, start = [], 0
    for maneuver, count, length in spec:
        for j in range(count):
            scenarios.append(Scenario(f"{maneuver}/{j}", start, start + length + 7 * j,
                                      maneuver=maneuver))  # fmt: skip
            start += length + 7 * j
    rec = synthetic_recording(start, name="rare", seed=3)
    return [Recording(rec.name, rec.time, rec.inputs, rec.target, scenarios=tuple(scenarios))]


def test_every_maneuver_puts_each_maneuver_in_every_split_and_both_fusion_halves():
    recs = _rare_maneuver_recording()
    plain = split_scenarios(recs, seed=0)
    covered = split_scenarios(recs, seed=0, every_maneuver=True)

    def maneuvers_in(split, part):
        return {split.maneuvers[s] for s in getattr(split, part)}

    everything = set(plain.maneuvers.values())
    assert maneuvers_in(plain, "validation") != everything  # the gap the option closes
    for part in ("train", "validation", "test"):
        assert maneuvers_in(covered, part) == everything, part
    # Both fusion halves hold every maneuver with two or more validation scenarios.
    counts = {m: sum(covered.maneuvers[s] == m for s in covered.validation) for m in everything}
    for half in ("fusion_fit", "fusion_check"):
        assert {m for m, n in counts.items() if n >= 2} <= maneuvers_in(covered, half)
    # Only rare scenarios moved; the shares stay within the moved durations.
    moved = {s for part in ("train", "validation", "test")
             for s in set(getattr(covered, part)) - set(getattr(plain, part))}  # fmt: skip
    assert moved and all(not s.startswith("cruise") for s in moved)
    total = sum(covered.durations.values())
    slack = sum(covered.durations[s] for s in moved) / total
    for part, share in zip(("train", "validation", "test"), (0.7, 0.1, 0.2), strict=True):
        assert abs(covered.duration(part) / total - share) <= 0.02 + slack
    assert covered.every_maneuver and not plain.every_maneuver
    assert SplitManifest.from_dict(covered.to_dict()).every_maneuver


def test_every_maneuver_leaves_a_split_that_already_covers_every_maneuver_unchanged(
        recordings):
    plain = split_scenarios(recordings, seed=0)
    assert all({plain.maneuvers[s] for s in getattr(plain, part)} == set(MANEUVERS)
               for part in ("train", "validation", "test"))  # fmt: skip
    covered = split_scenarios(recordings, seed=0, every_maneuver=True)
    for part in ("train", "validation", "test", "fusion_fit", "fusion_check"):
        assert getattr(covered, part) == getattr(plain, part), part


def test_the_fit_config_asks_for_the_split_with_every_maneuver():
    from uahl.sensor.fit import FitConfig, _checked_split

    recs = _rare_maneuver_recording()
    split = _checked_split(recs, None, FitConfig(split_every_maneuver=True), lambda _m: None)
    assert split.every_maneuver
    assert split.train == split_scenarios(recs, seed=0, every_maneuver=True).train
    assert not _checked_split(recs, None, FitConfig(), lambda _m: None).every_maneuver
