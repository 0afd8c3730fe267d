"""Messages that name the likely cause; the same verdict from inspect and convert."""

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from uahl import signals
from uahl.cli import main
from uahl.data.io import read_recording, revsted_frame
from uahl.data.synthetic import synthetic_recording
from uahl.errors import DataError, DataWarning

N = 600


@pytest.fixture(scope="module")
def rec():
    return synthetic_recording(N, seed=5, noise=0.003)


@pytest.fixture
def frame(rec):
    return revsted_frame(rec)


def _error(path: Path) -> DataError:
    with pytest.raises(DataError) as info:
        read_recording(path)
    assert info.value.file == str(path)
    return info.value


# ------------------------------------------------------------------ exports of other tools


@pytest.mark.parametrize("decimal", [",", "."])
def test_semicolon_export_is_named(tmp_path, frame, decimal):
    path = tmp_path / "semi.csv"
    frame.to_csv(path, index=False, sep=";", decimal=decimal)
    err = _error(path)
    assert "semicolon-separated" in str(err) and "ragged" not in str(err)
    assert ("decimal commas" in str(err)) == (decimal == ",")


def test_tab_separated_export_is_named(tmp_path, frame):
    path = tmp_path / "tab.csv"
    frame.to_csv(path, index=False, sep="\t")
    assert "tab-separated" in str(_error(path))


def test_utf8_byte_order_mark_is_accepted(tmp_path, frame, rec):
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + frame.to_csv(index=False).encode())
    np.testing.assert_array_equal(read_recording(path).time, rec.time)


@pytest.mark.parametrize("ending", ["\r"])
def test_cr_only_line_endings_are_named(tmp_path, frame, ending):
    path = tmp_path / "mac.csv"
    path.write_bytes(frame.to_csv(index=False).replace("\n", ending).encode())
    err = _error(path)
    assert "carriage return only" in str(err) and "no data rows" not in str(err)


def test_crlf_line_endings_load(tmp_path, frame, rec):
    path = tmp_path / "dos.csv"
    path.write_bytes(frame.to_csv(index=False).replace("\n", "\r\n").encode())
    np.testing.assert_allclose(read_recording(path).inputs, rec.inputs, rtol=1e-9, atol=1e-9)


def _quoted(frame: pd.DataFrame, header_comma: bool, row_comma: bool) -> str:
    lines = frame.to_csv(index=False).splitlines()
    header = ",".join(f'"{c}"' for c in lines[0].split(","))
    rows = [line + ("," if row_comma else "") for line in lines[1:]]
    return "\n".join([header + ("," if header_comma else ""), *rows]) + "\n"


def test_quoted_header_with_a_trailing_delimiter_is_named(tmp_path, frame):
    path = tmp_path / "q.csv"
    path.write_text(_quoted(frame, header_comma=True, row_comma=False))
    err = _error(path)
    assert "header ends with a delimiter" in str(err) and "duplicate" not in str(err)


def test_rows_with_a_trailing_delimiter_never_shift_columns(tmp_path, frame):
    path = tmp_path / "q.csv"
    path.write_text(_quoted(frame, header_comma=False, row_comma=True))
    err = _error(path)
    assert "ends with a delimiter" in str(err) and err.row == 1


def test_trailing_delimiter_on_every_line_loads(tmp_path, frame, rec):
    path = tmp_path / "q.csv"
    path.write_text(_quoted(frame, header_comma=True, row_comma=True))
    back = read_recording(path)
    np.testing.assert_allclose(back.inputs, rec.inputs, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(back.time, rec.time)


def test_duplicated_parquet_column_names_the_column_not_the_schema(tmp_path, frame):
    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = pa.Table.from_arrays(
        [*table.columns, table.column("LatAcc_obd")], names=[*table.column_names, "LatAcc_obd"]
    )
    path = tmp_path / "dup.parquet"
    pq.write_table(table, path)
    err = _error(path)
    assert err.column == "LatAcc_obd" and "twice" in str(err)
    assert len(str(err)) < 200  # not the whole schema


@pytest.mark.parametrize(
    ("row", "column"), [(1, "INS_time_sec"), (50, "LatAcc_obd"), (N, "VelRR_obd")]
)
def test_non_utf8_byte_in_a_data_cell(tmp_path, frame, row, column):
    path = tmp_path / "latin.csv"
    frame.to_csv(path, index=False)
    lines = path.read_bytes().split(b"\n")
    j = list(frame.columns).index(column)
    cells = lines[row].split(b",")
    cells[j] = cells[j] + b"\xe9"
    lines[row] = b",".join(cells)
    path.write_bytes(b"\n".join(lines))
    err = _error(path)
    assert (err.column, err.row) == (column, row) and "not UTF-8" in str(err)


def test_non_utf8_byte_in_an_unused_column(tmp_path, frame):
    frame["comment"] = "ok"
    frame.loc[9, "comment"] = "caf\xe9"
    path = tmp_path / "latin.csv"
    frame.to_csv(path, index=False, encoding="latin-1")
    err = _error(path)
    assert (err.column, err.row) == ("comment", 10)


def test_non_utf8_header_gets_the_same_treatment(tmp_path, frame):
    frame = frame.rename(columns={"brake_pressure_obd": "brake_pressure_obd"})
    frame["Druck_\xfc"] = 1.0
    path = tmp_path / "latin.csv"
    frame.to_csv(path, index=False, encoding="latin-1")
    err = _error(path)
    assert "in the header" in str(err) and "not UTF-8" in str(err)


# ------------------------------------------------------------------ one verdict


def _bad_files(tmp_path: Path, frame: pd.DataFrame) -> list[Path]:
    paths = []
    semi = tmp_path / "semi.csv"
    frame.to_csv(semi, index=False, sep=";", decimal=",")
    mac = tmp_path / "mac.csv"
    mac.write_bytes(frame.to_csv(index=False).replace("\n", "\r").encode())
    quoted = tmp_path / "quoted.csv"
    quoted.write_text(_quoted(frame, header_comma=True, row_comma=False))
    gap = tmp_path / "gap.csv"
    frame.drop(index=range(100, 110)).to_csv(gap, index=False)
    nan = tmp_path / "nan.csv"
    frame.assign(SW_pos_obd=frame["SW_pos_obd"].where(frame.index != 40)).to_csv(nan, index=False)
    rad = tmp_path / "rad.csv"
    frame.assign(Yawrate_obd=np.deg2rad(frame["Yawrate_obd"])).to_csv(rad, index=False)
    latin = tmp_path / "latin.csv"
    frame.assign(note=["caf\xe9" if i == 300 else "ok" for i in range(len(frame))]).to_csv(
        latin, index=False, encoding="latin-1"
    )
    paths += [semi, mac, quoted, gap, nan, rad, latin]
    return paths


def test_inspect_and_convert_give_the_same_message(tmp_path, frame):
    runner = CliRunner()
    for path in _bad_files(tmp_path, frame):
        inspect = runner.invoke(main, ["data", "inspect", str(path)])
        convert = runner.invoke(main, ["data", "convert", str(path), str(tmp_path / "o.csv")])
        assert inspect.exit_code == convert.exit_code == 2, path.name
        last = [ln for ln in inspect.output.splitlines() if ln.startswith("error:")]
        assert last == [ln for ln in convert.output.splitlines() if ln.startswith("error:")]
        assert str(_error(path)) in last[0]


# ------------------------------------------------------------------ units and reversing


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
@pytest.mark.parametrize("seed", [1, 7])
def test_canonical_speeds_in_kmh_are_an_error(tmp_path, suffix, seed):
    frame = synthetic_recording(N, seed=seed, noise=0.003).to_frame()
    for key in ("speedometer", *signals.WHEEL_SPEED_KEYS):
        frame[key] *= 3.6
    path = tmp_path / f"kmh{suffix}"
    frame.to_parquet(path) if suffix == ".parquet" else frame.to_csv(path, index=False)
    err = _error(path)
    assert "km/h where m/s is declared" in str(err)


def test_canonical_wheels_only_in_kmh_are_an_error(tmp_path):
    frame = synthetic_recording(N, seed=2, noise=0.003).to_frame()
    for key in signals.WHEEL_SPEED_KEYS:
        frame[key] *= 3.6
    path = tmp_path / "wheels.csv"
    frame.to_csv(path, index=False)
    assert "wheel" in str(_error(path))


def test_warnings_have_no_source_line():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.warn("file x: column 'y': odd ratio", DataWarning, stacklevel=1)
    text = warnings.formatwarning(
        caught[0].message, caught[0].category, caught[0].filename, caught[0].lineno
    )
    assert text == "DataWarning: file x: column 'y': odd ratio\n"


def _reversing(seed: int, speed_kmh: float) -> pd.DataFrame:
    rec = synthetic_recording(N, seed=seed, noise=0.003)
    frame = revsted_frame(rec)
    rows = slice(200, 300)  # .loc: rows 200..300 inclusive, 101 rows
    for col in ("speedo_obd", "VelFL_obd", "VelFR_obd", "VelRL_obd", "VelRR_obd"):
        frame.loc[rows, col] = -speed_kmh
    for col in ("SW_pos_obd", "Yawrate_obd", "LatAcc_obd"):
        frame.loc[rows, col] = 0.0
    return frame


@pytest.mark.parametrize("speed_kmh", [5.0, 12.0, 30.0])
def test_reversing_is_accepted_and_flagged(tmp_path, speed_kmh):
    path = tmp_path / "rev.csv"
    _reversing(3, speed_kmh).to_csv(path, index=False)
    back = read_recording(path)
    assert back.inputs[250, signals.I_SPEEDOMETER] == pytest.approx(-speed_kmh / 3.6)
    assert any("reversing in 101 row(s)" in note for note in back.notes)
    result = CliRunner().invoke(main, ["data", "inspect", str(path)])
    assert result.exit_code == 0 and "reversing in 101 row(s)" in result.output


def test_implausibly_fast_reversing_is_still_refused(tmp_path):
    path = tmp_path / "rev.csv"
    _reversing(3, 80.0).to_csv(path, index=False)
    assert "plausible range" in str(_error(path))
