"""One way to declare and check configuration constraints.

Every typed config of the package is a frozen dataclass that derives from
:class:`Config` and declares, per field, what values it accepts in the class variable
``_constraints`` (in the spirit of scikit-learn's ``_parameter_constraints``)::

    @dataclass(frozen=True)
    class WindowSpec(Config):
        encoder_length: int = 100
        _constraints: ClassVar[Constraints] = {"encoder_length": [Interval(int, 1, None)]}

``__post_init__`` checks every declared field with :func:`validate_fields` and then
calls :meth:`Config._check`, where a class puts the checks that relate several fields.
A violation is a :class:`uahl.errors.ConfigError` that names the class, the field, the
value and what was expected. :meth:`Config.from_dict` is the single reader of configs
from JSON: unknown keys are refused everywhere the same way.

Written by hand because scikit-learn's constraint checker is private API
(``sklearn.utils._param_validation``) and is tied to estimators, not dataclasses.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Literal

from uahl.errors import ConfigError

__all__ = [
    "Config",
    "Constraints",
    "Interval",
    "Options",
    "Predicate",
    "positive",
    "config_from_dict",
    "reject_unknown_keys",
    "validate_fields",
]


@dataclass(frozen=True)
class Interval:
    """A number of ``kind`` (int or float, bools refused) in [left, right].

    ``None`` leaves a side open-ended; ``closed`` says which ends are included. Floats
    must be finite.
    """

    kind: type
    left: float | None
    right: float | None
    closed: Literal["both", "left", "right", "neither"] = "both"

    def accepts(self, value: Any) -> bool:
        if isinstance(value, bool):
            return False
        if self.kind is int and not isinstance(value, numbers.Integral):
            return False
        if self.kind is float and not isinstance(value, numbers.Real):
            return False
        if isinstance(value, numbers.Real) and not math.isfinite(float(value)):
            return False
        if self.left is not None:
            if value < self.left or (value == self.left and self.closed in ("right", "neither")):
                return False
        if self.right is not None:
            if value > self.right or (value == self.right and self.closed in ("left", "neither")):
                return False
        return True

    def __str__(self) -> str:
        lo = "-inf" if self.left is None else f"{self.left:g}"
        hi = "inf" if self.right is None else f"{self.right:g}"
        lb = "[" if self.closed in ("both", "left") and self.left is not None else "("
        rb = "]" if self.closed in ("both", "right") and self.right is not None else ")"
        return f"{'an integer' if self.kind is int else 'a finite number'} in {lb}{lo}, {hi}{rb}"


@dataclass(frozen=True)
class Options:
    """One of a fixed set of values."""

    values: tuple

    def __init__(self, values: Iterable) -> None:
        object.__setattr__(self, "values", tuple(values))

    def accepts(self, value: Any) -> bool:
        return value in self.values

    def __str__(self) -> str:
        return "one of " + ", ".join(repr(v) for v in self.values)


@dataclass(frozen=True)
class Predicate:
    """Any test that does not fit the two above, with the words that describe it."""

    test: Callable[[Any], bool]
    description: str

    def accepts(self, value: Any) -> bool:
        try:
            return bool(self.test(value))
        except (TypeError, ValueError):
            return False

    def __str__(self) -> str:
        return self.description


Constraint = Interval | Options | Predicate | type | None
"""``None`` accepts ``None``; a type accepts its instances."""
Constraints = Mapping[str, list]


def _accepts(constraint: Constraint, value: Any) -> bool:
    if constraint is None:
        return value is None
    if isinstance(constraint, type):
        return isinstance(value, constraint) and not (
            constraint is not bool and isinstance(value, bool)
        )
    return constraint.accepts(value)


def _describe(constraint: Constraint) -> str:
    if constraint is None:
        return "None"
    if isinstance(constraint, type):
        return f"a {constraint.__name__}"
    return str(constraint)


def validate_fields(obj: Any, constraints: Constraints | None = None) -> None:
    """Check each declared field of ``obj``; a field passes if any constraint accepts it."""
    constraints = type(obj)._constraints if constraints is None else constraints
    name = type(obj).__name__
    for field_name, accepted in constraints.items():
        value = getattr(obj, field_name)
        if not any(_accepts(c, value) for c in accepted):
            expected = " or ".join(_describe(c) for c in accepted)
            raise ConfigError(f"{name}.{field_name} must be {expected}, got {value!r}")


def reject_unknown_keys(cls: type, data: Mapping[str, Any], *, source: str) -> None:
    """Refuse keys that are not fields of the dataclass ``cls``, naming them."""
    known = {f.name for f in fields(cls) if f.init}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(
            f"{source}: unknown {cls.__name__} key(s) {unknown}; known: {sorted(known)}"
        )


def config_from_dict(cls: type, data: Mapping[str, Any], *, source: str = "<dict>") -> Any:
    """Build the dataclass ``cls`` from a mapping, refusing unknown keys."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: a {cls.__name__} must be a JSON object, got {data!r}")
    reject_unknown_keys(cls, data, source=source)
    try:
        return cls(**data)
    except TypeError as exc:  # a wrong value type that the constructor itself refused
        raise ConfigError(f"{source}: {exc}") from None


@dataclass(frozen=True)
class Config:
    """Base of every typed config: declared constraints, one ``from_dict``."""

    _constraints: ClassVar[Constraints] = {}

    def __post_init__(self) -> None:
        validate_fields(self)
        self._check()

    def _check(self) -> None:
        """Checks that relate several fields; raise ConfigError. Default: none."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "<dict>") -> Any:
        return config_from_dict(cls, data, source=source)


def positive(kind: type = float) -> Interval:
    """Shorthand for a strictly positive number."""
    return Interval(kind, 0, None, closed="neither")
