"""``record``: record topics of a running graph to one MCAP bag (as ``ros2 bag record``).

    record -o run.mcap /odom /joint_states /wheel/left/speed
    record -o run.mcap --all

Each topic is recorded once it has a publisher, whose type and QoS it takes
(reliable only if every publisher is, transient local, so the latched
message too, only if every publisher is: rosbag2's rule); ``--all`` takes
every topic that appears, hidden ones aside.  Messages are written as the
middleware delivered them (never decoded), stamped with the receive time on
the node's clock (``--ros-args -p use_sim_time:=true`` for sim time).
SIGINT or SIGTERM closes the bag complete (its summary written) and prints
what it holds.  The data reaches the file at least once a second (see
:class:`~pip_rover_sim.bag.BagWriter`), so a SIGKILL loses at most the last second; a
write error (a full disk) ends the recording with one line and exit 1.  The bag is :mod:`pip_rover_sim.bag`'s rosbag2 layout:
``ros2 bag info``/``play`` and Foxglove open it.

:class:`Recorder` is the one recorder: this command and the mission use it.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from pip_rover_common import ros_util as ru

from .bag import BagWriteError, BagWriter, QoS, adapt_request


def message_class(type_name: str) -> Any:
    """The Python class of ``pkg/msg/Name`` (ValueError, one line, if it is not installed)."""
    from .bag import split_type_name
    pkg, kind, name = split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError):
        raise ValueError(f'message type {type_name} is not installed (source its workspace)') \
            from None


def qos_of(profile: QoSProfile) -> QoS:
    """An rclpy profile (a publisher's, as the graph reports it) as plain values."""
    return QoS(reliability=profile.reliability.name.lower(),
               durability=profile.durability.name.lower(), history=profile.history.name.lower(),
               depth=int(profile.depth), deadline_ns=profile.deadline.nanoseconds,
               lifespan_ns=profile.lifespan.nanoseconds,
               liveliness=profile.liveliness.name.lower(),
               liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def rclpy_qos(qos: QoS) -> QoSProfile:
    return QoSProfile(depth=qos.depth, history=HistoryPolicy[qos.history.upper()],
                      reliability=ReliabilityPolicy[qos.reliability.upper()],
                      durability=DurabilityPolicy[qos.durability.upper()],
                      liveliness=LivelinessPolicy.AUTOMATIC)


class Recorder:
    """Raw subscriptions of ``node`` written to ``writer`` (None: nothing written, and the
    taps take the messages as rclpy decodes them).

    ``taps`` maps a topic to a callback that gets each of its messages decoded, after the
    message is written: the mission builds its record from exactly what the bag holds.
    ``clock()`` gives the receive time in ns.  A topic's channel is added with its first
    message, when its publishers (and so the QoS they offer) are known; ``close`` adds
    the ones that had none, and then closes the bag.
    """

    def __init__(self, node: Node, writer: BagWriter | None, clock: Callable[[], int],
                 taps: dict[str, Callable[[Any], None]] | None = None) -> None:
        self.node, self.writer, self.clock = node, writer, clock
        self.taps = dict(taps or {})
        self.types: dict[str, str] = {}
        self._classes: dict[str, Any] = {}
        self._subs: dict[str, Any] = {}

    def offers(self, topic: str) -> list[QoS]:
        """The QoS each publisher of ``topic`` offers."""
        return [qos_of(i.qos_profile) for i in self.node.get_publishers_info_by_topic(topic)]

    def record(self, topic: str, type_name: str, qos: QoS) -> str:
        """Record ``topic`` (resolved in the node's namespace); returns its full name."""
        name = self.node.resolve_topic_name(topic)
        if name in self.types:
            raise ValueError(f'{name} is recorded already')
        cls = message_class(type_name)
        self.types[name], self._classes[name] = type_name, cls
        if self.writer is None:
            # Nothing is written: rclpy decodes the messages itself for the tap (no bytes to
            # keep), which spares the Python round trip of a raw take.
            callback = self.taps.get(name) or (lambda _msg: None)
            self._subs[name] = self.node.create_subscription(cls, name, callback, rclpy_qos(qos))
        else:
            self._subs[name] = self.node.create_subscription(
                cls, name, lambda data, n=name: self._on_message(n, data), rclpy_qos(qos),
                raw=True)
        return name

    def subscription(self, topic: str):
        """The subscription that records ``topic`` (its full name)."""
        return self._subs[topic]

    @property
    def error(self) -> str | None:
        """Why the bag could not be written (None while it can): the recording is over."""
        return None if self.writer is None else self.writer.error

    def _on_message(self, topic: str, data: bytes) -> None:
        """A raw message (only with a writer): written, then decoded for its tap."""
        w = self.writer
        if w.error is None:
            try:
                if not w.has_topic(topic):
                    w.add_topic(topic, self.types[topic], self.offers(topic))
                w.write(topic, data, self.clock())
            except BagWriteError:
                pass              # self.error says why; the recorder's owner stops on it
        tap = self.taps.get(topic)
        if tap is not None:
            tap(deserialize_message(data, self._classes[topic]))

    def close(self) -> None:
        """Stop listening and close the bag complete (again: nothing more happens).  After
        a write error the file is only closed: it holds what was flushed before."""
        for sub in self._subs.values():
            self.node.destroy_subscription(sub)
        self._subs.clear()
        if self.writer is not None:
            try:
                self.writer.close()   # a topic that never had a message is not in the bag
            except BagWriteError:
                pass              # self.error says why, for the owner to say


def hidden(topic: str) -> bool:
    """A hidden topic (a name component starting with ``_``), which ``--all`` leaves out."""
    return any(part.startswith('_') for part in topic.split('/'))


class RecordNode(Node):
    """The ``record`` command's node: finds its topics on the graph and records them."""

    POLL_S = 0.1                 # how often the graph is looked at for new topics (rosbag2's)

    def __init__(self, out: Path, topics: Sequence[str], all_topics: bool, **kwargs: Any) -> None:
        super().__init__('record', **kwargs)
        self.out = out
        self.all_topics = all_topics
        self.wanted = []
        for t in topics:
            try:
                self.wanted.append(self.resolve_topic_name(t))
            except RuntimeError as exc:       # rcl's RCLError: not a valid topic name
                reason = str(exc).split('failed to resolve name: ')[-1].split(', at ')[0]
                raise ValueError(f'topic {t!r} is not a valid name: {reason}') from None
        try:
            self.writer = BagWriter(out)
        except OSError as exc:
            raise ValueError(f'-o {out}: cannot write it ({exc.strerror})') from None
        self.recorder = Recorder(self, self.writer,
                                 clock=lambda: self.get_clock().now().nanoseconds)
        self._refused: set[str] = set()
        self.create_timer(self.POLL_S, self._discover, clock=ru.steady_clock())
        self._discover()

    def _discover(self) -> None:
        if self.recorder.error is not None and not getattr(self, 'finished', False):
            self.finished, self.exit_code = True, 1      # run_node stops, and exits 1
            return
        types = dict(self.get_topic_names_and_types())
        names = ([t for t in types if not hidden(t)] if self.all_topics else self.wanted)
        for name in names:
            if name in self.recorder.types or name in self._refused or name not in types:
                continue
            offers = self.recorder.offers(name)
            if not offers:
                continue                  # seen through a subscriber only: wait for a writer
            if len(types[name]) != 1:
                self._refused.add(name)
                self.get_logger().warning(f'{name} has several types {types[name]}: not recorded')
                continue
            try:
                self.recorder.record(name, types[name][0], adapt_request(offers))
            except ValueError as exc:
                self._refused.add(name)
                self.get_logger().warning(f'{name} not recorded: {exc}')
                continue
            self.get_logger().info(f'recording {name} ({types[name][0]})')

    def safe_stop(self) -> None:
        self.recorder.close()
        if self.recorder.error is not None:
            print(f'record: error: {self.recorder.error} (mission_report --recover reads a '
                  'mission\'s; pip_rover_sim.bag.salvage any bag\'s)', file=sys.stderr, flush=True)
            return
        counts = {t: n for t, n in self.writer.counts.items() if n}
        print(f'record: {sum(counts.values())} messages on {len(counts)} topics in {self.out}',
              flush=True)
        for topic in sorted(counts):
            print(f'  {topic}  {self.writer.types[topic]}  {counts[topic]}', flush=True)
        unseen = [t for t in self.wanted if t not in counts]
        if unseen:
            print(f'record: not in the bag, no message heard: {" ".join(unseen)}', flush=True)


def parse_args(argv: Sequence[str]):
    from pip_rover_common.cli import OneLineParser
    p = OneLineParser(prog='record', description=__doc__.splitlines()[0])
    p.add_argument('topics', nargs='*', metavar='TOPIC', help='topics to record')
    p.add_argument('-a', '--all', action='store_true', help='every topic (hidden ones aside)')
    p.add_argument('-o', '--output', default='record.mcap', metavar='BAG.mcap',
                   help='the bag to write (default record.mcap; it must not exist)')
    args = p.parse_args(argv)
    if bool(args.topics) == args.all:
        p.error('give the topics to record, or --all')
    args.output = Path(args.output)
    if args.output.suffix != '.mcap':
        p.error(f'-o {args.output}: a bag is written as one .mcap file')
    if args.output.exists():
        p.error(f'-o {args.output}: it exists; remove it or choose another name')
    if not args.output.parent.is_dir():
        p.error(f'-o {args.output}: no folder {args.output.parent}')
    return args


def main(argv: Sequence[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(remove_ros_args(['record', *argv])[1:])
    return ru.run_node(lambda: RecordNode(args.output, args.topics, args.all), argv,
                       prog='record')


if __name__ == '__main__':
    raise SystemExit(main())
