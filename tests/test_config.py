"""The one constraint mechanism every config uses (uahl.config)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import pytest

from uahl.config import Config, Interval, Options, Predicate, positive
from uahl.errors import ConfigError, UahlError


@dataclass(frozen=True)
class _Example(Config):
    count: int = 1
    scale: float = 0.5
    mode: str = "x"
    limit: float | None = None
    _constraints: ClassVar = {
        "count": [Interval(int, 1, None)],
        "scale": [positive()],
        "mode": [Options(["x", "y"])],
        "limit": [None, Interval(float, 0.0, 1.0, closed="left")],
    }

    def _check(self) -> None:
        if self.mode == "y" and self.count < 2:
            raise ConfigError("_Example: mode 'y' needs count >= 2")


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"count": 0}, "_Example.count must be an integer in [1, inf), got 0"),
        ({"count": True}, "got True"),
        ({"count": 1.5}, "got 1.5"),
        ({"scale": 0.0}, "_Example.scale must be a finite number in (0, inf), got 0.0"),
        ({"scale": float("inf")}, "got inf"),
        ({"mode": "z"}, "must be one of 'x', 'y', got 'z'"),
        ({"limit": 1.0}, "must be None or a finite number in [0, 1), got 1.0"),
        ({"mode": "y"}, "needs count >= 2"),
    ],
)
def test_each_violation_names_class_field_value(changes, needle):
    with pytest.raises(ConfigError) as info:
        _Example(**changes)
    assert needle in str(info.value)
    assert isinstance(info.value, UahlError) and isinstance(info.value, ValueError)


def test_accepted_values_pass_and_round_trip():
    cfg = _Example(count=3, scale=2, mode="y", limit=0.0)
    assert _Example.from_dict(cfg.to_dict()) == cfg


def test_from_dict_refuses_unknown_keys_and_non_objects():
    with pytest.raises(ConfigError, match=r"run\.json: unknown _Example key\(s\) \['colour'\]"):
        _Example.from_dict({"colour": 1}, source="run.json")
    with pytest.raises(ConfigError, match="must be a JSON object"):
        _Example.from_dict([1, 2], source="run.json")


def test_predicate_and_type_constraints():
    even = Predicate(lambda v: v % 2 == 0, "an even integer")
    assert even.accepts(4) and not even.accepts(3) and not even.accepts("a")
    assert Interval(float, None, 0.0, closed="neither").accepts(-1e9)
    assert not Interval(float, None, 0.0, closed="neither").accepts(0.0)
