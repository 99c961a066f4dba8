"""When a node is ready for the sample loop: the one rule every pip-rover node follows.

A node is **ready** once

1. each of its writers has matched every reader discovered on its topic (a reader that
   is discovered but not yet matched would miss the next message);
2. each node of its ``wait_for_nodes`` subscribes to one of its topics;
3. what its own work needs has come (``needs``: the path planner needs both wheel
   loops).

It says so on ``graph/ready`` (pip_rover_interfaces/NodeReady, transient local: at start,
whenever what it waits for changes, and once more when it becomes ready; readiness is
for the start, so a node that is ready stays so).  A graph that does not start can so
say who waits for what.  The **clock** is the one exception to waiting alone: a
lock-step sim also waits until every node of its ``wait_for_nodes`` says ready on
``graph/ready``, so that sample 0 finds the whole graph matched and every run is the
same.  The check is on the writer's side because that is the side that knows: a reader
can see a writer before the writer has matched it.

Which node waits for which in the mission's graph is stated once, in
:data:`pip_rover_sim.mission.WAIT_FOR`.
"""

from __future__ import annotations

import time
from typing import Callable, Iterable

from pip_rover_interfaces.msg import NodeReady
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from . import ros_util as ru
from .params import WAIT_FOR_NODES  # noqa: F401 - every node's, re-exported here

#: The topic every node says its readiness on.
TOPIC = 'graph/ready'
#: graph/ready as its readers take it: every writer's last message (one per node).
READER_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: How often a node that is not ready yet checks again (steady clock) ...
CHECK_PERIOD_S = 0.02
#: ... and how often at most it says in its log what it waits for.
SAY_PERIOD_S = 1.0


class Readiness:
    """The rule of the module docstring for ``node``.

    ``needs()`` lists what the node's own work still waits for (empty: nothing);
    ``others`` (the clock only) are the nodes that must also say ready on
    ``graph/ready``; ``on_ready`` is called once, when the node becomes ready.
    """

    def __init__(self, node: Node, wait_for: Iterable[str], *,
                 needs: Callable[[], list[str]] | None = None,
                 others: Iterable[str] = (), on_ready: Callable[[], None] | None = None) -> None:
        self.node = node
        self.wait_for = sorted(set(wait_for))
        self.needs = needs or (lambda: [])
        self.others = sorted(set(others))
        self.on_ready = on_ready
        self.ready = False
        self.waiting_for: list[str] = []
        self._said: set[str] = set()
        self._logged = -SAY_PERIOD_S
        self._pub = node.create_publisher(NodeReady, TOPIC, ru.LATCHED)
        if self.others:
            node.create_subscription(NodeReady, TOPIC, self._on_ready_msg, READER_QOS)
        self._timer = node.create_timer(CHECK_PERIOD_S, self.check, clock=ru.steady_clock())
        self._publish()

    def _on_ready_msg(self, msg: NodeReady) -> None:
        if msg.ready:
            self._said.add(msg.node)

    def missing(self) -> list[str]:
        """What the node still waits for, by the rule (empty: ready)."""
        node = self.node
        missing: list[str] = []
        readers: set[str] = set()
        for pub in node.publishers:
            infos = node.get_subscriptions_info_by_topic(pub.topic_name)
            readers |= {i.node_name for i in infos}
            if pub.get_subscription_count() < len(infos):
                missing.append(f'the readers of {pub.topic_name} to match')
        missing += [f'{n} to subscribe' for n in self.wait_for if n not in readers]
        missing += self.needs()
        missing += [f'{n} to say ready on {TOPIC}' for n in self.others if n not in self._said]
        return missing

    def check(self) -> bool:
        """Check the rule now (a timer does so until the node is ready); returns ``ready``."""
        if self.ready:
            return True
        missing = self.missing()
        now = time.monotonic()
        changed = missing != self.waiting_for
        if missing and changed and now - self._logged >= SAY_PERIOD_S:
            self._logged = now
            self.node.get_logger().info('waiting for ' + ', '.join(missing))
        self.waiting_for = missing
        if missing and changed:
            self._publish()
        if not missing:
            self.ready = True
            self._timer.cancel()
            self._publish()
            if self.on_ready is not None:
                self.on_ready()
        return self.ready

    def _publish(self) -> None:
        msg = NodeReady(node=self.node.get_name(), ready=self.ready,
                        waiting_for=list(self.waiting_for))
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)
