"""``urplanner_ros.params``: tables → declared parameters with ranges, typed values, and a
set-parameters callback that refuses start-up parameters and applies runtime ones.

Bare in-process nodes (no executor needed: ``set_parameters`` runs the callback directly;
the planner_server test goes through the parameter service).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: ROS 2 wheels missing")
pytest.importorskip("urplanner_ros.params", reason="urplanner_ros not importable")

from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.exceptions import InvalidParameterValueException  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from urplanner_core.config_fields import field_docs  # noqa: E402
from urplanner_core.execution.replanner import ReplannerConfig  # noqa: E402
from urplanner_core.planning.pipeline import PipelineConfig  # noqa: E402
from urplanner_ros import params  # noqa: E402
from urplanner_ros.params import Param, from_field  # noqa: E402


@dataclass(frozen=True)
class _Config:
    """A config for the tests.

    Attributes:
        gain: how much (1/s); must be
            positive.
        low, high: a band (m).
        names: which ones.
    """

    gain: float = 2.0
    low: float = 0.0
    high: float = 1.0
    names: tuple[str, ...] = ("a", "b")

    def __post_init__(self) -> None:
        if self.gain <= 0:
            raise ValueError("_Config: gain must be > 0")
        if self.low > self.high:
            raise ValueError("_Config: low must be <= high")


TABLE: dict[str, Param] = {
    "label": Param("x", "A start-up string."),
    "count": Param(3, "A start-up count.", low=1, high=10),
    "gain": from_field(_Config, "gain", low=0.0, low_open=True, runtime=True),
    "low": from_field(_Config, "low", runtime=True),
    "high": from_field(_Config, "high", runtime=True),
    "names": from_field(_Config, "names"),
}


@pytest.fixture(scope="module")
def context():
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()


class _Node:
    """A node declaring TABLE whose runtime changes rebuild a _Config."""

    def __init__(self, context, overrides=()):
        self.node = rclpy.create_node(
            "params_test", context=context, parameter_overrides=list(overrides)
        )
        try:
            self.values = params.declare(self.node, TABLE, self.apply, applied="at once")
        except Exception:
            self.node.destroy_node()
            raise
        self.config = params.build(_Config, self.values, TABLE)
        self.applied: list[dict] = []

    def apply(self, changes):
        fields = params.field_values(_Config, changes, TABLE)
        self.config = _Config(**{**self.config.__dict__, **fields})
        self.applied.append(changes)


@pytest.fixture
def node(context):
    made = _Node(context)
    yield made
    made.node.destroy_node()


def test_field_docs_read_the_attributes_section():
    docs = field_docs(_Config)
    assert docs == {
        "gain": "how much (1/s); must be positive.",
        "low": "a band (m).",
        "high": "a band (m).",
        "names": "which ones.",
    }
    pipeline = field_docs(PipelineConfig)
    assert pipeline["min_position_tolerance"] == pipeline["min_orientation_tolerance"]
    assert pipeline["sample_period"].startswith("spacing of the trajectory points (s).")
    assert "MoveIt's TOTG" in pipeline["sample_period"]  # continuation lines joined
    assert set(field_docs(ReplannerConfig)) == {
        "rate_hz",
        "state_timeout",
        "goal_position_tolerance",
        "goal_orientation_tolerance",
        "deviation_tolerance",
        "retry_period",
    }


def test_from_field_takes_default_and_description_from_the_dataclass():
    p = TABLE["names"]
    assert p.default == ["a", "b"] and p.description == "Which ones."
    assert (p.config, p.attr) == (_Config, "names")
    q = from_field(PipelineConfig, "timeout", default=2.0, note="Per re-plan.")
    assert q.default == 2.0
    assert q.description == "Default wall-clock budget of one request (s). Per re-plan."
    with pytest.raises(ValueError, match="no field 'nope'"):
        from_field(_Config, "nope")


def test_declared_values_types_and_descriptors(node):
    assert node.values == {
        "label": "x",
        "count": 3,
        "gain": 2.0,
        "low": 0.0,
        "high": 1.0,
        "names": ["a", "b"],
    }
    assert node.config == _Config()
    count = node.node.describe_parameter("count")
    assert count.type == ParameterType.PARAMETER_INTEGER
    assert (count.integer_range[0].from_value, count.integer_range[0].to_value) == (1, 10)
    assert count.description == "A start-up count."
    assert "fixed at start-up" in count.additional_constraints
    gain = node.node.describe_parameter("gain")
    assert gain.type == ParameterType.PARAMETER_DOUBLE
    assert gain.floating_point_range[0].from_value == 0.0
    assert gain.floating_point_range[0].to_value == float("inf")
    assert gain.additional_constraints == "> 0; changes at runtime apply at once"
    assert gain.description == "How much (1/s); must be positive."
    names = node.node.describe_parameter("names")
    assert names.type == ParameterType.PARAMETER_STRING_ARRAY and not names.integer_range


@pytest.mark.parametrize(
    "override, match",
    [
        (Parameter("count", value=11), "out of range"),  # rclpy's IntegerRange
        (Parameter("gain", value=-1.0), "out of range"),  # rclpy's FloatingPointRange
        (Parameter("gain", value=0.0), "gain must be > 0, got 0.0"),  # the open bound
    ],
)
def test_out_of_range_at_declaration_is_refused(context, override, match):
    with pytest.raises(InvalidParameterValueException, match=match):
        _Node(context, [override])


def test_start_up_parameters_are_refused_with_the_reason(node):
    (result,) = node.node.set_parameters([Parameter("label", value="y")])
    assert not result.successful
    assert "label: read only at start-up" in result.reason
    assert "restart params_test" in result.reason
    assert node.node.get_parameter("label").value == "x"
    # One start-up parameter refuses the whole atomic set, runtime ones included.
    result = node.node.set_parameters_atomically(
        [Parameter("gain", value=3.0), Parameter("count", value=4)]
    )
    assert not result.successful and result.reason.startswith("count:")
    assert node.config.gain == 2.0 and node.applied == []


def test_runtime_parameters_are_applied(node):
    (result,) = node.node.set_parameters([Parameter("gain", value=3.0)])
    assert result.successful, result.reason
    assert node.config.gain == 3.0 and node.applied == [{"gain": 3.0}]
    assert node.node.get_parameter("gain").value == 3.0
    result = node.node.set_parameters_atomically(
        [Parameter("low", value=2.0), Parameter("high", value=5.0)]
    )
    assert result.successful, result.reason
    assert (node.config.low, node.config.high) == (2.0, 5.0)


def test_runtime_values_outside_the_range_or_the_validation_are_refused(node):
    for value in (0.0, -2.0):
        (result,) = node.node.set_parameters([Parameter("gain", value=value)])
        assert not result.successful and "gain" in result.reason
    (result,) = node.node.set_parameters([Parameter("low", value=2.0)])  # above high = 1
    assert not result.successful and result.reason == "_Config: low must be <= high"
    assert node.config == _Config() and node.node.get_parameter("low").value == 0.0
    (result,) = node.node.set_parameters([Parameter("gain", value="fast")])
    assert not result.successful and "type" in result.reason


def test_runtime_parameters_need_an_apply(context):
    node = rclpy.create_node("params_test_no_apply", context=context)
    try:
        with pytest.raises(ValueError, match="need an apply function"):
            params.declare(node, TABLE)
    finally:
        node.destroy_node()
