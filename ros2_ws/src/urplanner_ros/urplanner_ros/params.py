"""The nodes' ROS parameters from one table each: declared, range-checked, read, and guarded.

A node lists its parameters as ``name → Param``; :func:`declare` declares them all with a
``ParameterDescriptor`` (description, type, ``FloatingPointRange``/``IntegerRange``),
returns their values, and installs the set-parameters callback: a change to a parameter
read only at start-up is refused with the reason; a change to a ``runtime`` one goes to the
node's ``apply`` (which refuses it by raising ``ValueError``, e.g. from the config
dataclass's validation) and takes effect as the node documents.

Where a parameter sets a field of a core config dataclass, :func:`from_field` takes its
default and description from the dataclass (the field's default and its line in the
``Attributes:`` section of the docstring), and :func:`build` builds the dataclass from the
values, so the ROS parameters and the core config state each fact once.
"""

from __future__ import annotations

import array
import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from urplanner_core.config_fields import field_default, field_help

#: A parameter value as the nodes read it (arrays as lists).
ParamValue = bool | int | float | str | list[bool] | list[int] | list[float] | list[str]
#: The values of a node's table, by parameter name.
ParamValues = Mapping[str, ParamValue]
#: Applies runtime changes (name → new value); raises ``ValueError`` to refuse them.
Apply = Callable[[dict[str, ParamValue]], None]

T = TypeVar("T")

_INT_MIN, _INT_MAX = -(2**63), 2**63 - 1


@dataclass(frozen=True)
class Param:
    """One ROS parameter.

    Attributes:
        default: the value when none is given (its type is the parameter's type).
        description: what it sets, for ``ros2 param describe``.
        low, high: the allowed range (inclusive; ``None`` = unbounded); declared as the
            descriptor's ``FloatingPointRange``/``IntegerRange``, which rclpy enforces.
        low_open: the value must be strictly above ``low`` (e.g. > 0), a bound a ROS range
            cannot state: checked here, at declaration and on every set.
        runtime: may change while the node runs (the node's ``apply`` takes it); otherwise
            a set is refused.
        config: the core config dataclass whose field the parameter sets (or ``None``).
        attr: that field's name.
    """

    default: ParamValue
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    runtime: bool = False
    config: type | None = None
    attr: str | None = None

    def __post_init__(self) -> None:
        if (self.low is not None or self.high is not None) and not _numeric(self.default):
            raise ValueError(f"Param: a range needs a numeric default, not {self.default!r}")
        if self.low_open and self.low is None:
            raise ValueError("Param: low_open needs a low bound")

    def refusal(self, name: str, value: ParamValue) -> str | None:
        """Why ``value`` is outside the range (``None`` if inside)."""
        if not _numeric(value):
            return None
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return f"{name} must be {self.range_text()}, got {value}"
        if self.high is not None and value > self.high:
            return f"{name} must be {self.range_text()}, got {value}"
        return None

    def range_text(self) -> str:
        """The range in words: ``> 0``, ``>= 1``, ``in [0.01, 1]``, ``in (0, 1]``."""
        if self.high is None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        if self.low is None:
            return f"<= {self.high:g}"
        return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"

    def descriptor(self, name: str, applied: str) -> ParameterDescriptor:
        """The ``ParameterDescriptor`` declared for ``name``."""
        kind = Parameter.Type.from_parameter_value(self.default)
        constraints = [] if self.low is None and self.high is None else [self.range_text()]
        constraints.append(
            f"changes at runtime apply {applied}" if self.runtime else "fixed at start-up"
        )
        out = ParameterDescriptor(
            name=name,
            type=kind.value,
            description=self.description,
            additional_constraints="; ".join(constraints),
        )
        if kind == Parameter.Type.INTEGER and (self.low is not None or self.high is not None):
            out.integer_range = [
                IntegerRange(
                    from_value=_INT_MIN if self.low is None else int(self.low),
                    to_value=_INT_MAX if self.high is None else int(self.high),
                    step=0,
                )
            ]
        elif kind == Parameter.Type.DOUBLE and (self.low is not None or self.high is not None):
            out.floating_point_range = [
                FloatingPointRange(
                    from_value=-math.inf if self.low is None else float(self.low),
                    to_value=math.inf if self.high is None else float(self.high),
                    step=0.0,
                )
            ]
        return out


def _numeric(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def from_field(
    config: type,
    attr: str,
    *,
    default: ParamValue | None = None,
    description: str | None = None,
    note: str = "",
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    runtime: bool = False,
) -> Param:
    """A parameter that sets ``config.attr``: default and description from the dataclass.

    ``default`` / ``description`` replace the dataclass's where the node's differ (e.g. a
    shorter budget for the replanner); ``note`` is appended to the description.
    """
    try:
        if default is None:
            value = field_default(config, attr)
            default = list(value) if isinstance(value, tuple) else value
        if description is None:
            description = field_help(config, attr)
    except ValueError as exc:
        raise ValueError(f"from_field: {exc}") from None
    if note:
        description = f"{description} {note}"
    return Param(default, description, low, high, low_open, runtime, config, attr)


def _plain(value: object) -> ParamValue:
    """rclpy's value with arrays as lists."""
    if isinstance(value, array.array | tuple):
        return list(value)
    return value


def declare(
    node: Node,
    table: Mapping[str, Param],
    apply: Apply | None = None,
    applied: str = "when set",
) -> dict[str, ParamValue]:
    """Declare every parameter of ``table`` on ``node`` and return their values.

    Raises rclpy's ``InvalidParameterValueException`` for a value outside its range. Then
    installs the set-parameters callback: it refuses changes to parameters that are not
    ``runtime`` (with the reason) and values outside the range, and hands runtime changes
    to ``apply``, refusing them with its ``ValueError`` message. ``applied`` says when
    runtime changes take effect (``"from the next request"``), for the descriptors.
    """
    runtime = [name for name, p in table.items() if p.runtime]
    if runtime and apply is None:
        raise ValueError(f"declare: runtime parameters {runtime} need an apply function")
    values: dict[str, ParamValue] = {}
    for name, param in table.items():
        node.declare_parameter(name, param.default, param.descriptor(name, applied))
        values[name] = _plain(node.get_parameter(name).value)
        reason = param.refusal(name, values[name])
        if reason is not None:
            raise InvalidParameterValueException(name, values[name], reason)

    def on_set(parameters: list[Parameter]) -> SetParametersResult:
        ours = [p for p in parameters if p.name in table]
        fixed = [p.name for p in ours if not table[p.name].runtime]
        if fixed:
            return SetParametersResult(
                successful=False,
                reason=(
                    f"{', '.join(fixed)}: read only at start-up, a change would not take "
                    f"effect; restart {node.get_name()} with the new value"
                ),
            )
        changes = {p.name: _plain(p.value) for p in ours}
        for name, value in changes.items():
            reason = table[name].refusal(name, value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        if changes and apply is not None:
            try:
                apply(changes)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values


def field_values(config: type, values: ParamValues, table: Mapping[str, Param]) -> dict[str, Any]:
    """``config``'s field → value for the parameters in ``values`` that set its fields
    (lists become tuples where the field's default is a tuple)."""
    defaults = {f.name: f.default for f in dataclasses.fields(config)}
    out: dict[str, Any] = {}
    for name, value in values.items():
        param = table.get(name)
        if param is None or param.config is not config:
            continue
        tuple_field = isinstance(defaults.get(param.attr), tuple)
        out[param.attr] = tuple(value) if tuple_field and isinstance(value, list) else value
    return out


def build(config: type[T], values: ParamValues, table: Mapping[str, Param], **overrides: Any) -> T:
    """``config`` built from the parameters that set its fields, plus ``overrides``
    (``ValueError`` from its validation propagates)."""
    return config(**{**field_values(config, values, table), **overrides})
