"""Who drives the wheels: one source of wheel references at a time.

``path_planner`` and ``twist_to_wheels`` both publish ``wheel/<side>/reference``.  A
reference names its source in ``header.frame_id``: the publishing node's fully
qualified name (empty for one typed by hand with ``ros2 topic pub``, which counts as a
source of its own).  A JointState has no frame of its own to lose, and the subscriber
cannot see who published a message (rmw's message info carries no publisher in
Jazzy), so the message says it.

The rule, in :class:`ReferenceSources`, is the same on both ends:

* **the controller** takes references from one source, the holder: the first heard,
  for as long as it keeps sending; a reference from any other is refused, counted and
  said once per source, until the holder has been silent for :data:`RELEASE_S`;
* **a source** that is disabled listens to the topic, and refuses to be enabled while
  another source has sent within :data:`RELEASE_S` (one line naming it: disable that
  one first).  A source disabled while driving brings the rover to rest, then goes
  silent, so the hand-over is: disable one, wait for it to stop, enable the other.

Times are the node's clock (sim time under a lock-step sim), in ns.  The core below
imports nothing of rclpy; :class:`SourceGuard` is the sources' adapter.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable

#: A holder silent this long (s) lets another source take the wheels.
RELEASE_S = 0.5


class ReferenceSources:
    """The sources heard on one reference topic, and which one holds it."""

    def __init__(self, release_s: float = RELEASE_S) -> None:
        self.release_ns = int(round(release_s * 1e9))
        self.last_heard: dict[str, int] = {}
        self.holder: str | None = None
        self.refused = 0                      # references refused from other sources
        self.rivals: set[str] = set()         # every source refused, once each

    def hear(self, source: str, now_ns: int) -> None:
        self.last_heard[source] = int(now_ns)

    def active(self, now_ns: int) -> list[str]:
        """The sources heard within the release time, in name order."""
        return sorted(s for s, t in self.last_heard.items() if now_ns - t < self.release_ns)

    def accept(self, source: str, now_ns: int) -> bool:
        """A reference from ``source``: True if it is taken (it holds, or takes, the topic)."""
        holder = self.holder
        if (holder is not None and source != holder
                and now_ns - self.last_heard[holder] < self.release_ns):
            self.hear(source, now_ns)
            self.refused += 1
            return False
        self.holder = source
        self.hear(source, now_ns)
        return True

    def new_rival(self, source: str) -> bool:
        """True the first time ``source`` is refused (to say it once)."""
        if source in self.rivals:
            return False
        self.rivals.add(source)
        return True

    def contested(self, now_ns: int) -> bool:
        """Whether a source other than the holder sent within the release time."""
        return any(s != self.holder for s in self.active(now_ns))


def describe(source: str) -> str:
    return source or 'a publisher without a name (typed by hand?)'


class SourceGuard:
    """A source node's side of the rule: while disabled it listens to its reference
    topics, and an ``enabled`` change to true is refused while another source drives.

    ``is_enabled()`` is the node's state; call :meth:`update` after it changes (the
    listening starts or stops: an enabled source does not hear its own references).
    """

    def __init__(self, node: Any, sides: Iterable[str], is_enabled: Callable[[], bool]) -> None:
        from rcl_interfaces.msg import SetParametersResult
        self.node, self.sides, self.is_enabled = node, list(sides), is_enabled
        self.name = node.get_fully_qualified_name()
        self.sources = ReferenceSources()
        self._subs: list[Any] = []
        self._result = SetParametersResult
        node.add_on_set_parameters_callback(self._on_set)
        self.update()

    def _now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def _on_reference(self, msg: Any) -> None:
        if msg.header.frame_id != self.name:
            self.sources.hear(msg.header.frame_id, self._now_ns())

    def driving(self) -> list[str]:
        """The other sources that drive the wheels now."""
        return [s for s in self.sources.active(self._now_ns()) if s != self.name]

    def _on_set(self, params: list[Any]) -> Any:
        turning_on = any(p.name == 'enabled' and p.value is True for p in params)
        others = self.driving() if turning_on and not self.is_enabled() else []
        if others:
            return self._result(successful=False, reason=(
                f'{", ".join(describe(s) for s in others)} drives the wheels (wheel references '
                f'within the last {RELEASE_S:g} s): disable it first, wait for the rover to '
                'stop, then enable this one'))
        return self._result(successful=True)

    def update(self) -> None:
        """Listen while disabled, not while enabled."""
        from sensor_msgs.msg import JointState

        from . import ros_util as ru
        if self.is_enabled():
            for sub in self._subs:
                self.node.destroy_subscription(sub)
            self._subs.clear()
        elif not self._subs:
            self._subs = [self.node.create_subscription(
                JointState, f'wheel/{s}/reference', self._on_reference, ru.SAMPLE_DEPTH)
                for s in self.sides]
