"""docs/parameters.md is generated from the nodes' declarations; config/graph.yaml holds only deviations."""
import re
from pathlib import Path

import pytest

from bladevib_ros.graph import NODES
from bladevib_ros.io import param_docs
from bladevib_ros.io.param_docs import PAGE, Declared, node_declarations, render
from bladevib_ros.io.params import load_param_file
from bladevib_ros.paths import config_dir

ROS_OWN = {"use_sim_time", "start_type_description_service"}  # declared by rclpy's Node itself


def test_the_parameters_page_is_current():
    assert PAGE.read_text() == render(), "docs/parameters.md is stale: run python -m bladevib_ros.io.param_docs"


def test_check_fails_in_one_line_on_a_stale_page(tmp_path, monkeypatch, capsys):
    page = tmp_path / "parameters.md"
    page.write_text(render().replace("| `rate` | double | `1.0`", "| `rate` | double | `2.0`"))
    monkeypatch.setattr(param_docs, "PAGE", page)
    assert param_docs.main(["--check"]) == 1
    assert capsys.readouterr().err.count("\n") == 1
    assert param_docs.main([]) == 0 and param_docs.main(["--check"]) == 0
    assert page.read_text() == render()


@pytest.mark.parametrize("node", list(NODES))
def test_the_declarations_read_from_the_source_are_those_the_node_makes(node, ros_context, monkeypatch):
    """Each node constructed for real (rclpy), its declare_parameter calls recorded: the same names, types,
    defaults, descriptions and ranges, in the same order, as the page's source. The constructor is stopped
    where it builds its Diagnostics (after its declarations, before it opens files, sockets or bags)."""
    import importlib

    from rclpy.node import Node

    recorder, real = param_docs._RecordingNode(), Node.declare_parameter

    def declare_parameter(self, name, value=None, descriptor=None, ignore_override=False):
        if name not in ROS_OWN:
            recorder.declare_parameter(name, value, descriptor)
        return real(self, name, value, descriptor, ignore_override)

    class Stop(Exception):
        pass

    def stop(*args, **kwargs):
        raise Stop

    module = importlib.import_module(NODES[node])
    monkeypatch.setattr(Node, "declare_parameter", declare_parameter)
    monkeypatch.setattr(module, "Diagnostics", stop)
    from bladevib_ros.graph import node_class

    with pytest.raises(Exception):  # Stop, or a missing required file (points_file) once all is declared
        node_class(node)(context=ros_context)
    assert recorder.declared == node_declarations(NODES[node])
    assert recorder.declared and all(isinstance(d, Declared) and d.description for d in recorder.declared)


def deviation_problems(path) -> list[str]:
    """What in parameter file ``path`` is not a deliberate deviation: an undeclared name (rcl ignores it),
    a value equal to the declared default, an entry without its reason (a comment on its line)."""
    doc = load_param_file(path)
    defaults = {n: {d.name: d.default for d in node_declarations(m)} for n, m in NODES.items()}
    problems = []
    for key, section in doc.items():
        targets = list(NODES) if key == "/**" else [key.removeprefix("/**/")]
        for name, value in section["ros__parameters"].items():
            declaring = [t for t in targets if name in defaults.get(t, {})]
            if not declaring:
                problems.append(f"{key}: {name} is not a parameter of {', '.join(targets)}")
            elif any(value == defaults[t][name] and type(value) is type(defaults[t][name]) for t in declaring):
                problems.append(f"{key}: {name}: {value!r} is the default")
    problems += [f"no reason: {line.strip()}" for line in Path(path).read_text().splitlines()
                 if re.match(r"^\s{4}\w+:", line) and not re.search(r"#\s*\S", line)]
    return problems


def test_graph_yaml_holds_only_deliberate_deviations_each_with_its_reason():
    assert deviation_problems(config_dir() / "graph.yaml") == []
    assert len(load_param_file(config_dir() / "graph.yaml")) >= 1


def test_a_default_an_unknown_name_or_a_missing_reason_is_found(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**/bag_player:\n  ros__parameters:\n    rate: 1.0  # as the default\n    loop: true\n"
                    "    lopp: true  # typo\n    wait_timeout_s: 30.0  # slow start\n")
    assert deviation_problems(path) == ["/**/bag_player: rate: 1.0 is the default",
                                        "/**/bag_player: lopp is not a parameter of bag_player",
                                        "no reason: loop: true"]
