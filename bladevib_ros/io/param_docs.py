"""docs/parameters.md from the nodes' own parameter declarations, read without starting ROS.

Every node declares its parameters at the start of its constructor (``nodes.common.declare``
and ``declare_settings``: the core's settings tables, which ``bladevib analyze`` reads too); each
node is constructed up to its first publisher and its declarations recorded, so name, default,
description and range are the node's own and nothing is copied. ``python -m bladevib_ros.io.param_docs`` rewrites the page
(``--check``: exit 1 if it is stale, as test/test_parameters_doc.py checks).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from bladevib_ros.errors import InputError
from bladevib_ros.io.params import load_param_file, node_params
from bladevib_ros.paths import config_dir

PAGE = Path(__file__).resolve().parents[2] / "docs" / "parameters.md"


class ParamDocsError(InputError):
    """A declaration that cannot be read without running the node."""


@dataclass(frozen=True)
class Declared:
    name: str
    type_name: str  # the ROS parameter type, as `ros2 param describe` names it
    default: object  # None: declared by type only (unset)
    description: str
    range: tuple[float, float] | None


ROS_OWN = {"use_sim_time", "start_type_description_service"}  # declared by rclpy's Node itself


def declared(name: str, value, descriptor) -> Declared:
    """One ``declare_parameter(name, value, descriptor)`` call as a row of the page."""
    from rclpy.parameter import Parameter

    by_type = isinstance(value, Parameter.Type)
    ros_type = value if by_type else Parameter.Type.from_parameter_value(value)
    ranges = [*descriptor.integer_range, *descriptor.floating_point_range]
    return Declared(name, ros_type.name.lower().replace("_array", "[]"), None if by_type else value,
                    descriptor.description, (ranges[0].from_value, ranges[0].to_value) if ranges else None)


class _Declared(Exception):
    """Raised at a node's first publisher: every node declares all its parameters before it publishes."""


def node_declarations(node: str) -> list[Declared]:
    """The parameters node ``node`` declares, in order: the node class is constructed for real under a
    private rclpy context and stopped at its first publisher (its Diagnostics) or at a missing required
    file, after its declarations and before it opens files, sockets or bags."""
    import rclpy
    from rclpy.context import Context

    from bladevib_ros.graph import node_class

    rows: list[Declared] = []

    class Recording(node_class(node)):
        def declare_parameter(self, name, value=None, descriptor=None, ignore_override=False):
            if name not in ROS_OWN:
                rows.append(declared(name, value, descriptor))
            return super().declare_parameter(name, value, descriptor, ignore_override)

        def create_publisher(self, *args, **kwargs):
            if rows:
                raise _Declared
            return super().create_publisher(*args, **kwargs)

    context = Context()
    rclpy.init(context=context)
    try:
        Recording(context=context)
    except (_Declared, InputError):  # InputError: a required file (points_file), checked after the declarations
        pass
    finally:
        rclpy.try_shutdown(context=context)
    if not rows:
        raise ParamDocsError(f"node {node} declared no parameter before publishing")
    return rows


def _value(v) -> str:
    if v is None:
        return "(unset)"
    if isinstance(v, bool):
        return str(v).lower()
    return '""' if v == "" else str(v)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def node_section(node: str, declared: list[Declared], shipped: dict) -> list[str]:
    lines = [f"## {node}", "", "| name | type | default | range | config/graph.yaml | description |",
             "|---|---|---|---|---|---|"]
    for d in declared:
        rng = f"{_value(d.range[0])} … {_value(d.range[1])}" if d.range else ""
        ship = f"`{_value(shipped[d.name])}`" if d.name in shipped else ""
        lines.append(f"| `{d.name}` | {d.type_name} | `{_value(d.default)}` | {rng} | {ship} | {_cell(d.description)} |")
    return lines + [""]


def render(params_file: Path | None = None) -> str:
    """The page: one table per node of :data:`bladevib_ros.graph.NODES`."""
    from bladevib_ros.graph import NODES

    doc = load_param_file(params_file or config_dir() / "graph.yaml")
    lines = ["# Parameters", "",
             "Generated from the nodes' declarations by `python -m bladevib_ros.io.param_docs`; do not edit "
             "(test/test_parameters_doc.py fails when it is stale). `ros2 param describe <node> <name>` gives the "
             "same. The tracker's, drift compensator's and modal identifier's algorithm settings are the core's "
             "(`core/tracker_params.py`, `core/drift/params.py`, `core/modal.py`): `bladevib analyze` reads them "
             "from the same parameter file.", "",
             "The defaults are the product. `config/graph.yaml` (read by `bladevib graph` and `bladevib analyze`) "
             "sets only the deliberate deviations, shown in their column, each with its reason in the file. "
             "`bladevib graph` also sets the bag player's `wait_for_subscribers`, `telemetry_lead_s` and "
             "`lockstep_ahead` from the nodes it starts (docs/graph.md). Every node also has rclpy's own "
             "`use_sim_time` and `start_type_description_service`.", ""]
    for node in NODES:
        lines += node_section(node, node_declarations(node), node_params(doc, node))
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bladevib_ros.io.param_docs", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help=f"exit 1 if {PAGE.name} differs from the declarations")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if not PAGE.is_file() or PAGE.read_text() != text:
            print(f"param_docs: error: {PAGE} is stale: run python -m bladevib_ros.io.param_docs", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
