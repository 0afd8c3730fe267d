"""A first channel map for a log: best guesses by signal name, then by vehicle physics.

1. Each schema channel takes the log signal whose name (failing that: group or message
   name + signal name) matches its patterns (English, German and ReV-StED spellings),
   preferring a declared unit of the right quantity and
   the highest rate; the unit is the log's declared one, else a common default.
2. With every input found, the recording is built from the guesses and the consistency
   statistics of :func:`uahl.data.validate.physics_ratios` correct them: a speedometer /
   wheel-speed ratio near 3.6 or 1/3.6 fixes an undeclared speed unit; the yaw rate's sign
   is flipped when two of lateral acceleration, rear wheel-speed difference and steering
   disagree with it, else a single disagreeing lateral acceleration or steering angle is
   flipped (ISO 8855: all positive in a left turn).

Every guess is written with a comment saying why, for the user to confirm.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from uahl import signals
from uahl.data import validate
from uahl.data.vehicle_logs import units
from uahl.data.vehicle_logs.build import build_recording, measured_rate
from uahl.data.vehicle_logs.channel_map import MAP_KEYS, ChannelMap, MapEntry, entry_toml
from uahl.data.vehicle_logs.sources import LogContents, RawSignal, list_log_signals
from uahl.errors import DataError

_CORNERS = {  # short tokens (need word boundaries), long spellings
    "fl": (("fl", "vl"), ("front_?left", "left_?front", "vorne_?links")),
    "fr": (("fr", "vr"), ("front_?right", "right_?front", "vorne_?rechts")),
    "rl": (("rl", "hl"), ("rear_?left", "left_?rear", "hinten_?links")),
    "rr": (("rr", "hr"), ("rear_?right", "right_?rear", "hinten_?rechts")),
}


def _corner_pattern(corner: str) -> str:
    short, long = ("|".join(tokens) for tokens in _CORNERS[corner])
    token = rf"((?<![a-z])({short})(?![a-z])|{long})"
    return (rf"(wheel|whl|rad|vel|wsp|ws)\w*?{token}|{token}\w*(wheel|whl|rad|vel)"
            rf"|vel({short})")


#: Name patterns (lower-case regular expressions) of each schema channel.
PATTERNS: dict[str, str] = {
    "speedometer": (r"speedo|tacho|vehicle_?speed|veh_?spd|v_?veh|fahrzeuggeschw|displ\w*speed"
                    r"|angez\w*geschw"),
    "steering_wheel_angle": (r"steer\w*ang|lenkradwinkel|lenkwinkel|sw_?pos|sw_?ang|\bswa\b"
                             r"|sas_?ang"),
    "yaw_rate": r"yaw|gier",
    "lateral_acceleration": r"lat\w*acc|acc\w*lat|querbeschl|quer_?acc|(?<![a-z])a_?y(?![a-z])",
    "brake_pressure": (r"brake\w*press|brk\w*press|brems\w*druck|mc_?press|p_?brake"
                       r"|(?<![a-z])p_?br(?![a-z])"),
    **{f"wheel_speed_{c}": _corner_pattern(c) for c in _CORNERS},
    "sideslip": r"sideslip|slip_?ang|schwimmwinkel|(?<![a-z])beta(?![a-z])",
}


@dataclass
class MapTemplate:
    """Guessed entries, a comment per key and the log's signal list."""

    entries: dict[str, MapEntry]
    comments: dict[str, str]
    contents: LogContents
    notes: list[str] = field(default_factory=list)

    def listing(self) -> str:
        rows = [(s.name, s.unit or "-", _rate(s), s.origin, s.time.size)
                for sigs in self.contents.signals.values() for s in sigs]  # fmt: skip
        width = max((len(r[0]) for r in rows), default=6)
        lines = [f"{'signal':<{width}}  {'unit':<8} {'rate Hz':>8} {'samples':>8}  source"]
        for name, unit, rate, origin, n in sorted(rows):
            lines.append(f"{name:<{width}}  {unit:<8} {rate:>8.2f} {n:>8}  {origin}")
        return "\n".join(lines)

    def to_toml(self) -> str:
        lines = ["# Channel map guessed by `uahl data map-template`: confirm every line.",
                 "# Signals in the log (name, unit, rate):"]  # fmt: skip
        lines += [f"#   {line}" for line in self.listing().splitlines()]
        lines += [f"# note: {n}" for n in self.notes]
        lines.append("")
        lines.append("[signals]")
        for key in MAP_KEYS:
            if key in self.entries:
                lines.append(f"{entry_toml(self.entries[key])}  # {self.comments[key]}")
            else:
                quantity = units.QUANTITY[key]
                lines.append(f'# {key} = {{ signal = "?", unit = '
                             f'"{units.DEFAULT_LOG_UNIT[quantity]}", sign = 1 }}  '
                             f"# {self.comments[key]}")  # fmt: skip
        lines += ["", "[sync]", f"rate_hz = {signals.SAMPLE_RATE_HZ!r}", "max_age_s = 0.1", ""]
        return "\n".join(lines)


def _rate(s: RawSignal) -> float:
    return measured_rate(np.sort(s.time)) if s.time.size > 1 else float("nan")


def _candidates(key: str, contents: LogContents, used: set[int]) -> list[RawSignal]:
    """Signals whose name matches; failing that, whose group/message + name does."""
    pattern = re.compile(PATTERNS[key])
    occurrences = [s for occ in contents.signals.values() for s in occ if id(s) not in used]
    found = [s for s in occurrences if pattern.search(s.name.lower())]
    if not found:
        found = [s for s in occurrences if pattern.search(f"{s.message}_{s.name}".lower())]
    right_unit = [s for s in found if units.factor(key, s.unit) is not None]
    pool = right_unit or [s for s in found if units.quantity_of(s.unit) is None]
    return sorted(pool, key=lambda s: -_rate(s))


def _guess_names(contents: LogContents) -> tuple[dict[str, MapEntry], dict[str, str], dict]:
    """Entries, comments and the chosen occurrence of each signal, by map key."""
    entries: dict[str, MapEntry] = {}
    comments: dict[str, str] = {}
    chosen: dict[str, RawSignal] = {}
    used: set[int] = set()
    for key in MAP_KEYS:
        cands = _candidates(key, contents, used)
        if not cands:
            comments[key] = "no signal name matched: pick one from the list above"
            continue
        best = chosen[key] = cands[0]
        used.add(id(best))
        declared = units.factor(key, best.unit) is not None
        unit = best.unit if declared else units.DEFAULT_LOG_UNIT[units.QUANTITY[key]]
        twice = len(contents.signals[best.name]) > 1 and best.message
        entries[key] = MapEntry(key, best.name, unit, 1, best.message if twice else None)
        others = ", ".join(s.name for s in cands[1:4])
        why = f"name match, {_rate(best):.0f} Hz, unit " + (
            "declared in the log" if declared else "NOT declared in the log: a guess"
        )
        comments[key] = why + (f"; also matched: {others}" if others else "")
    return entries, comments, chosen


def _ratios(chosen: dict[str, RawSignal], entries: dict[str, MapEntry], file: str):
    cmap = ChannelMap({k: entries[k] for k in signals.INPUT_KEYS})
    contents = LogContents({k: [chosen[k]] for k in signals.INPUT_KEYS})
    rec, _ = build_recording(contents, cmap, file=file, name="template", gaps="split",
                             checks=False)  # fmt: skip
    return validate.physics_ratios(rec.inputs)


def _flip(entries: dict, comments: dict, key: str, why: str) -> None:
    entries[key] = replace(entries[key], sign=-entries[key].sign)
    comments[key] += f"; sign -1 because {why}"


def _fix_speed_units(stats, entries, comments, chosen) -> bool:
    ratio = stats.speedometer_over_wheels
    if ratio is None:
        return False
    if 2.4 < ratio < 5.5:
        keys, unit = signals.WHEEL_SPEED_KEYS, "m/s"
    elif 1 / 5.5 < ratio < 1 / 2.4:
        keys, unit = ("speedometer",), "m/s"
    else:
        return False
    for key in keys:
        if units.factor(key, chosen[key].unit) is None:
            entries[key] = replace(entries[key], unit=unit)
            comments[key] += f"; unit {unit}: speedometer / wheel speeds was {ratio:.2f}"
    return True


def _fix_signs(stats, entries, comments) -> bool:
    k, track, same = stats.lat_acc_over_v_yaw, stats.rear_track_m, stats.steering_same_sign
    votes = [k is not None and k < -0.4, track is not None and track < 0,
             same is not None and same < 0.2]  # fmt: skip
    if sum(votes) >= 2:
        _flip(entries, comments, "yaw_rate", "it disagreed with the other turning signals")
    elif votes[0]:
        _flip(entries, comments, "lateral_acceleration", f"a_y / (v yaw rate) was {k:.2f}")
    elif votes[2]:
        _flip(entries, comments, "steering_wheel_angle",
              f"it had the yaw rate's sign in {same:.0%} of turning samples")  # fmt: skip
    else:
        return False
    return True


def guess_map(contents: LogContents, *, file: str = "log") -> MapTemplate:
    """Guess a channel map for a log's signals (see the module docstring)."""
    entries, comments, chosen = _guess_names(contents)
    template = MapTemplate(entries, comments, contents)
    if any(k not in entries for k in signals.INPUT_KEYS):
        template.notes.append("not every input was found: no physics checks of the guesses")
        return template
    try:
        for _ in range(4):
            stats = _ratios(chosen, entries, file)
            if not (_fix_speed_units(stats, entries, comments, chosen)
                    or _fix_signs(stats, entries, comments)):  # fmt: skip
                break
    except DataError as exc:
        template.notes.append(f"the guesses do not build a recording: {exc}")
        return template
    template.notes.append(f"physics with these guesses: {stats.to_text()}")
    if "sideslip" in entries:
        comments["sideslip"] += "; its sign cannot be checked from the onboard signals"
    return template


def map_template(path: str | os.PathLike, dbc: str | os.PathLike | None = None) -> MapTemplate:
    """List a log's signals and guess its channel map."""
    contents = list_log_signals(path, dbc)
    if not contents.signals:
        raise DataError("the log has no numeric signals", file=str(Path(path)))
    return guess_map(contents, file=str(path))

