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

Times are the node's clock (sim time under a lock-step sim), in ns.  This module is
a core (no rclpy); the sources' adapter is :class:`pip_rover_common.ros_util.SourceGuard`.
"""

from __future__ import annotations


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
