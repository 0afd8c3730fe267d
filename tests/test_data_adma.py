"""ADMA ROS-export parser: hand-named nested columns, on a toy file and on the real sample."""

import csv
from pathlib import Path

import numpy as np
import pytest

from uahl.data.adma import adma_signals, name_columns, read_adma
from uahl.errors import DataError

ADMA = Path(__file__).parents[2] / "shared" / "data" / "revsted-sample" / "ADMA_data_sample.csv"
needs_sample = pytest.mark.skipif(
    not ADMA.is_file(), reason=f"real ADMA sample not found at {ADMA} (../shared absent)"
)


def test_name_columns_nested_and_grouped():
    header = [
        "t",
        "header",
        "seq",
        "stamp",
        "secs",
        "nsecs",
        "frame_id",
        "acc",
        "x",
        "y",
        "z",
        "poi_1",
        "acc",
        "x",
        "y",
        "z",
        "r",
        "poi_2",
        "acc",
        "x",
        "y",
        "z",
        "r",
        "status",
    ]
    parents = {1, 3, 7, 11, 12, 17, 18}
    names = name_columns(header, parents)
    assert names == [
        "t", None, "header.seq", None, "header.stamp.secs", "header.stamp.nsecs",
        "header.frame_id", None, "acc.x", "acc.y", "acc.z",
        None, None, "poi_1.acc.x", "poi_1.acc.y", "poi_1.acc.z", "poi_1.r",
        None, None, "poi_2.acc.x", "poi_2.acc.y", "poi_2.acc.z", "poi_2.r", "status",
    ]  # fmt: skip


def test_name_columns_refuses_remaining_duplicates():
    with pytest.raises(DataError, match="ambiguous"):
        name_columns(["a", "b", "a"], set())


def _write(path: Path, header: list[str], rows: list[list[str]], *, wrapped: bool) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in rows:
            if wrapped:  # the sample's layout: each row is one quoted field
                inner = []
                csv.writer(_Sink(inner)).writerow(row)
                w.writerow([inner[0].rstrip("\r\n")])
            else:
                w.writerow(row)
    return path


class _Sink:
    def __init__(self, out):
        self.out = out

    def write(self, s):
        self.out.append(s)


@pytest.mark.parametrize("wrapped", [False, True])
def test_read_toy_export(tmp_path, wrapped):
    header = ["rosbagTimestamp", "acc_body_hr", "x", "y", "z", "frame_id"]
    rows = [["1716990952438573269", "", "0.5", "-0.25", "1.0", '"adma"'],
            ["1716990952448573269", "", "0.75", "-0.5", "1.01", '"adma"']]  # fmt: skip
    frame = read_adma(_write(tmp_path / "a.csv", header, rows, wrapped=wrapped))
    assert list(frame.columns) == [
        "rosbagTimestamp", "acc_body_hr.x", "acc_body_hr.y", "acc_body_hr.z", "frame_id"
    ]  # fmt: skip
    assert frame["rosbagTimestamp"].dtype == np.int64
    assert int(frame["rosbagTimestamp"].iloc[1]) == 1716990952448573269  # no float rounding
    np.testing.assert_array_equal(frame["acc_body_hr.y"], [-0.25, -0.5])
    assert list(frame["frame_id"]) == ["adma", "adma"]


def test_bad_exports(tmp_path):
    path = tmp_path / "e.csv"
    path.write_text("")
    with pytest.raises(DataError, match="empty"):
        read_adma(path)
    path.write_text("a,b,c\n")
    with pytest.raises(DataError, match="header only"):
        read_adma(path)
    with pytest.raises(DataError, match="does not exist"):
        read_adma(tmp_path / "none.csv")


@needs_sample
def test_real_adma_sample():
    frame = read_adma(ADMA)
    assert frame.shape == (999, 344 - 47)  # 47 parent columns carry no data
    assert frame.columns.is_unique
    expected = (
        "acc_body_hr.x", "acc_body_hr.z", "rate_body_hr.z", "ins_vel_hor.x",
        "poi_1.acc_body.x", "poi_8.ins_vel_hor.z", "poi_3.side_slip_angle",
        "header.stamp.secs", "ext_vel_an_x", "side_slip_angle", "status_robot",
    )  # fmt: skip
    for name in expected:
        assert name in frame.columns, name
    # First data row, read from the raw text independently of the parser.
    assert frame["acc_body_hr.x"].iloc[0] == pytest.approx(0.0128)
    assert frame["acc_body_hr.z"].iloc[0] == pytest.approx(1.0107)
    assert frame["rate_body_hr.x"].iloc[0] == pytest.approx(0.5726)
    assert frame["ext_vel_an_x"].iloc[0] == pytest.approx(12.77)
    assert frame["side_slip_angle"].iloc[0] == pytest.approx(-0.82)
    assert frame["header.frame_id"].iloc[0] == "adma"
    # The body acceleration's z is gravity (in g) throughout: the axes are the right ones.
    assert frame["acc_body_hr.z"].mean() == pytest.approx(1.0, abs=0.05)

    sig = adma_signals(frame)
    np.testing.assert_allclose(np.diff(sig["time"]), 0.01, atol=1e-6)  # the 100 Hz grid
    assert abs(sig["time"][0] - sig["time_rosbag"][0]) < 0.1
    np.testing.assert_allclose(sig["time"] - sig["time_utc"], 18.0)
    assert sig["omega_body"].shape == (999, 3)
    np.testing.assert_allclose(sig["omega_body"][0, 0], np.deg2rad(0.5726))
    np.testing.assert_allclose(sig["acc_body"][:, 2].mean(), 9.81, atol=0.5)
    assert sig["v_correvit_poi"].shape == (999, 2)
