"""Scenario-level train / validation / test split (paper "Dataset"; docs/conventions.md, "Splits").

Whole scenarios go to train / validation / test in 70 : 10 : 20 **by duration**,
stratified by maneuver and seeded. The validation scenarios are split again by scenario
into *fusion-fit* (fitting DF / GF / the EF threshold) and *fusion-check* (choosing the GF
component count), also stratified and seeded. The result is a :class:`SplitManifest`,
written to JSON so that every later step uses the very same split.

Algorithm (deterministic for a seed): maneuvers are processed in sorted order, the
scenarios of each in a seeded random order; each scenario goes to the split whose
*running* deficit ``fraction_k * (duration seen so far) - duration_k`` is largest. Running
deficits keep every maneuver close to the fractions and the total within about one
scenario of them. When there are at least as many scenarios as splits, no split with a
positive fraction is left empty (the shortest scenario of the fullest split moves there).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uahl.atomic import write_text_atomic
from uahl.data.recording import Recording
from uahl.errors import ConfigError, DataError

SPLIT_FORMAT = "uahl-split/1"
SPLITS = ("train", "validation", "test")


@dataclass
class SplitManifest:
    """Scenario ids per split plus what produced them."""

    train: list[str]
    validation: list[str]
    test: list[str]
    fusion_fit: list[str] = field(default_factory=list)
    fusion_check: list[str] = field(default_factory=list)
    seed: int = 0
    fractions: tuple[float, float, float] = (0.7, 0.1, 0.2)
    fusion_fit_fraction: float = 0.5
    every_maneuver: bool = False
    """Whether every maneuver with enough scenarios was put in every split (and in both
    fusion halves) (:func:`split_scenarios`)."""
    durations: dict[str, float] = field(default_factory=dict)
    """Duration in s of every scenario."""
    maneuvers: dict[str, str] = field(default_factory=dict)
    format: str = SPLIT_FORMAT
    method: str = "scenario"
    """``scenario`` (this module) or ``time-continuous`` (:mod:`uahl.data.continuous`)."""
    pieces: list[dict] = field(default_factory=list)
    """Time-continuous split only: ``{recording, start, rows, part}`` per piece, in order."""

    def __post_init__(self) -> None:
        sets = {name: set(getattr(self, name)) for name in SPLITS}
        for a in range(3):
            for b in range(a + 1, 3):
                common = sets[SPLITS[a]] & sets[SPLITS[b]]
                if common:
                    raise DataError(
                        f"split leakage: scenario(s) {sorted(common)[:5]} are in both "
                        f"{SPLITS[a]} and {SPLITS[b]}"
                    )
        fusion = set(self.fusion_fit) | set(self.fusion_check)
        if set(self.fusion_fit) & set(self.fusion_check) or not fusion <= sets["validation"]:
            raise DataError("fusion-fit / fusion-check must be disjoint parts of validation")

    def split_of(self, scenario_id: str) -> str:
        for name in SPLITS:
            if scenario_id in getattr(self, name):
                return name
        raise KeyError(f"scenario {scenario_id!r} is in no split")

    def duration(self, split: str) -> float:
        """Total duration of a split (``train`` / ``validation`` / ``test`` / ``fusion_*``)."""
        return float(sum(self.durations[s] for s in getattr(self, split)))

    def to_dict(self) -> dict:
        return {
            "format": self.format,
            "seed": self.seed,
            "fractions": list(self.fractions),
            "fusion_fit_fraction": self.fusion_fit_fraction,
            "every_maneuver": self.every_maneuver,
            "train": self.train,
            "validation": self.validation,
            "test": self.test,
            "fusion_fit": self.fusion_fit,
            "fusion_check": self.fusion_check,
            "durations": self.durations,
            "maneuvers": self.maneuvers,
            "method": self.method,
            **({"pieces": self.pieces} if self.pieces else {}),
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "<dict>") -> SplitManifest:
        if data.get("format") != SPLIT_FORMAT:
            raise DataError(
                f"not a split manifest (format {data.get('format')!r}, expected {SPLIT_FORMAT!r})",
                file=source,
            )
        try:
            return cls(
                train=[str(s) for s in data["train"]],
                validation=[str(s) for s in data["validation"]],
                test=[str(s) for s in data["test"]],
                fusion_fit=[str(s) for s in data.get("fusion_fit", [])],
                fusion_check=[str(s) for s in data.get("fusion_check", [])],
                seed=int(data.get("seed", 0)),
                fractions=tuple(float(f) for f in data.get("fractions", (0.7, 0.1, 0.2))),
                fusion_fit_fraction=float(data.get("fusion_fit_fraction", 0.5)),
                every_maneuver=bool(data.get("every_maneuver", False)),
                durations={str(k): float(v) for k, v in data.get("durations", {}).items()},
                maneuvers={str(k): str(v) for k, v in data.get("maneuvers", {}).items()},
                method=str(data.get("method", "scenario")),
                pieces=[dict(p) for p in data.get("pieces", [])],
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, DataError):
                raise DataError(str(exc), file=source) from None
            raise DataError(f"malformed split manifest: {exc!r}", file=source) from exc


def write_split(path: str | os.PathLike, manifest: SplitManifest) -> Path:
    """Write the split manifest as JSON, atomically."""
    path = Path(path)
    write_text_atomic(path, json.dumps(manifest.to_dict(), indent=2) + "\n")
    return path


def read_split(path: str | os.PathLike) -> SplitManifest:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError("split manifest does not exist", file=str(path)) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read split manifest: {exc}", file=str(path)) from exc
    return SplitManifest.from_dict(data, source=str(path))


def scenarios_of(recordings: Sequence[Recording], ids: Sequence[str]) -> list[Recording]:
    """The scenarios ``ids`` (e.g. one part of a split) as recordings of their own, in the
    order given."""
    where = {sc.scenario_id: rec for rec in recordings for sc in rec.scenarios}
    missing = [s for s in ids if s not in where]
    if missing:
        raise DataError(f"scenario id(s) not in the data: {missing[:5]}")
    return [where[s].scenario(s) for s in ids]


def scenario_table(recordings: Sequence[Recording]) -> list[tuple[str, str, float]]:
    """``(scenario id, maneuver, duration s)`` of every scenario; ids must be unique."""
    rows: list[tuple[str, str, float]] = []
    seen: set[str] = set()
    for rec in recordings:
        period = 1.0 / rec.sample_rate if len(rec) > 1 else 0.0
        for sc in rec.scenarios:
            if sc.scenario_id in seen:
                raise DataError(
                    f"scenario id {sc.scenario_id!r} occurs twice", file=rec.source or rec.name
                )
            seen.add(sc.scenario_id)
            rows.append((sc.scenario_id, sc.maneuver, sc.n_samples * period))
    return rows


def _assign(
    items: Sequence[tuple[str, str, float]], fractions: Sequence[float], seed: int,
    every_maneuver: bool = False,
) -> list[list[str]]:
    """Stratified running-deficit assignment (see the module docstring); with
    ``every_maneuver``, then :func:`_cover_maneuvers`."""
    fractions = np.asarray(fractions, dtype=np.float64)
    rng = np.random.default_rng(seed)
    by_maneuver: dict[str, list[tuple[str, float]]] = {}
    for sid, maneuver, duration in items:
        by_maneuver.setdefault(maneuver, []).append((sid, duration))
    parts: list[list[str]] = [[] for _ in fractions]
    assigned = np.zeros(fractions.size)
    seen = 0.0
    for maneuver in sorted(by_maneuver):
        group = by_maneuver[maneuver]
        for j in rng.permutation(len(group)):
            sid, duration = group[j]
            seen += duration
            deficit = fractions * seen - assigned
            deficit[fractions <= 0] = -np.inf
            k = int(np.argmax(deficit))
            parts[k].append(sid)
            assigned[k] += duration
    durations = {sid: d for sid, _, d in items}
    needed = [k for k in range(fractions.size) if fractions[k] > 0]
    if every_maneuver:
        _cover_maneuvers(parts, by_maneuver, needed, durations)
    if len(items) >= len(needed):
        for k in needed:
            if not parts[k]:
                donor = max(needed, key=lambda q: len(parts[q]))
                shortest = min(parts[donor], key=lambda s: durations[s])
                parts[donor].remove(shortest)
                parts[k].append(shortest)
    return parts


def _cover_maneuvers(parts: list[list[str]], by_maneuver: dict[str, list[tuple[str, float]]],
                     needed: list[int], durations: dict[str, float]) -> None:
    """Every maneuver with at least as many scenarios as splits gets one in each: where a
    split has none of it, the maneuver's shortest scenario moves there from the split that
    holds most of them. The running deficits are global, so a maneuver of a few scenarios
    can otherwise miss the small validation share altogether (the default benchmark's
    slalom, step steer and U-turn did), and then the fusions never see it."""
    where = {sid: k for k, part in enumerate(parts) for sid in part}
    for maneuver in sorted(by_maneuver):
        ids = [sid for sid, _ in by_maneuver[maneuver]]
        if len(ids) < len(needed):
            continue
        for k in needed:
            if any(where[s] == k for s in ids):
                continue
            donor = max(needed, key=lambda q: (sum(where[s] == q for s in ids), -q))
            moved = min((s for s in ids if where[s] == donor), key=lambda s: durations[s])
            parts[donor].remove(moved)
            parts[k].append(moved)
            where[moved] = k


def split_scenarios(
    recordings: Sequence[Recording],
    *,
    fractions: tuple[float, float, float] = (0.7, 0.1, 0.2),
    seed: int = 0,
    fusion_fit_fraction: float = 0.5,
    every_maneuver: bool = False,
) -> SplitManifest:
    """Scenario-level split by duration, stratified by maneuver, seeded.

    See docs/conventions.md, "Splits"."""
    if len(fractions) != 3 or any(f < 0 for f in fractions) or abs(sum(fractions) - 1) > 1e-9:
        raise ConfigError(f"fractions must be three non-negative numbers summing to 1: {fractions}")
    if not 0 < fusion_fit_fraction < 1:
        raise ConfigError(f"fusion_fit_fraction must be in (0, 1), got {fusion_fit_fraction}")
    items = scenario_table(recordings)
    if not items:
        raise DataError("no scenarios to split")
    train, validation, test = _assign(items, fractions, seed, every_maneuver)
    fusion_fit, fusion_check = split_fusion(
        items, validation, fit_fraction=fusion_fit_fraction, seed=seed,
        every_maneuver=every_maneuver,
    )
    return SplitManifest(
        train=train,
        validation=validation,
        test=test,
        fusion_fit=fusion_fit,
        fusion_check=fusion_check,
        seed=seed,
        fractions=tuple(float(f) for f in fractions),
        fusion_fit_fraction=fusion_fit_fraction,
        every_maneuver=every_maneuver,
        durations={sid: d for sid, _, d in items},
        maneuvers={sid: m for sid, m, _ in items},
    )


def split_fusion(
    items: Sequence[tuple[str, str, float]] | Sequence[Recording],
    validation_ids: Sequence[str],
    *,
    fit_fraction: float = 0.5,
    seed: int = 0,
    every_maneuver: bool = False,
) -> tuple[list[str], list[str]]:
    """Split the validation scenarios into (fusion-fit, fusion-check), stratified, seeded.

    ``items`` is :func:`scenario_table` output or the recordings. With a single
    validation scenario, fusion-check is empty (the caller must then fit and check on the
    same data, or re-split with more validation data).
    """
    if items and isinstance(items[0], Recording):
        items = scenario_table(items)  # type: ignore[arg-type]
    wanted = set(validation_ids)
    chosen = [it for it in items if it[0] in wanted]  # type: ignore[index]
    # A separate random stream from the main split's.
    fit, check = _assign(chosen, (fit_fraction, 1 - fit_fraction), seed + 7919, every_maneuver)
    return fit, check
