"""Declare the ROS-free parameter tables on a node, with descriptors and ranges."""

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..parameters import ParameterSpec, resolve

_ARRAY_TYPES = {'integer': Parameter.Type.INTEGER_ARRAY, 'double': Parameter.Type.DOUBLE_ARRAY}


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """Build the descriptor shown by `ros2 param describe`."""
    result = ParameterDescriptor(name=spec.name, description=spec.documentation,
                                 read_only=spec.read_only)
    if spec.low is not None and isinstance(spec.default, int) and \
            not isinstance(spec.default, bool):
        result.integer_range = [IntegerRange(from_value=int(spec.low),
                                             to_value=int(spec.high), step=0)]
    elif spec.low is not None and isinstance(spec.default, float):
        result.floating_point_range = [FloatingPointRange(
            from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
    return result


def declare_all(node: Node, specs: tuple) -> None:
    """Declare every spec on the node with its descriptor (values are read later)."""
    for spec in specs:
        default = _ARRAY_TYPES[spec.array] if spec.is_array else spec.default
        node.declare_parameter(spec.name, default, descriptor(spec))


def read_parameters(node: Node, specs: tuple) -> dict:
    """Return the checked values of declared specs (unset arrays: []); ParameterError if bad."""
    given = {}
    for spec in specs:
        try:
            value = node.get_parameter(spec.name).value
        except ParameterUninitializedException:
            continue
        given[spec.name] = list(value) if spec.is_array else value
    return resolve(specs, given)


def declare(node: Node, specs: tuple) -> dict:
    """Declare every spec on the node; return the checked values (unset arrays: [])."""
    declare_all(node, specs)
    return read_parameters(node, specs)
