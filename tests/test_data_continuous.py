"""The time-continuous split: the real ReV-StED's pieces from its lengths alone, the split
manifest it becomes, and the data it is applied to."""

import numpy as np
import pytest

from uahl.data.continuous import (
    REVSTED_LENGTHS,
    Piece,
    apply_pieces,
    choose,
    cut_pieces,
    default_method,
    index_order,
    load_in_index_order,
    pieces_of,
    pieces_table,
    split_from_pieces,
    split_time_continuous,
)
from uahl.data.io import write_revsted
from uahl.data.recording import Recording
from uahl.data.splits import read_split, write_split
from uahl.data.synthetic import synthetic_recording
from uahl.errors import DataError


def test_the_real_recordings_give_the_published_pieces():
    pieces = cut_pieces(list(REVSTED_LENGTHS.items()))
    got = [(p.recording[len("ReVSTED_recording_"):], p.start, p.rows, p.part) for p in pieces]
    assert got == [
        ("1", 0, 48_381, "train"),
        ("2", 0, 87_475, "train"),
        ("3", 0, 112_164, "train"),
        ("4", 0, 270_377, "train"),
        ("5", 0, 138_429, "train"),
        ("5", 138_429, 46_438, "validation"),
        ("6", 0, 47_394, "validation"),
        ("6", 47_394, 146_405, "test"),
        ("7", 0, 41_261, "test"),
    ]
    totals = {part: sum(p.rows for p in pieces if p.part == part) for part in
              ("train", "validation", "test")}  # fmt: skip
    assert totals == {"train": 656_826, "validation": 93_832, "test": 187_666}


def test_the_cut_is_the_protocols_float_expression():
    # int(0.7 * 90) is 62 in floating point (0.7 * 90 = 62.999…), not ⌊7·90/10⌋ = 63.
    pieces = cut_pieces([("a", 40), ("b", 50)])
    assert [(p.recording, p.start, p.rows, p.part) for p in pieces] == [
        ("a", 0, 40, "train"), ("b", 0, 22, "train"), ("b", 22, 9, "validation"),
        ("b", 31, 19, "test")]  # fmt: skip


def test_index_order_compares_numbers_not_text():
    names = ["ReVSTED_recording_10", "ReVSTED_recording_2", "ReVSTED_recording_1"]
    assert index_order(names) == ["ReVSTED_recording_1", "ReVSTED_recording_2",
                                  "ReVSTED_recording_10"]  # fmt: skip


def test_validation_pieces_are_halved_in_time_for_the_fusion(tmp_path):
    split = split_from_pieces(cut_pieces(list(REVSTED_LENGTHS.items())))
    assert split.method == "time-continuous"
    assert split.train == [f"ReVSTED_recording_{i}/train" for i in range(1, 6)]
    assert split.test == ["ReVSTED_recording_6/test", "ReVSTED_recording_7/test"]
    assert split.fusion_fit == ["ReVSTED_recording_5/validation/fit",
                                "ReVSTED_recording_6/validation/fit"]  # fmt: skip
    assert sorted(split.validation) == sorted(split.fusion_fit + split.fusion_check)
    # 46 438 = 2 · 23 219 and 47 394 = 2 · 23 697 rows, at 50 Hz.
    assert split.durations["ReVSTED_recording_5/validation/fit"] == pytest.approx(23_219 / 50)
    assert split.durations["ReVSTED_recording_6/validation/check"] == pytest.approx(23_697 / 50)
    write_split(tmp_path / "split.json", split)
    back = read_split(tmp_path / "split.json")
    assert back.method == "time-continuous" and pieces_of(back) == pieces_of(split)
    text = pieces_table(back)
    assert "ReVSTED_recording_6      47394   146405  test" in text
    assert "train 656826, validation 93832, test 187666" in text


def test_a_one_row_validation_piece_is_fusion_fit_whole():
    split = split_from_pieces([Piece("a", 0, 7, "train"), Piece("a", 7, 1, "validation"),
                               Piece("a", 8, 2, "test")])  # fmt: skip
    assert split.fusion_fit == ["a/validation/fit"] and split.fusion_check == []


def _recordings(lengths):
    return [synthetic_recording(n, seed=i, name=name) for i, (name, n) in enumerate(lengths)]


def test_apply_pieces_makes_the_pieces_the_scenarios_and_refuses_other_rows():
    recs = _recordings([("rec_2", 300), ("rec_10", 200), ("rec_1", 500)])
    split = split_time_continuous(recs)  # index order: rec_1, rec_2, rec_10 (1000 rows)
    cut = apply_pieces(recs, split)
    assert [r.name for r in cut] == ["rec_1", "rec_2", "rec_10"]
    assert [(s.scenario_id, s.start, s.stop) for s in cut[1].scenarios] == [
        ("rec_2/train", 0, 200), ("rec_2/validation/fit", 200, 250),
        ("rec_2/validation/check", 250, 300)]  # fmt: skip
    assert [(s.scenario_id, s.start, s.stop) for s in cut[2].scenarios] == [
        ("rec_10/test", 0, 200)]  # fmt: skip
    shorter = [r if r.name != "rec_2" else r.slice(0, 299) for r in recs]
    with pytest.raises(DataError, match="has 299 rows, but the time-continuous split was cut"):
        apply_pieces(shorter, split)


def test_the_default_is_time_continuous_for_exactly_the_seven_files(tmp_path):
    for name in REVSTED_LENGTHS:
        (tmp_path / f"{name}.csv").write_text("x\n")
    assert default_method(tmp_path) == "time-continuous"
    assert choose(tmp_path, None).describe().startswith("split: time-continuous (the default")
    assert choose(tmp_path, "scenario").method == "scenario"
    (tmp_path / "ReVSTED_recording_8.csv").write_text("x\n")
    assert default_method(tmp_path) == "scenario"


def test_load_in_index_order_keeps_gaps_as_stored_rows(tmp_path):
    for name, n, cut in (("ReVSTED_recording_2", 400, (100, 107)), ("ReVSTED_recording_10",
                                                                     300, None)):  # fmt: skip
        rec = synthetic_recording(n, seed=n)
        if cut is not None:  # seven frames missing before stored row 100
            keep = np.ones(n, dtype=bool)
            keep[cut[0]:cut[1]] = False
            rec = Recording(name, rec.time[keep], rec.inputs[keep], rec.target[keep])
        write_revsted(rec, tmp_path / f"{name}.csv")
    recs = load_in_index_order(tmp_path)
    assert [(r.name, len(r)) for r in recs] == [("ReVSTED_recording_2", 393),
                                                ("ReVSTED_recording_10", 300)]  # fmt: skip
    assert recs[0].notes[-1] == "1 time gap(s), 7 frame(s) missing: kept as stored"
    assert recs[0].time[100] - recs[0].time[99] == pytest.approx(8 / 50)


def test_a_fitted_split_is_restored_on_its_data_and_other_data_stay_whole(tmp_path):
    from uahl.data.continuous import load_for_split

    for name, n in (("ReVSTED_recording_1", 600), ("ReVSTED_recording_2", 400)):
        write_revsted(synthetic_recording(n, seed=n, name=name), tmp_path / f"{name}.csv")
    split = split_time_continuous(load_in_index_order(tmp_path))

    def refuse(path):
        raise AssertionError("time-continuous data are read in index order")

    recs = load_for_split(tmp_path, split, load_scenario_data=refuse)
    assert [s.scenario_id for s in recs[1].scenarios] == [
        "ReVSTED_recording_2/train", "ReVSTED_recording_2/validation/fit",
        "ReVSTED_recording_2/validation/check", "ReVSTED_recording_2/test"]  # fmt: skip
    other = split_time_continuous([synthetic_recording(500, name="ReVSTED_recording_1")])
    recs = load_for_split(tmp_path, other, load_scenario_data=refuse)
    assert [[s.scenario_id for s in r.scenarios] for r in recs] == [
        ["ReVSTED_recording_1"], ["ReVSTED_recording_2"]]  # fmt: skip
