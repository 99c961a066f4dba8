"""Bags: rosbag2's MCAP layout, the ``record`` command, and a mission's bag round trip.

The oracles are independent of the code under test: rclpy's own serialization
(the bytes and the decoded messages), mcap-ros2-support, which decodes a bag
from nothing but the schemas in it (as Foxglove does), and the type hash the
middleware advertises for a live publisher.
"""

import contextlib
import json
import math
import signal
import subprocess
import time

import pytest
import yaml

from helpers import ROOT, executable, own_domain_env, spin_until

pytestmark = pytest.mark.ros


def same(decoded, msg) -> bool:
    """A message decoded by mcap-ros2-support equals the rclpy message, field by field."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return all(same(getattr(decoded, f), getattr(msg, f))
                   for f in msg.get_fields_and_field_types())
    if isinstance(msg, bytes) and isinstance(decoded, int):    # a ROS byte: rclpy's b'\x01'
        return msg == bytes([decoded])
    if isinstance(msg, (str, bytes, bool, int, float)):
        return decoded == msg or (isinstance(msg, float) and math.isnan(msg) and math.isnan(decoded))
    msg, decoded = list(msg), list(decoded)
    return len(msg) == len(decoded) and all(same(d, m) for d, m in zip(decoded, msg, strict=True))


def sample_messages():
    """One message of each type the mission records, with values in every kind of field."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import Point, Point32, PolygonStamped, TransformStamped
    from nav_msgs.msg import Odometry, Path
    from rcl_interfaces.msg import Log, Parameter, ParameterEvent, ParameterValue
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, String
    from tf2_msgs.msg import TFMessage
    from visualization_msgs.msg import Marker, MarkerArray

    from pip_rover_interfaces.msg import LockStep, PlanStatus

    from pip_rover_common.kinematics import Pose2D
    from pip_rover_common.msgs import closed_loop, pose, pose_stamped
    stamp = Time(sec=12, nanosec=345_000_000)
    odom = Odometry(child_frame_id='base_link')
    odom.header.stamp, odom.header.frame_id = stamp, 'odom'
    odom.pose.pose.position.x, odom.pose.covariance[7] = 1.5, 0.25
    odom.twist.twist.angular.z = -0.3
    tf = TransformStamped(child_frame_id='base_link')
    tf.header.frame_id, tf.transform.rotation.w = 'odom', 1.0
    marker = Marker(ns='plan', id=3, type=Marker.CUBE, text='obstacle')
    marker.points = [Point(x=1.0, y=2.0), Point(x=-1.0, y=0.5, z=0.1)]
    marker.scale.x = 0.5
    obstacle = PolygonStamped()
    obstacle.polygon.points = [Point32(x=9.0, y=-0.5), Point32(x=11.0, y=0.5)]
    path = Path(poses=[pose_stamped(Pose2D(0.1 * i, 0.0, 0.2), stamp, 'odom') for i in range(3)])
    path.header.frame_id = 'odom'
    diag = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.WARN, name='left_pip',
                                                    message='saturating', hardware_id='x',
                                                    values=[KeyValue(key='k', value='1')])])
    status = PlanStatus(plan_id=2, kind=PlanStatus.KIND_AVOID, start=pose(Pose2D(1.0, -0.2, 0.1)),
                        start_source=PlanStatus.START_REPLAN, length_m=20.7,
                        goal_reached=PlanStatus.GOAL_REACHED, min_clearance_m=math.nan,
                        stop_reason='', slow_wheel='right', k_y=0.04)
    status.obstacle.points = [Point32(x=9.0, y=-1.0), Point32(x=11.0, y=1.0)]
    event = ParameterEvent(node='/left_pip', new_parameters=[Parameter(
        name='design.q', value=ParameterValue(type=8, double_array_value=[700.0, 1.0]))])
    return {
        '/odom': odom,
        '/joint_states': JointState(name=['left_wheel_joint', 'right_wheel_joint'],
                                    position=[0.5, 0.6], velocity=[3.0, 3.1], effort=[40.0, 41.0]),
        '/tf': TFMessage(transforms=[tf]),
        '/plan/markers': MarkerArray(markers=[marker]),
        '/obstacle/current': obstacle,
        '/trajectory': path,
        '/diagnostics': diag,
        '/rosout': Log(level=Log.INFO, name='planner', msg='plan: avoid', file='p.py', line=7),
        '/parameter_events': event,
        '/clock': Clock(clock=stamp),
        '/plan/status': status,
        '/plan/finished': Bool(data=True),
        '/wheel/right/closed_loop': closed_loop('right', [0.0, 0.04], [1.0, -1.2, 0.36], 0.05,
                                                settling_samples=104, gains=[0.2, -0.1],
                                                max_speed_rad_s=math.inf, standstill=True,
                                                stamp_ns=1_050_000_000),
        '/sim/lock_step': LockStep(tick=1234, timeouts=2),
        '/rosout_string': String(data='plain text'),
    }


def test_a_bag_decodes_from_its_own_schemas_as_rclpy_decodes_it(tmp_path):
    """mcap-ros2-support, knowing nothing but the bag, decodes every message to the values
    rclpy serialized: the schemas (every nested type, in rosbag2's ros2msg form) are right.
    Also the layout rosbag2 reads: profile, encodings, the QoS and the type hash of each
    channel, the rosbag2 metadata record."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import serialize_message

    from pip_rover_sim.bag import BagWriter, QoS, read_metadata, read_topics
    msgs = sample_messages()
    path = tmp_path / 'b.mcap'
    with BagWriter(path) as w:
        for i, (topic, msg) in enumerate(msgs.items()):
            type_name = type(msg).__module__.split('.')[0] + '/msg/' + type(msg).__name__
            w.add_topic(topic, type_name, [QoS(durability='transient_local', depth=1)])
            w.write(topic, serialize_message(msg), 1000 + i)
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        seen = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert (schema.encoding, channel.message_encoding) == ('ros2msg', 'cdr')
            assert same(decoded, msgs[channel.topic]), channel.topic
            assert message.log_time == message.publish_time
            assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]['durability'] \
                == 'transient_local'
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
            seen[channel.topic] = decoded
    assert set(seen) == set(msgs)
    assert {t.name: t.count for t in read_topics(path)} == {t: 1 for t in msgs}
    assert set(read_metadata(path)['rosbag2']) == {'serialized_metadata'}
    with pytest.raises(ValueError, match='closed'):
        w.write('/odom', b'', 0)


def jazzy_bag_metadata(text: str) -> dict:
    """What Jazzy's MCAP reader takes from ``serialized_metadata``: rosbag2_storage's
    ``convert<BagMetadata>::decode`` (yaml.hpp, qos.cpp), field by field, with the types
    yaml-cpp's ``as<T>`` would demand.  KeyError or AssertionError where it would throw."""
    node = yaml.safe_load(text)

    def uint(x):
        assert isinstance(x, int) and not isinstance(x, bool) and x >= 0, x
        return x

    def string(x):
        assert isinstance(x, str), x
        return x

    def duration(x):                 # rmw_time_t: {sec, nsec}
        return uint(x['sec']), uint(x['nsec'])

    def qos(q):                      # version 9: the policies by name
        assert q['history'] in ('keep_last', 'keep_all', 'system_default', 'unknown')
        assert q['reliability'] in ('reliable', 'best_effort', 'system_default', 'unknown')
        assert q['durability'] in ('volatile', 'transient_local', 'system_default', 'unknown')
        assert q['liveliness'] in ('automatic', 'manual_by_topic', 'system_default', 'unknown')
        assert isinstance(q['avoid_ros_namespace_conventions'], bool)
        return dict(q, depth=uint(q['depth']), deadline=duration(q['deadline']),
                    lifespan=duration(q['lifespan']),
                    liveliness_lease_duration=duration(q['liveliness_lease_duration']))

    version = node['version']
    assert version == 9
    out = {'version': version, 'storage_identifier': string(node['storage_identifier']),
           'duration_ns': uint(node['duration']['nanoseconds']),
           'starting_time_ns': uint(node['starting_time']['nanoseconds_since_epoch']),
           'message_count': uint(node['message_count']),
           'relative_file_paths': [string(p) for p in node['relative_file_paths']],
           'compression_format': string(node['compression_format']),
           'compression_mode': string(node['compression_mode']),
           'files': [(string(f['path']), uint(f['starting_time']['nanoseconds_since_epoch']),
                      uint(f['duration']['nanoseconds']), uint(f['message_count']))
                     for f in node['files']],
           'custom_data': {string(k): string(v) for k, v in node['custom_data'].items()},
           'ros_distro': string(node['ros_distro'])}
    assert isinstance(node['topics_with_message_count'], list)
    out['topics'] = {string(t['topic_metadata']['name']): {
        'type': string(t['topic_metadata']['type']),
        'serialization_format': string(t['topic_metadata']['serialization_format']),
        'qos': [qos(q) for q in t['topic_metadata']['offered_qos_profiles']],
        'hash': string(t['topic_metadata']['type_description_hash']),
        'count': uint(t['message_count'])} for t in node['topics_with_message_count']}
    return out


def test_the_rosbag2_record_is_jazzys_serialized_metadata(tmp_path):
    """As Jazzy's sequential writer: a ``rosbag2`` record with only ``serialized_metadata``
    when the bag opens (no messages) and again when it closes, with the counts, times and
    topics the file's own summary has; a topic that never had a message is left out."""
    from mcap.reader import make_reader
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Bool, String

    from pip_rover_sim.bag import INFINITE_NS, BagWriter, QoS
    path = tmp_path / 'm.mcap'
    with BagWriter(path) as w:
        w.add_topic('/a', 'std_msgs/msg/String', [QoS(durability='transient_local', depth=1)])
        w.add_topic('/b', 'std_msgs/msg/Bool', [QoS(), QoS(reliability='best_effort')])
        w.add_topic('/never', 'std_msgs/msg/Bool', [QoS()])
        for i in range(5):
            w.write('/a', serialize_message(String(data=f'm{i}')), 2_000 + 10 * i)
        w.write('/b', serialize_message(Bool(data=True)), 1_500)
    with open(path, 'rb') as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
    assert [set(r.metadata) for r in records] == [{'serialized_metadata'}] * 2
    first, last = (jazzy_bag_metadata(r.metadata['serialized_metadata']) for r in records)
    assert (first['message_count'], first['topics'], first['starting_time_ns']) == \
        (0, {}, INFINITE_NS)
    stats = summary.statistics
    assert last['storage_identifier'] == 'mcap' and last['ros_distro'] == 'jazzy'
    assert last['message_count'] == stats.message_count == 6
    assert last['starting_time_ns'] == stats.message_start_time == 1_500
    assert last['duration_ns'] == stats.message_end_time - stats.message_start_time == 540
    assert last['relative_file_paths'] == ['m.mcap']
    assert last['files'] == [('m.mcap', 1_500, 540, 6)]
    assert (last['compression_format'], last['compression_mode'], last['custom_data']) == \
        ('', '', {})
    channels = {ch.topic: (ch, summary.schemas[ch.schema_id].name, stats.channel_message_counts[cid])
                for cid, ch in summary.channels.items()}
    assert set(channels) == set(last['topics']) == {'/a', '/b'}       # /never is left out
    for topic, (ch, type_name, count) in channels.items():
        t = last['topics'][topic]
        assert (t['type'], t['serialization_format'], t['count']) == (type_name, 'cdr', count)
        assert t['hash'] == ch.metadata['topic_type_hash']
        assert [q['reliability'] for q in t['qos']] == [
            q['reliability'] for q in yaml.safe_load(ch.metadata['offered_qos_profiles'])]
    assert [q['reliability'] for q in last['topics']['/b']['qos']] == ['reliable', 'best_effort']


def test_type_hash_is_the_one_the_middleware_advertises(ros_context):
    """The hash written in a channel is the RIHS01 hash rmw reports for a live publisher."""
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    from pip_rover_sim.bag import type_hash
    node = Node('hash_probe', context=ros_context)
    try:
        node.create_publisher(Odometry, 'hash_probe_odom', 1)
        info = node.get_publishers_info_by_topic('/hash_probe_odom')
        assert str(info[0].topic_type_hash) == type_hash('nav_msgs/msg/Odometry')
    finally:
        node.destroy_node()


def test_an_unclosed_bag_is_refused_in_one_line(tmp_path):
    from pip_rover_sim.bag import BagWriter, read_topics
    w = BagWriter(tmp_path / 'cut.mcap')
    w.add_topic('/odom', 'nav_msgs/msg/Odometry')
    w.write('/odom', b'\x00\x01\x00\x00', 1)
    w._file.flush()                              # as if the recorder were killed here
    with pytest.raises(ValueError, match='not a complete MCAP file|no summary'):
        read_topics(tmp_path / 'cut.mcap')
    w.close()
    (tmp_path / 'junk.mcap').write_bytes(b'not a bag')
    with pytest.raises(ValueError, match='not a complete MCAP file'):
        read_topics(tmp_path / 'junk.mcap')
    with pytest.raises(ValueError, match='package no_such_msgs is not installed'):
        BagWriter(tmp_path / 'x.mcap').add_topic('/x', 'no_such_msgs/msg/X')


def start_record(where, env, *args, preexec_fn=None):
    """``record ARGS`` in a process of its own, its output in ``where/record.log``."""
    where.mkdir(exist_ok=True)
    log = open(where / 'record.log', 'w')
    try:
        return subprocess.Popen([executable('pip_rover_sim', 'record'), *map(str, args)],
                                stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, preexec_fn=preexec_fn)
    finally:
        log.close()


@contextlib.contextmanager
def probe_node(offset, name):
    """A node of this process on a ROS domain of its own (``own_domain_env(offset)``),
    with its executor: ``(env, executor, node)``; every process in ``procs`` (a list
    the caller fills) is killed at the end, then the context shut down."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    env = own_domain_env(offset)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(env['ROS_DOMAIN_ID']))
    ex = SingleThreadedExecutor(context=ctx)
    node = Node(name, context=ctx)
    ex.add_node(node)
    procs = []
    try:
        yield env, ex, node, procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        node.destroy_node()
        ex.shutdown(timeout_sec=1.0)
        ctx.try_shutdown()


@pytest.mark.processes
def test_record_keeps_every_message_and_closes_the_bag_on_sigint(tmp_path):
    """``record`` in its own process: a latched message published before it started, then
    200 messages at 1 kHz; SIGINT; the bag is complete (summary, counts) and holds every
    message sent, in order.  A second recorder with ``--all`` has them too, and no hidden
    topic."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from pip_rover_common.ros_util import LATCHED
    from pip_rover_sim.bag import read_messages, read_topics
    bag, every = tmp_path / 'run.mcap', tmp_path / 'all.mcap'
    with probe_node(41, 'record_probe') as (env, ex, node, procs):
        latched = node.create_publisher(String, 'status_probe', LATCHED)
        pub = node.create_publisher(JointState, 'speed_probe', 1000)
        node.create_publisher(String, '_hidden_probe', 10).publish(String(data='hidden'))
        latched.publish(String(data='before the recorder'))
        procs.append(start_record(tmp_path, env, '-o', bag, '/speed_probe', 'status_probe'))
        procs.append(start_record(tmp_path / 'all', env, '-o', every, '--all'))
        spin_until(ex, lambda: pub.get_subscription_count() == 2
                   and latched.get_subscription_count() == 2, timeout_s=20)
        sent = []
        for k in range(200):
            msg = JointState(name=['w'], velocity=[0.01 * k])
            msg.header.stamp.nanosec = k
            pub.publish(msg)
            sent.append(msg)
            time.sleep(0.001)
        time.sleep(1.0)                      # the last messages reach the recorders
        for p, where in zip(procs, (tmp_path, tmp_path / 'all'), strict=True):
            p.send_signal(signal.SIGINT)
            assert p.wait(timeout=20) == 0, (where / 'record.log').read_text()
    log = (tmp_path / 'record.log').read_text()
    assert f'record: 201 messages on 2 topics in {bag}' in log, log
    topics = {t.name: t for t in read_topics(bag)}
    assert {n: (t.type_name, t.count) for n, t in topics.items()} == {
        '/speed_probe': ('sensor_msgs/msg/JointState', 200),
        '/status_probe': ('std_msgs/msg/String', 1)}
    assert yaml.safe_load(topics['/status_probe'].offers)[0]['durability'] == 'transient_local'
    # (The bytes themselves are not compared: CDR leaves its alignment padding unset.)
    got = [deserialize_message(data, JointState) for topic, _t, data, _lt in read_messages(bag)
           if topic == '/speed_probe']
    assert got == sent
    everything = {t.name: t.count for t in read_topics(every)}
    assert everything['/speed_probe'] == 200 and everything['/status_probe'] == 1
    assert '/rosout' in everything and not [t for t in everything if '_hidden' in t]


@pytest.mark.processes
def test_record_refuses_bad_arguments_in_one_line(tmp_path):
    (tmp_path / 'there.mcap').write_bytes(b'')
    for args, says in ((['-o', tmp_path / 'there.mcap', '/odom'], 'it exists'),
                       (['-o', tmp_path / 'x.mcap'], 'give the topics to record, or --all'),
                       (['-o', tmp_path / 'x.bag', '/odom'], 'one .mcap file'),
                       (['-o', tmp_path / 'no' / 'x.mcap', '/odom'], 'no folder'),
                       # These were tracebacks, exit 1:
                       (['-o', '/proc/x.mcap', '/odom'], 'cannot write it'),
                       (['-o', tmp_path / 'y.mcap', ''], 'must not be empty'),
                       (['-o', tmp_path / 'y.mcap', 'bad//topic'], "must not contain repeated '/'"),
                       (['-o', tmp_path / 'y.mcap', '9abc'], 'must not start with a number')):
        out = subprocess.run([executable('pip_rover_sim', 'record'), *map(str, args)],
                             capture_output=True, text=True, env=own_domain_env(42), timeout=60)
        assert out.returncode == 2 and says in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1 and 'Traceback' not in out.stderr
    assert (tmp_path / 'there.mcap').read_bytes() == b''


def mission(out, offset, *extra):
    res = subprocess.run([executable('pip_rover_sim', 'mission'), '--out', str(out),
                          '--timeout', '240', *extra], env=own_domain_env(offset), cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert 'does not record' not in res.stderr, res.stderr
    return res


def decodes_as_rclpy_does(bag, prefix: str) -> None:
    """Every message of the types named ``prefix...`` decodes with mcap-ros2-support, from
    the bag's own schemas, to what rclpy decodes from the same bytes."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import deserialize_message

    from pip_rover_sim.record import message_class
    types = set()
    with open(bag, 'rb') as fh:
        for schema, channel, message, decoded in make_reader(
                fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if schema.name.startswith(prefix):
                assert same(decoded, deserialize_message(message.data, message_class(schema.name))), \
                    channel.topic
                types.add(schema.name)
    # Every message the interface package defines goes out in a mission, and decodes so.
    assert types == {f'pip_rover_interfaces/msg/{p.stem}'
                     for p in (ROOT / 'src' / 'pip_rover_interfaces' / 'msg').glob('*.msg')}


def latched_stamps(bag) -> int:
    """The smallest header stamp (ns) of the planner's latched path and obstacle."""
    from rclpy.serialization import deserialize_message

    from pip_rover_sim.bag import read_messages
    from pip_rover_sim.record import message_class
    stamps = [deserialize_message(data, message_class(type_name)).header.stamp
              for _t, type_name, data, _lt in read_messages(bag, ['/planned_path', '/obstacle/current'])]
    assert stamps
    return min(s.sec * 1_000_000_000 + s.nanosec for s in stamps)


def report_matches(bag, mission_out, out):
    res = subprocess.run([executable('pip_rover_sim', 'mission_report'), str(bag), '--out',
                          str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads((out / 'summary.json').read_text()) == \
        json.loads((mission_out / 'summary.json').read_text())
    assert (out / 'mission.csv').read_bytes() == (mission_out / 'mission.csv').read_bytes()
    for png in ('trajectory.png', 'wheels.png', 'velocity.png'):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.processes
def test_a_mission_bag_holds_every_topic_and_rebuilds_the_same_report(tmp_path):
    """The default mission, a process per node: its bag has every topic of the graph, and
    ``mission_report`` on it writes the same summary.json and mission.csv."""
    from pip_rover_sim.bag import read_topics
    from pip_rover_sim.mission import FAST_TOPICS, GRAPH_TOPICS, SIM_TOPICS
    out = tmp_path / 'mission'
    mission(out, 43)
    topics = {t.name: t for t in read_topics(out / 'mission.mcap')}
    # Every topic of the graph that had a message (as ros2 bag record, a topic without one
    # is left out): nobody sends an obstacle, the sim sends no fixes at rate 0, and the
    # nodes' parameter events come before the recorder hears them.
    graph = {t for t, *_ in GRAPH_TOPICS + SIM_TOPICS + FAST_TOPICS}
    silent = {'/obstacle', '/sim/pose_fix', '/parameter_events'}
    assert graph - silent <= set(topics) <= graph
    assert '/obstacle' not in topics and '/sim/pose_fix' not in topics
    decodes_as_rclpy_does(out / 'mission.mcap', 'pip_rover_interfaces/')
    assert latched_stamps(out / 'mission.mcap') > 0
    samples = sum(1 for _ in open(out / 'mission.csv')) - 1
    for name in ('/joint_states', '/sim/ground_truth', '/odom', '/tf', '/wheel/left/speed',
                 '/wheel/right/command'):
        assert topics[name].count >= samples, name
    report_matches(out / 'mission.mcap', out, tmp_path / 'report')


@pytest.mark.processes
def test_a_cut_short_mission_with_fixes_round_trips_in_process(tmp_path):
    """With fixes (two more topics) and cut short by --max-sim-time, in process."""
    from pip_rover_sim.bag import read_metadata, read_topics
    out = tmp_path / 'mission'
    mission(out, 44, '--in-process', '--pose-fixes', '1', '--max-sim-time', '8')
    names = {t.name for t in read_topics(out / 'mission.mcap')}
    assert {'/pose', '/sim/pose_fix', '/clock'} <= names
    meta = read_metadata(out / 'mission.mcap')['pip_rover_mission']
    assert meta['ended'] == 'max sim time'
    assert yaml.safe_load(meta['params'])['odometry']['ros__parameters']['fix_topic'] \
        == 'sim/pose_fix'
    report_matches(out / 'mission.mcap', out, tmp_path / 'report')
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['fused_final_position_error_m'] is not None


def test_mission_report_refuses_what_is_not_a_mission_bag(tmp_path):
    from pip_rover_sim.bag import BagWriter
    with BagWriter(tmp_path / 'other.mcap'):
        pass
    for path, says in ((tmp_path / 'other.mcap', 'not a mission'),
                       (tmp_path / 'none.mcap', 'no such file')):
        out = subprocess.run([executable('pip_rover_sim', 'mission_report'), str(path)],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and says in out.stderr, out.stderr
        assert 'Traceback' not in out.stderr


def test_a_fast_mode_record_with_lost_samples_is_refused():
    """A recorder that fell behind the lock step misses whole samples; the report says so
    instead of joining what is left into rows with gaps."""
    from types import SimpleNamespace as NS

    from pip_rover_sim.mission_report import MissionLog, mission_metadata, report

    def stamp(k):
        ns = 3_000_000_000 + k * 50_000_000
        return NS(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    log = MissionLog()
    pose = NS(position=NS(x=0.0, y=0.0), orientation=NS(x=0.0, y=0.0, z=0.0, w=1.0))
    for k in (0, 1, 2, 5, 6):                      # ticks 3 and 4 lost, and 6's joint states
        log.feed('/sim/ground_truth', NS(header=NS(stamp=stamp(k)), pose=NS(pose=pose),
                                         twist=NS(twist=NS(linear=NS(x=0.1), angular=NS(z=0.0)))))
        log.feed('/odom', NS(header=NS(stamp=stamp(k)), pose=NS(pose=pose)))
        if k != 6:
            log.feed('/joint_states', NS(header=NS(stamp=stamp(k)), velocity=[1.0, 1.0],
                                         effort=[5.0, 5.0]))
    assert log.lost_samples(None, 50_000_000) == 3
    log.plan_status = {'end_pose': [1.0, 0.0, 0.0]}
    log.settling_samples = {'left': 28, 'right': 104}
    meta = mission_metadata(params={}, config='x', ended='at rest', end_stamp_ns=None,
                            wall_time_s=1.0, fast=True)
    with pytest.raises(ValueError, match='lost the messages of 3 samples'):
        report(log, meta)
    report(log, meta | {'fast': 'false'})          # in real time a missed sample can be real


@pytest.fixture(scope='module')
def small_mission_bag(tmp_path_factory):
    """A 1 s in-process mission's bag, a chunk for every message (so that it has
    many), and its report."""
    from helpers import own_domain_env
    from pip_rover_sim import bag as bag_module
    from pip_rover_sim import mission
    from pip_rover_sim.mission_report import read_bag, report
    tmp = tmp_path_factory.mktemp('small_mission')
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv('ROS_DOMAIN_ID', own_domain_env(12)['ROS_DOMAIN_ID'])
        mp.setattr(bag_module, 'FLUSH_EVERY_S', 0.0)
        setup = mission.prepare(ROOT / 'config' / 'rover.yaml', {}, tmp)
        path = tmp / 'small.mcap'
        mission.run_mission(setup, in_process=True, out=tmp, bag=path, max_sim_time=1.0)
    return path, report(*read_bag(path)[:2])


def test_a_flipped_bit_anywhere_gives_the_same_report_or_a_one_line_refusal(
        tmp_path, small_mission_bag):
    """mission_report read without CRC checks: one flipped bit changed speed_right at 25.3 s
    and the summary, with exit 0, and others ended in ZstdError, RMWError, OverflowError or
    struct.error. Every CRC of the bag is checked: a flip anywhere gives the same report
    (no flip here does) or one line that says the bag is damaged."""
    import numpy as np

    from pip_rover_sim.mission_report import read_bag, report
    bag, (rec0, summary0) = small_mission_bag
    data = bag.read_bytes()
    rng = np.random.default_rng(8)
    outcomes = {'same': 0, 'refused': 0}
    flipped = tmp_path / 'flipped.mcap'
    # Every region: the head, the data, the summary and the footer, and random bits.
    positions = sorted({0, 3, 8, 20, len(data) - 1, len(data) - 9, len(data) - 12,
                        len(data) - 20, len(data) // 2, *rng.integers(0, len(data), 60)})
    for pos in positions:
        b = bytearray(data)
        b[pos] ^= 1 << int(rng.integers(8))
        flipped.write_bytes(bytes(b))
        try:
            rec, summary = report(*read_bag(flipped)[:2])
        except ValueError as exc:
            text = str(exc)
            assert '\n' not in text and ('damaged' in text or 'not a complete' in text), (pos, text)
            outcomes['refused'] += 1
            continue
        assert np.array_equal(rec.rows, rec0.rows, equal_nan=True), pos
        assert summary == summary0, pos
        outcomes['same'] += 1
    assert outcomes["refused"] >= len(positions) - 2, outcomes


def test_a_mission_bag_cut_short_is_refused_then_recovered_up_to_its_last_chunk(
        tmp_path, small_mission_bag):
    """A bag whose recorder was killed (or whose disk filled) has no summary: the report
    refuses it in one line that names --recover, and --recover reads every message of its
    whole chunks, says what was lost, and reports the mission as cut short."""
    from pip_rover_sim.bag import read_messages, salvage
    from pip_rover_sim.mission_report import CUT_SHORT
    bag, (rec0, _summary0) = small_mission_bag
    data = bag.read_bytes()
    every = list(read_messages(bag))
    from mcap.reader import make_reader
    with open(bag, 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    # In the middle of the chunk that holds the mission 0.6 s in (most of the bag's bytes
    # are the graph's start, before the first sample).
    t_cut = chunks[-1].message_end_time - 400_000_000
    chunk = next(c for c in chunks if c.message_start_time >= t_cut)
    at = chunk.chunk_start_offset + chunk.chunk_length // 2
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:at])
    saved = salvage(cut)
    assert 0 < len(saved.messages) < len(every)
    assert saved.messages == every[:len(saved.messages)]        # a prefix, nothing altered
    assert 'ends without its summary' in saved.why and saved.intact_bytes <= at
    out = subprocess.run([executable('pip_rover_sim', 'mission_report'), str(cut)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and '--recover' in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    out = subprocess.run([executable('pip_rover_sim', 'mission_report'), str(cut), '--recover',
                          '--out', str(tmp_path / 'report')], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert f'read {len(saved.messages)} messages' in out.stderr and 'the rest is lost' in out.stderr
    summary = json.loads((tmp_path / 'report' / 'summary.json').read_text())
    assert summary['ended'] == CUT_SHORT and summary['wall_time_s'] is None
    rows = sum(1 for _ in open(tmp_path / 'report' / 'mission.csv')) - 1
    assert 2 <= rows < rec0.rows.shape[0]


def test_a_bag_that_cannot_be_written_says_so_and_keeps_what_was_flushed(tmp_path):
    """A write error (a full disk: /dev/full gives ENOSPC) is one line, after which the
    writer refuses more and ``close`` only closes the file; a bag killed between flushes
    holds, whole, every message flushed before."""
    from pip_rover_sim.bag import BagWriteError, BagWriter, salvage
    w = BagWriter('/dev/full', flush_every_s=0.0)
    w.add_topic('/odom', 'nav_msgs/msg/Odometry')
    with pytest.raises(BagWriteError, match='No space left on device') as caught:
        w.write('/odom', b'\x00\x01\x00\x00', 1)
    assert '\n' not in str(caught.value) and str(caught.value).startswith('cannot write /dev/full')
    with pytest.raises(BagWriteError):
        w.write('/odom', b'\x00\x01\x00\x00', 2)
    w.close()
    w = BagWriter(tmp_path / 'killed.mcap', flush_every_s=3600.0)
    w.add_topic('/odom', 'nav_msgs/msg/Odometry')
    for k in range(5):
        w.write('/odom', bytes([0, 1, 0, 0, k]), k)
    w.flush()
    w.write('/odom', bytes([0, 1, 0, 0, 9]), 9)           # held in the open chunk: lost
    w._file.flush()                                        # as if killed here
    saved = salvage(tmp_path / 'killed.mcap')
    assert [m[3] for m in saved.messages] == [0, 1, 2, 3, 4]
    w.close()
    assert [m[3] for m in salvage(tmp_path / 'killed.mcap').messages] == [0, 1, 2, 3, 4, 9]


def _publish_until(ex, pub, make, stop, period_s):
    sent = []
    while not stop(sent):
        msg = make(len(sent))
        pub.publish(msg)
        sent.append((time.monotonic(), msg))
        ex.spin_once(timeout_sec=period_s)
    return sent


@pytest.mark.processes
def test_record_puts_data_on_disk_as_it_goes_and_a_full_disk_exits_1(tmp_path):
    """``record`` killed with SIGKILL after 4 s keeps, readable, what it heard up to about
    a second before (it held everything in memory, and left 0 bytes).  A ``record`` that
    cannot write (its file-size limit stands for a full disk) stops by itself with one
    line and exit 1 (it was exit 0 and a bag that could not be read)."""
    import random
    import resource

    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    from pip_rover_sim.bag import salvage
    killed, full = tmp_path / 'killed.mcap', tmp_path / 'full.mcap'
    with probe_node(46, 'record_disk_probe') as (env, ex, node, procs):
        pub = node.create_publisher(String, 'disk_probe', 100)
        procs.append(start_record(tmp_path / 'k', env, '-o', killed, '/disk_probe'))
        spin_until(ex, lambda: pub.get_subscription_count() == 1, timeout_s=20)
        time.sleep(0.5)                          # the recorder's subscription is matched
        t0 = time.monotonic()
        sent = _publish_until(ex, pub, lambda k: String(data=f'message {k}'),
                              lambda s: time.monotonic() - t0 > 4.0, 0.02)
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(timeout=20)
        t_kill = time.monotonic()
        saved = salvage(killed)
        got = [deserialize_message(d, String).data for _t, _ty, d, _lt in saved.messages]
        assert got == [m.data for _t, m in sent[:len(got)]]
        before = [m for t, m in sent if t < t_kill - 1.6]
        assert len(got) >= len(before) > 100, (len(got), len(before))

        def limited():
            resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))
        procs.append(start_record(tmp_path / 'f', env, '-o', full, '/disk_probe',
                                  preexec_fn=limited))
        spin_until(ex, lambda: pub.get_subscription_count() == 1, timeout_s=20)
        rng = random.Random(3)
        _publish_until(ex, pub, lambda k: String(data=''.join(
            rng.choice('abcdefghijklmnopqrstuvwxyz') for _ in range(4000))),
            lambda s: procs[1].poll() is not None or len(s) > 3000, 0.005)
        assert procs[1].wait(timeout=30) == 1
    text = (tmp_path / 'f' / 'record.log').read_text()
    # (Fast DDS says it cannot make its shared-memory segments under that limit, and talks
    # over the loopback instead: not the recorder's lines.)
    ours = [line for line in text.splitlines() if line.startswith('record:') or 'ERROR' in line]
    assert len(ours) == 1 and ours[0].startswith(f'record: error: cannot write {full}: File too '
                                                 'large'), text
    assert 'Traceback' not in text
    assert salvage(full).messages


def test_goal_reached_is_the_own_final_estimate_within_the_planners_tolerance():
    """A planner may say "goal reached" at the end of its plan and the run still end 0.72 m
    from the goal: the summary's goal_reached is the final estimate (fused if there are
    fixes, else odometry's) within the planner's tolerance, whatever the planner said."""
    import numpy as np

    from pip_rover_common.kinematics import DriveGeometry
    from pip_rover_sim.mission_report import COLUMNS, MissionRecord, summarize
    rows = np.zeros((3, len(COLUMNS)))
    rows[:, COLUMNS.index('odom_x')] = [0.0, 9.0, 9.97]             # 3 cm short
    rows[:, COLUMNS.index('true_x')] = [0.0, 9.0, 9.28]             # 0.72 m short
    rec = MissionRecord(rows=rows, plan_status={'goal': [10.0, 0.0, 0.0], 'obstacle': None,
                                                'tracking': {'goal_reached': True,
                                                             'mode': 'closed_loop'}},
                        planned_path=np.zeros((0, 3)), sample_time_s=0.05,
                        geometry=DriveGeometry(0.1, 0.5))

    def reached(tolerance_m, fused=None):
        return summarize(rec, settling_samples={'left': 1, 'right': 1},
                         limits={'left': (0.0, 100.0), 'right': (0.0, 100.0)}, wall_time_s=1.0,
                         config='x', goal_tolerance=(tolerance_m, 0.01), fused=fused)['goal_reached']
    assert reached(0.05) is True and reached(0.02) is False
    assert reached(0.05, fused=(9.5, 0.0, 0.0)) is False      # fixes say it is 0.5 m short
    assert reached(0.05, fused=(10.0, 0.01, 0.0)) is True
