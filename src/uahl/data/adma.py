"""Parser for the raw ADMA G-PRO+ export from a ROS bag (``ADMA_data_sample.csv``).

The export flattens a nested ROS message into one header row in which sub-fields repeat
(``acc_body_hr, x, y, z, rate_body_hr, x, y, z`` ...; eight ``poi_<n>`` blocks repeat the
same field names). pandas would mangle the duplicates into ``x.1, x.2`` and lose their
parent, so the header is named here by hand (no library reads this layout):

* a column whose cells are empty in every row is a *parent* (a nested message): it is
  dropped from the data and its name becomes the prefix of what follows it;
* ``x``, ``y``, ``z`` belong to the nearest preceding non-``x/y/z`` column:
  ``acc_body_hr.x``;
* a parent matching ``group_pattern`` (default ``poi_<n>``) owns the columns up to the
  next such parent; the last group has the same width as the others:
  ``poi_1.acc_body.x``, ``poi_1.inv_path_radius``;
* the ROS ``std_msgs/Header`` at the start becomes ``header.seq``,
  ``header.stamp.secs``, ``header.stamp.nsecs``, ``header.frame_id``.

Any name still duplicated after these rules is a DataError (never a silent mislabel).
The sample also wraps each data row in one quoted CSV field (with doubled quotes inside);
such rows are unwrapped and parsed again.

Units are the ADMA's (g, deg/s, deg, m/s); :func:`adma_signals` converts the ones the
package uses to SI.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from uahl.errors import DataError

G = 9.80665  # m/s^2 per g
_ROS_HEADER = ("header", "seq", "stamp", "secs", "nsecs", "frame_id")
_ROS_HEADER_NAMES = (
    None,
    "header.seq",
    None,
    "header.stamp.secs",
    "header.stamp.nsecs",
    "header.frame_id",
)
GPS_EPOCH_UNIX = 315_964_800  # 1980-01-06 00:00:00 UTC as Unix time
GPS_WEEK_S = 604_800
_AXES = ("x", "y", "z")


def name_columns(
    header: list[str], parents: set[int], *, group_pattern: str = r"poi_\d+"
) -> list[str | None]:
    """Full dotted name of each header column; None for parent (empty) columns."""
    names: list[str | None] = [None] * len(header)
    ros_header = {}
    for i in range(len(header) - len(_ROS_HEADER) + 1):
        if tuple(header[i : i + len(_ROS_HEADER)]) == _ROS_HEADER:
            ros_header = dict(enumerate(_ROS_HEADER_NAMES, start=i))
            break
    pattern = re.compile(group_pattern)
    markers = [i for i in range(len(header)) if i in parents and pattern.fullmatch(header[i])]
    group_of: dict[int, str] = {}
    if markers:
        widths = np.diff(markers)
        if widths.size and np.any(widths != widths[0]):
            raise DataError(
                f"groups {[header[m] for m in markers]} have different widths {widths.tolist()}"
            )
        width = int(widths[0]) if widths.size else len(header) - markers[0]
        for m in markers:
            for i in range(m + 1, min(m + width, len(header))):
                group_of[i] = header[m]
    parent_name = ""
    for i in range(len(header)):
        col = header[i].strip()
        if i in ros_header:
            names[i] = ros_header[i]
            continue
        prefix = f"{group_of[i]}." if i in group_of else ""
        if col in _AXES:
            full = f"{parent_name}.{col}"
        else:
            full = prefix + col
            parent_name = full
        names[i] = None if i in parents else full
    counts: dict[str, int] = {}
    for n in names:
        if n is not None:
            counts[n] = counts.get(n, 0) + 1
    dup = sorted(n for n, c in counts.items() if c > 1)
    if dup:
        raise DataError(f"column names still ambiguous after naming: {dup[:8]}")
    return names


def _parse_rows(data: str, n_fields: int, file: str) -> pd.DataFrame:
    body = data.split("\n", 1)[1] if "\n" in data else ""
    if not body.strip():
        raise DataError("header only: no data rows", file=file)
    raw = pd.read_csv(io.StringIO(body), header=None, dtype=str, keep_default_na=False)
    if raw.shape[1] == 1 and n_fields > 1:
        # Each row is one quoted field holding the real row: parse once more.
        raw = pd.read_csv(
            io.StringIO("\n".join(raw[0])), header=None, dtype=str, keep_default_na=False
        )
    if raw.shape[1] != n_fields:
        raise DataError(f"rows have {raw.shape[1]} fields, the header has {n_fields}", file=file)
    return raw


def _convert(series: pd.Series) -> pd.Series:
    stripped = series.str.strip().str.strip('"')
    if (stripped == "").all():
        return stripped
    numeric = pd.to_numeric(stripped.replace("", np.nan), errors="coerce")
    if numeric.notna().sum() == (stripped != "").sum():
        return numeric
    return stripped


def read_adma(path: str | os.PathLike, *, group_pattern: str = r"poi_\d+") -> pd.DataFrame:
    """Read an ADMA ROS export into a frame with unique dotted column names.

    Numeric columns become numbers (integers stay int64, e.g. the nanosecond
    ``rosbagTimestamp``), text columns lose their ROS quotes. Parent columns are dropped.
    """
    path = Path(path)
    file = str(path)
    if not path.is_file():
        raise DataError("file does not exist", file=file)
    data = path.read_text()
    if not data.strip():
        raise DataError("empty file", file=file)
    header = next(csv.reader([data.split("\n", 1)[0]]))
    raw = _parse_rows(data, len(header), file)
    parents = {i for i in range(len(header)) if (raw[i].str.strip() == "").all()}
    try:
        names = name_columns(header, parents, group_pattern=group_pattern)
    except DataError as exc:
        raise DataError(str(exc), file=file) from None
    columns = {name: _convert(raw[i]) for i, name in enumerate(names) if name is not None}
    return pd.DataFrame(columns)


def adma_signals(frame: pd.DataFrame) -> dict[str, np.ndarray]:
    """The ADMA channels the package uses, in SI and the ADMA body frame.

    * ``time``: the ADMA's own INS time (``ins_time_week``, ``ins_time_msec``) on its exact
      10 ms grid, as seconds since the Unix epoch in the GPS time scale (no leap seconds;
      on the sample it agrees with the ROS receive stamps to about 30 ms);
    * ``time_utc``: ``time`` minus the export's ``leap_seconds``;
    * ``time_rosbag``: the ROS receive stamp (``rosbagTimestamp``, ns) — bursty, arrives in
      batches, so not for synchronisation;
    * ``omega_body`` (N, 3) rad/s from ``rate_body_hr`` (deg/s);
    * ``acc_body`` (N, 3) m/s^2 from ``acc_body_hr`` (g);
    * ``v_correvit_poi`` (N, 2) m/s: the Correvit's analogue inputs ``ext_vel_an_x/y`` at
      the Correvit's point of installation;
    * ``sideslip_adma_poi`` rad from ``side_slip_angle`` (deg, the ADMA's own point).
    """
    need = ["rosbagTimestamp", "ins_time_week", "ins_time_msec", "leap_seconds"]
    need += ["ext_vel_an_x", "ext_vel_an_y", "side_slip_angle"]
    need += [f"{p}.{a}" for p in ("rate_body_hr", "acc_body_hr") for a in _AXES]
    missing = [c for c in need if c not in frame]
    if missing:
        raise DataError(f"missing ADMA column(s) {missing}", column=missing[0])
    week = frame["ins_time_week"].to_numpy(np.int64)
    msec = frame["ins_time_msec"].to_numpy(np.int64)
    time = (GPS_EPOCH_UNIX + week * GPS_WEEK_S).astype(np.float64) + msec / 1000.0
    return {
        "time": time,
        "time_utc": time - frame["leap_seconds"].to_numpy(np.float64),
        "time_rosbag": frame["rosbagTimestamp"].to_numpy(np.int64) / 1e9,
        "omega_body": np.deg2rad(frame[[f"rate_body_hr.{a}" for a in _AXES]].to_numpy(np.float64)),
        "acc_body": frame[[f"acc_body_hr.{a}" for a in _AXES]].to_numpy(np.float64) * G,
        "v_correvit_poi": frame[["ext_vel_an_x", "ext_vel_an_y"]].to_numpy(np.float64),
        "sideslip_adma_poi": frame["side_slip_angle"].to_numpy(np.float64) * (math.pi / 180),
    }
