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
def test_every_declaration_of_a_node_is_on_its_page(node):
    """Each name the node's source passes to declare() is on the page, with a description; rclpy's own
    parameters are not."""
    import importlib.util

    source = Path(importlib.util.find_spec(NODES[node]).origin).read_text()
    # and the components it is built from (nodes/view.py declares the overlay's and the console's)
    for part in set(re.findall(r"from bladevib_ros\.nodes\.(\w+) import", source)) - {"common", "entry"}:
        source += Path(importlib.util.find_spec(f"bladevib_ros.nodes.{part}").origin).read_text()
    names = set(re.findall(r"declare\((?:self|node), \"(\w+)\"", source))
    rows = node_declarations(node)
    assert names and names <= {d.name for d in rows}
    assert all(isinstance(d, Declared) and d.description for d in rows)
    assert not ROS_OWN & {d.name for d in rows}


def test_the_shipped_smoothing_lag_is_the_declared_default():
    rows = {d.name: d for d in node_declarations("drift_compensator")}
    assert rows["smoothing_lag_frames"].default == 3


def deviation_problems(path) -> list[str]:
    """What in parameter file ``path`` is not a deliberate deviation: an undeclared name (rcl ignores it),
    a value equal to the declared default, an entry without its reason (a comment on its line)."""
    doc = load_param_file(path)
    defaults = {n: {d.name: d.default for d in node_declarations(n)} for n in NODES}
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
