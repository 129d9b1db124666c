"""Declare ROS parameters from one table of (name, default, description, range)."""

from dataclasses import dataclass
from typing import Any, Optional

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter: its default (or type when it has none) and documentation."""

    name: str
    default: Any
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    read_only: bool = False
    choices: tuple = ()

    def descriptor(self) -> ParameterDescriptor:
        """Build the descriptor shown by `ros2 param describe`."""
        text = self.description
        if self.choices:
            text += ' One of: ' + ', '.join(self.choices) + '.'
        descriptor = ParameterDescriptor(name=self.name, description=text,
                                         read_only=self.read_only)
        if self.low is not None and not isinstance(self.default, bool):
            if isinstance(self.default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(self.low),
                                                         to_value=int(self.high), step=0)]
            elif isinstance(self.default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low), to_value=float(self.high), step=0.0)]
        return descriptor


def declare(node: Node, specs: tuple) -> dict:
    """Declare every spec on the node and return {name: value} (empty arrays for unset ones)."""
    values = {}
    for spec in specs:
        if isinstance(spec.default, Parameter.Type):
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
            try:
                values[spec.name] = list(node.get_parameter(spec.name).value)
            except ParameterUninitializedException:
                values[spec.name] = []
        else:
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
            values[spec.name] = node.get_parameter(spec.name).value
        if spec.choices and values[spec.name] not in spec.choices:
            raise ValueError(f"parameter {spec.name} = '{values[spec.name]}' is not one of "
                             + ', '.join(spec.choices))
    return values
