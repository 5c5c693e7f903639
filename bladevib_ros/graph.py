"""The live node graph without ``ros2 launch``: one process, or one process per node.

One process (default, :class:`InProcessGraph`): every node in a private rclpy ``Context``
on one ``SingleThreadedExecutor`` (docs/graph.md says why). Several processes
(``processes=True``, :class:`ProcessGraph`): one per node over Fast DDS shared memory
(``config/fastdds_shm.xml``), restarted when it dies. Parameters come from one standard
ROS 2 parameter file (``/**:`` or ``/**/<node>:`` keys); the graph stops on request
(signal, duration) or when the bag player has finished (:func:`run_graph`).
"""
from __future__ import annotations

import importlib
import importlib.util
import inspect
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from bladevib_ros.errors import InputError
from bladevib_ros.io.params import ParamsError, load_param_file, node_params
from bladevib_ros.paths import config_dir

NODES = {name: f"bladevib_ros.nodes.{name}" for name in (
    "bag_player", "undistort", "tracker", "mavlink_bridge", "drift_compensator", "modal_identifier", "bag_recorder",
    "overlay", "console")}
# The replay pipeline; mavlink_bridge (live autopilot) and bag_recorder are opt-in with --nodes.
DEFAULT_NODES = ("bag_player", "undistort", "tracker", "drift_compensator", "modal_identifier")
POINTS_NODES = ("tracker", "drift_compensator", "modal_identifier", "overlay", "console")  # nodes with a points_file parameter
# The pipeline's links between nodes (the topics the bag player does not publish itself):
# what each node publishes and which of those it subscribes to. Before the first image the
# player waits until each publisher has matched the started subscribers (wait_for_subscribers).
LINK_OUTPUTS = {"undistort": ("camera/image_rect",), "tracker": ("tracks",),
                "drift_compensator": ("displacement", "drift"), "modal_identifier": ("modes", "modes/json")}
LINK_INPUTS = {"tracker": ("camera/image_rect",), "drift_compensator": ("tracks",), "modal_identifier": ("displacement",)}
SHM_PROFILE = "fastdds_shm.xml"
MESSAGE_KEYS = ("messages", "frames_out", "frames", "samples", "images", "processed", "published", "received", "frames_in")
POLL_S = 0.05
DRAIN_S = 0.3  # after a stop request, before the nodes are closed (processes: after they stopped, for their last reports)
STOP_GRACE_S = 1.5  # per process, after SIGTERM, before SIGKILL; the whole stop stays within 2 s
DEFAULT_RESPAWN = 3  # restarts per node process before a dying node ends the graph
EXIT_BAD_INPUT = 2  # a node's exit status for bad parameters/files (nodes/entry.py): never restarted


class GraphError(InputError):
    """A graph that cannot be started as asked (unknown node, bad parameter file, node start-up failure)."""


@dataclass
class NodeHealth:
    name: str
    alive: bool = True
    messages: int = 0
    drops: int = 0
    exit_code: int | None = None  # processes only
    error: str = ""
    restarts: int = 0  # processes only: times the node process was started again after dying

    def describe(self) -> str:
        state = "alive" if self.alive else f"exited {self.exit_code}" if self.exit_code is not None else "dead"
        text = f"{self.name}: {state}, {self.messages} msgs, {self.drops} drops"
        if self.restarts:
            text += f", {self.restarts} restart{'s' if self.restarts > 1 else ''}"
        return f"{text} ({self.error})" if self.error else text


@dataclass
class GraphResult:
    reason: str  # "finished" (player done), "signal", "duration" or "node died"
    elapsed_s: float
    nodes: list[NodeHealth] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        return 1 if self.reason == "node died" else 0

    def summary(self) -> str:
        """The one-line health summary."""
        return f"graph: {self.reason} after {self.elapsed_s:.1f} s | " + " | ".join(n.describe() for n in self.nodes)


@dataclass
class GraphSpec:
    """What to start: node names, one parameter file, per-node overrides (e.g. the player's bag)."""

    params_file: Path
    nodes: tuple[str, ...] = DEFAULT_NODES
    overrides: dict[str, dict[str, object]] = field(default_factory=dict)
    processes: bool = False
    duration_s: float | None = None
    respawn: int = DEFAULT_RESPAWN  # processes only: restarts per node after an unexpected exit (0 = none)

    def __post_init__(self):
        self.params_file = Path(self.params_file)
        unknown = [n for n in self.nodes if n not in NODES]
        if unknown:
            raise GraphError(f"unknown node {unknown[0]!r}; known nodes: {', '.join(NODES)}")
        missing = [n for n in self.nodes if importlib.util.find_spec(NODES[n]) is None]
        if missing:
            raise GraphError(f"node {missing[0]!r} is not installed ({NODES[missing[0]]} not found)")
        stray = [n for n in self.overrides if n not in self.nodes]
        if stray:
            raise GraphError(f"parameters given for {stray[0]!r}, which is not among the nodes started")
        if self.respawn < 0:
            raise GraphError(f"respawn must be 0 or more restarts, not {self.respawn}")
        check_params_file(self.params_file)

    def node_overrides(self, name: str) -> dict[str, object]:
        """The parameters given for node ``name``; the player's ``wait_for_subscribers`` is filled
        with the pipeline's links (:func:`pipeline_subscribers`), its ``telemetry_lead_s`` with
        the drift compensator's (:func:`telemetry_lead_s`) and its ``lockstep_ahead`` with the
        compensator's ``smoothing_lag_frames`` (it answers that many images late) unless given."""
        out = dict(self.overrides.get(name, {}))
        if name == "bag_player" and "wait_for_subscribers" not in out and (links := pipeline_subscribers(self)):
            out["wait_for_subscribers"] = links
        if name == "bag_player" and "telemetry_lead_s" not in out:
            out["telemetry_lead_s"] = telemetry_lead_s(self)
        if name == "bag_player" and "lockstep_ahead" not in out and "drift_compensator" in self.nodes:
            out["lockstep_ahead"] = drift_setting(self, "smoothing_lag_frames")
        return out

    def parameter(self, node: str, key: str, default=None):
        """A node's parameter as this graph sets it: the override, else the parameter file's
        (rcl's matching, :func:`~bladevib_ros.io.params.node_params`), else ``default``."""
        if key in self.overrides.get(node, {}):
            return self.overrides[node][key]
        return node_params(load_param_file(self.params_file), node).get(key, default)


def pipeline_subscribers(spec: GraphSpec) -> list[str]:
    """``"<topic>:<n>"`` for every topic that a started node publishes and ``n`` other started nodes
    subscribe to (``LINK_OUTPUTS``/``LINK_INPUTS``; a bag_recorder to those of its ``topics``, all when
    unset): the matched subscriptions each publisher must report before the first image, or that
    image's messages are lost on the way (the nodes run in the root namespace: absolute names)."""
    produced = [t for n in spec.nodes for t in LINK_OUTPUTS.get(n, ())]
    consumers = {t: sum(t in LINK_INPUTS.get(n, ()) for n in spec.nodes) for t in produced}
    if "bag_recorder" in spec.nodes:
        wanted = spec.parameter("bag_recorder", "topics") or []
        for t in produced:
            consumers[t] += not wanted or f"/{t}" in wanted
    return [f"/{t}:{n}" for t, n in consumers.items() if n]


def telemetry_lead_s(spec: GraphSpec) -> float:
    """The drift compensator's telemetry look-ahead as this graph sets it: the one value that the
    lockstep player's telemetry lead, the node's wait and ``bladevib analyze`` share."""
    return drift_setting(spec, "telemetry_lead_s")


def drift_setting(spec: GraphSpec, name: str):
    """A drift compensator setting as this graph sets it (override, parameter file, else the core
    default), type and range checked as the node does."""
    from bladevib_ros.core.drift import DriftParams, drift_params

    return getattr(drift_params({name: spec.parameter("drift_compensator", name, getattr(DriftParams(), name))}), name)


def check_params_file(path: Path) -> None:
    """Fail early, with one line, on a parameter file that rcl would reject with a long trace."""
    try:
        doc = load_param_file(path)
    except ParamsError as exc:
        raise GraphError(str(exc)) from None
    if not doc:  # an empty file configures no node: certainly not what was meant
        raise GraphError(f"{path}: not a ROS 2 parameter file: no `/**/<node>: {{ros__parameters: ...}}` section")


def node_class(name: str):
    """The rclpy Node subclass that the module of node ``name`` defines."""
    from rclpy.node import Node

    module = importlib.import_module(NODES[name])
    classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if issubclass(c, Node) and c is not Node and c.__module__ == module.__name__]
    if len(classes) != 1:
        raise GraphError(f"{module.__name__} defines {len(classes)} Node classes, expected one")
    return classes[0]


def shm_profile() -> Path:
    return config_dir() / SHM_PROFILE


def counters_ints(counters: dict[str, int | str]) -> dict[str, int]:
    """The integer entries of a node's diagnostics values (its counters)."""
    return {k: int(v) for k, v in counters.items() if str(v).lstrip("-").isdigit()}


def counters_health(name: str, counters: dict[str, int | str]) -> NodeHealth:
    """Messages and drops from a node's diagnostics counters (keys differ a little between nodes)."""
    values = counters_ints(counters)
    messages = next((values[k] for k in MESSAGE_KEYS if k in values), 0)
    drops = sum(v for k, v in values.items() if "drop" in k)
    return NodeHealth(name, messages=messages, drops=drops)


def _dying_node(exc: BaseException, nodes: dict):
    """Name of the node whose callback raised ``exc`` (the innermost ``self`` that is one of ours)."""
    by_id = {id(node): name for name, node in nodes.items()}
    tb, found = exc.__traceback__, None
    while tb is not None:
        owner = tb.tb_frame.f_locals.get("self")
        if id(owner) in by_id:
            found = by_id[id(owner)]
        tb = tb.tb_next
    return found


def _one_line(exc: BaseException) -> str:
    return (str(exc).splitlines() or [type(exc).__name__])[0]


class InProcessGraph:
    """All nodes in one process on one SingleThreadedExecutor with a private Context.

    A node that dies makes the graph stop and report failure.
    """

    def __init__(self, spec: GraphSpec):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        from bladevib_ros.nodes.common import align_periodic_timers

        self.spec = spec
        self.context = Context()
        rclpy.init(args=[], context=self.context)
        self.nodes: dict[str, object] = {}
        self.dead: dict[str, str] = {}
        try:
            for name in spec.nodes:
                overrides = [Parameter(k, value=v) for k, v in spec.node_overrides(name).items()]
                try:
                    self.nodes[name] = node_class(name)(
                        context=self.context, cli_args=["--ros-args", "--params-file", str(spec.params_file)],
                        parameter_overrides=overrides)
                except InputError as exc:
                    text = str(exc)
                    raise GraphError(text if text.startswith(f"{name}:") else f"{name}: {text}") from None
                except Exception as exc:  # a node that cannot start is a bad configuration, said in one line
                    raise GraphError(f"{name} failed to start: {type(exc).__name__}: {_one_line(exc)}") from None
            self.executor = SingleThreadedExecutor(context=self.context)
            for node in self.nodes.values():
                self.executor.add_node(node)
            align_periodic_timers(self.nodes.values())
        except BaseException:
            self._teardown()
            raise

    def run(self, stop: threading.Event) -> GraphResult:
        from rclpy.executors import ExternalShutdownException

        start = time.monotonic()
        deadline = start + self.spec.duration_s if self.spec.duration_s else None
        reason = None
        try:
            while reason is None:
                if stop.is_set():
                    reason = "signal"
                elif deadline is not None and time.monotonic() >= deadline:
                    reason = "duration"
                elif not self.context.ok():
                    reason = "finished"  # the bag player's exit_on_end shut the context down
                else:
                    try:
                        self.executor.spin_once(timeout_sec=POLL_S)
                    except ExternalShutdownException:
                        continue
                    except Exception as exc:  # a callback raised: that node is dead
                        name = self._bury(exc)
                        print(f"graph: {name} died: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
                        reason = "node died"
            elapsed = time.monotonic() - start
            self._drain()
            return GraphResult(reason, elapsed, self.health())
        finally:
            self._teardown()

    def _drain(self) -> None:
        """Let the surviving nodes take what is already in their queues (a recorder writes it)."""
        end = time.monotonic() + DRAIN_S
        while self.context.ok() and time.monotonic() < end:
            try:
                self.executor.spin_once(timeout_sec=POLL_S)
            except Exception as exc:  # a second death while draining: note it, keep draining the others
                self._bury(exc)

    def _bury(self, exc: BaseException) -> str:
        """Record a node's death and take it out of the executor (its callbacks must not run again)."""
        name = _dying_node(exc, self.nodes) or "unknown node"
        self.dead.setdefault(name, _one_line(exc))
        if name in self.nodes:
            self.executor.remove_node(self.nodes[name])
        return name

    def health(self) -> list[NodeHealth]:
        from bladevib_ros.nodes.common import node_diagnostics

        out = []
        for name, node in self.nodes.items():
            diag = node_diagnostics(node)
            health = counters_health(name, diag.counters if diag else {})
            if name in self.dead:
                health.alive, health.error = False, self.dead[name]
            out.append(health)
        return out

    def _teardown(self) -> None:
        import rclpy

        for node in self.nodes.values():
            close = getattr(node, "close", None)
            if close is not None:
                close()  # the recorder finishes its bag here
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class ProcessGraph:
    """One process per node, over Fast DDS shared memory, watched through /diagnostics.

    Each node runs as ``python -c 'from bladevib_ros.nodes.<name> import main; main()'
    --ros-args --params-file ...`` with the environment copied (the ROS wheels re-exec Python
    with ``LD_LIBRARY_PATH``; an emptied environment breaks ``import rclpy``) and
    ``FASTRTPS_DEFAULT_PROFILES_FILE`` pointing at ``config/fastdds_shm.xml`` (with Fast DDS'
    default transports 720p images between processes are lost). A node process that dies
    unexpectedly (a signal, a crash) is started again, up to ``respawn`` times per node
    (counted in the health summary), while the others carry on and take up the new process's
    topics over DDS. A node that exits with status 2 (bad parameters or files: it would fail
    again) or has used up its restarts stops the graph as a failure.
    """

    def __init__(self, spec: GraphSpec):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from bladevib_ros.nodes.common import SENSOR_QOS

        self.spec = spec
        # The monitor uses the profile too: its long initial announcements let it find nodes that
        # start a second later (Fast DDS reads the file once, at a process's first participant).
        os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(shm_profile()))
        self.env = dict(os.environ)
        self.counters: dict[str, dict[str, str]] = {}
        self.carried: dict[str, dict[str, int]] = {name: {} for name in spec.nodes}  # counters of dead processes
        self.restarts = dict.fromkeys(spec.nodes, 0)
        self.procs = {name: subprocess.Popen(self.command(name), env=self.env) for name in spec.nodes}
        self.context = Context()
        rclpy.init(args=[], context=self.context)
        self.monitor = Node("graph_monitor", context=self.context)
        self.monitor.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, SENSOR_QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.monitor)

    def command(self, name: str) -> list[str]:
        code = f"import sys; from {NODES[name]} import main; sys.exit(main())"
        cmd = [sys.executable, "-c", code, "--ros-args", "--params-file", str(self.spec.params_file)]
        # The player exits only once this monitor hears its last report (discovery across processes can take seconds).
        overrides = {**({"diagnostics_listeners": 1} if name == "bag_player" else {}), **self.spec.node_overrides(name)}
        for key, value in overrides.items():
            cmd += ["-p", f"{key}:={value if isinstance(value, str) else json.dumps(value)}"]
        return cmd

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name in self.procs:
                self.counters[status.name] = {kv.key: kv.value for kv in status.values}

    def run(self, stop: threading.Event) -> GraphResult:
        import rclpy

        start = time.monotonic()
        deadline = start + self.spec.duration_s if self.spec.duration_s else None
        reason, exits = None, {}
        try:
            while reason is None:
                self.executor.spin_once(timeout_sec=POLL_S)
                exits = {n: p.poll() for n, p in self.procs.items() if p.poll() is not None}
                exits = {n: code for n, code in exits.items() if not self._respawned(n, code)}
                if any(code != 0 for code in exits.values()):
                    reason = "node died"
                elif exits.get("bag_player") == 0:
                    reason = "finished"
                elif exits:
                    reason = "node died"  # any other node must not end by itself
                elif stop.is_set():
                    reason = "signal"
                elif deadline is not None and time.monotonic() >= deadline:
                    reason = "duration"
            elapsed = time.monotonic() - start
            self._stop_all()
            # each node's last report, published as it stopped (nodes.entry), holds its final counters
            end = time.monotonic() + DRAIN_S
            while time.monotonic() < end:
                self.executor.spin_once(timeout_sec=POLL_S)
            return GraphResult(reason, elapsed, self.health(exits))
        finally:
            self._stop_all()
            self.monitor.destroy_node()
            rclpy.try_shutdown(context=self.context)

    def _respawned(self, name: str, code: int) -> bool:
        """Start a node process that died unexpectedly again, if it has restarts left."""
        expected = code == EXIT_BAD_INPUT or (name == "bag_player" and code == 0)
        if expected or self.restarts[name] >= self.spec.respawn:
            return False
        self.restarts[name] += 1
        last = counters_ints(self.counters.pop(name, {}))  # the new process counts from 0 again
        self.carried[name] = {k: self.carried[name].get(k, 0) + last.get(k, 0) for k in {*self.carried[name], *last}}
        print(f"graph: {name} exited {code}; restarting it ({self.restarts[name]}/{self.spec.respawn})",
              file=sys.stderr, flush=True)
        self.procs[name] = subprocess.Popen(self.command(name), env=self.env)
        return True

    def health(self, exits_before_stop: dict[str, int]) -> list[NodeHealth]:
        out = []
        for name, proc in self.procs.items():
            now = counters_ints(self.counters.get(name, {}))
            total = {k: self.carried[name].get(k, 0) + now.get(k, 0) for k in {*self.carried[name], *now}}
            health = counters_health(name, total)
            health.restarts = self.restarts[name]
            if name in exits_before_stop:
                health.alive, health.exit_code = False, exits_before_stop[name]
            out.append(health)
        return out

    def _stop_all(self) -> None:
        running = [p for p in self.procs.values() if p.poll() is None]
        for proc in running:
            proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for proc in running:
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def run_graph(spec: GraphSpec, stop: threading.Event | None = None) -> GraphResult:
    """Start the graph, run it until stopped / finished / a node dies, stop it, report health."""
    graph = (ProcessGraph if spec.processes else InProcessGraph)(spec)
    return graph.run(stop if stop is not None else threading.Event())
