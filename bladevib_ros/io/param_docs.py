"""docs/parameters.md from the nodes' own parameter declarations, read without starting ROS.

Every node declares its parameters in its constructor through ``nodes.common.declare`` and
``declare_settings`` (the core's settings tables, which ``bladevib analyze`` reads too). Each
such call is found in the node module's source and evaluated in that module against a node
stand-in that records what it is asked to declare: name, default, description, range are the
node's, nothing is copied. ``python -m bladevib_ros.io.param_docs`` rewrites the page
(``--check``: exit 1 if it is stale, as test/test_parameters_doc.py checks).
"""
from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from bladevib_ros.errors import InputError
from bladevib_ros.io.params import load_param_file, node_params
from bladevib_ros.paths import config_dir

DECLARING = ("declare", "declare_settings")  # nodes/common.py: the only ways a node declares a parameter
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


class _RecordingNode:
    """What ``nodes.common.declare`` uses of a Node, recording each declaration."""

    def __init__(self):
        self.declared: list[Declared] = []

    def declare_parameter(self, name, value, descriptor):
        from rclpy.parameter import Parameter

        by_type = isinstance(value, Parameter.Type)
        ros_type = value if by_type else Parameter.Type.from_parameter_value(value)
        ranges = [*descriptor.integer_range, *descriptor.floating_point_range]
        self.declared.append(Declared(name, ros_type.name.lower().replace("_array", "[]"), None if by_type else value,
                                      descriptor.description,
                                      (ranges[0].from_value, ranges[0].to_value) if ranges else None))
        return SimpleNamespace(value=None if by_type else value)


def node_declarations(module_name: str) -> list[Declared]:
    """The parameters the node in ``module_name`` declares, in the order it declares them."""
    path = Path(importlib.util.find_spec(module_name).origin)
    tree = ast.parse(path.read_text(), str(path))
    calls = sorted((c for c in ast.walk(tree) if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)
                    and c.func.id in DECLARING), key=lambda c: (c.lineno, c.col_offset))
    namespace = vars(importlib.import_module(module_name))
    node = _RecordingNode()
    for call in calls:
        try:
            eval(compile(ast.Expression(call), str(path), "eval"), {**namespace, "self": node})
        except NameError as exc:  # a local of the constructor: the declaration is not readable from the module
            raise ParamDocsError(f"{path.name}:{call.lineno}: declaration uses {exc.name!r}, "
                                 "not a module-level name") from None
    return node.declared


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
    for node, module in NODES.items():
        lines += node_section(node, node_declarations(module), node_params(doc, node))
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
