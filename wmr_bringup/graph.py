"""Start a set of nodes in this process (one executor) or as one child process each, and stop them.

A NodeSpec names the node class (in-process) and the module whose `main()` runs it (child process),
with its parameters and topic remappings. In a child process the parameters go through a `--params-file` written in the
ROS format, exactly as `ros2 run wmr <exe> --ros-args --params-file ...` would pass them; children are
stopped with SIGINT (rclpy shuts down cleanly, a recorder closes its bag) and killed only if they hang.
"""
from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter

from wmr_common.node_runtime import SimClockFeed

STOP_TIMEOUT_S = 15.0


@dataclass(frozen=True)
class NodeSpec:
    module: str                                   # e.g. 'wmr_sim_stub.sim_node' (has main())
    node_class: str                               # e.g. 'SimStubNode' (takes **node_kwargs)
    parameters: dict[str, Any] = field(default_factory=dict)
    remappings: dict[str, str] = field(default_factory=dict)   # e.g. {'odom': 'odometry/filtered'}

    @property
    def name(self) -> str:
        return self.module.rpartition('.')[2]

    def construct(self, context, namespace: str | None) -> Node:
        cls = getattr(importlib.import_module(self.module), self.node_class)
        overrides = [Parameter(name, value=value) for name, value in self.parameters.items()]
        cli_args = ['--ros-args', *(a for old, new in self.remappings.items() for a in ('-r', f'{old}:={new}'))] \
            if self.remappings else None
        return cls(context=context, namespace=namespace, parameter_overrides=overrides, cli_args=cli_args)


class InProcessGraph:
    """Every node on the caller's executor, the use_sim_time ones on one `/clock` subscription (SimClockFeed)."""

    def __init__(self, specs: list[NodeSpec], executor, namespace: str | None = None) -> None:
        self.executor, self.namespace = executor, namespace
        self.nodes: list[Node] = []
        self.clock_feed = SimClockFeed()
        for spec in specs:
            self.start(spec)

    def start(self, spec: NodeSpec) -> None:
        """Add one more node (an invalid parameter raises ValueError and stops the others)."""
        try:
            node = spec.construct(self.executor.context, self.namespace)
        except Exception:
            self.stop()
            raise
        self.nodes.append(node)
        self.clock_feed.adopt(node)
        self.executor.add_node(node)

    def alive(self) -> list[str]:
        return [node.get_name() for node in self.nodes]

    def node(self, name: str):
        """The graph's node of that name, None when it has none."""
        return next((node for node in self.nodes if node.get_name() == name), None)

    def halt(self, name: str) -> None:
        """Take the node of that name off the executor: no more callbacks (a simulator stops stepping);
        stop() still destroys it."""
        for node in self.nodes:
            if node.get_name() == name and node in self.executor.get_nodes():
                self.executor.remove_node(node)

    def stop(self) -> None:
        """Destroy the nodes in reverse order of creation (a recorder closes its bag on destroy)."""
        for node in reversed(self.nodes):
            if node in self.executor.get_nodes():
                self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()


class ProcessGraph:
    """Each node in its own child process (`python -m <module> --ros-args --params-file ...`)."""

    def __init__(self, specs: list[NodeSpec], namespace: str | None = None, log_dir: Path | None = None,
                 domain_id: int | None = None) -> None:
        self.namespace, self.log_dir = namespace, log_dir
        self.env = dict(os.environ, **({'ROS_DOMAIN_ID': str(domain_id)} if domain_id is not None else {}))
        self._params_dir = tempfile.TemporaryDirectory(prefix='wmr-graph-')
        self.children: list[tuple[NodeSpec, subprocess.Popen]] = []
        self._logs = []
        for spec in specs:
            self.start(spec)

    def start(self, spec: NodeSpec) -> None:
        """Start one more child process (its output goes to <log_dir>/<module>.log when log_dir is set)."""
        params_file = Path(self._params_dir.name) / f'{spec.name}.yaml'
        params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': spec.parameters}}))
        command = [sys.executable, '-m', spec.module, '--ros-args', '--params-file', str(params_file)]
        if self.namespace:
            command += ['-r', f'__ns:={self.namespace}']
        for old, new in spec.remappings.items():
            command += ['-r', f'{old}:={new}']
        log = open(self.log_dir / f'{spec.name}.log', 'w') if self.log_dir else subprocess.DEVNULL
        self._logs.append(log)
        self.children.append((spec, subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                                     env=self.env)))

    def alive(self) -> list[str]:
        return [spec.name for spec, child in self.children if child.poll() is None]

    def failed(self) -> list[tuple[str, int]]:
        """Children that have exited, with their exit codes."""
        return [(spec.name, child.returncode) for spec, child in self.children if child.poll() is not None]

    def stop(self) -> None:
        for _, child in reversed(self.children):
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
        for _, child in self.children:
            try:
                child.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
        for log in self._logs:
            if log is not subprocess.DEVNULL:
                log.close()
        self._params_dir.cleanup()
