"""/tf from odometry: odom -> base_link, and map -> odom with fixes; tf2_msgs as the real one.

On the PyPI path tf2_msgs is the interface package scripts/setup builds from
``interfaces/tf2_msgs`` (the real package's message text); on apt it is the real package.
Either way its type hash must be the one a Jazzy system advertises, or rviz2 and tf2
would not take the messages.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from helpers import make_node, spin_until
from pip_rover_common.kinematics import Pose2D, frame_between, wrap_angle
from pip_rover_common.msgs import quaternion_to_yaw

pytestmark = pytest.mark.ros

#: tf2_msgs/msg/TFMessage's RIHS01 hash on Jazzy, as `ros2 topic info -v /tf` shows it and
#: as independent implementations of the ROS 2 wire format hard-code it.
JAZZY_TFMESSAGE_HASH = 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'


def test_tf2_msgs_has_the_real_type_hash():
    from ament_index_python.packages import get_package_share_directory
    share = Path(get_package_share_directory('tf2_msgs'))
    description = json.loads((share / 'msg' / 'TFMessage.json').read_text())
    hashes = {h['type_name']: h['hash_string'] for h in description['type_hashes']}
    assert hashes['tf2_msgs/msg/TFMessage'] == JAZZY_TFMESSAGE_HASH


def _joint_states(t_s, wl, wr):
    from sensor_msgs.msg import JointState

    from pip_rover_common.msgs import ns_to_stamp
    msg = JointState(name=['left_wheel_joint', 'right_wheel_joint'], velocity=[wl, wr],
                     effort=[30.0, 30.0])
    msg.header.stamp = ns_to_stamp(int(round(t_s * 1e9)))
    return msg


def _pose(tf):
    t = tf.transform
    return Pose2D(t.translation.x, t.translation.y, quaternion_to_yaw(t.rotation))


def test_odometry_publishes_odom_to_base_link_and_map_to_odom(executor):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from tf2_msgs.msg import TFMessage

    from pip_rover_common.msgs import ns_to_stamp, pose_from_odometry, yaw_to_quaternion
    from pip_rover_planner.odometry_node import OdometryNode
    make_node(executor, OdometryNode, 'odometry', {'fix_topic': 'fix'})
    probe = Node('probe', context=executor.context)
    executor.add_node(probe)
    tfs, odoms, fused = [], [], []
    probe.create_subscription(TFMessage, '/tf', tfs.append, 100)
    probe.create_subscription(Odometry, 'odom', odoms.append, 100)
    probe.create_subscription(Odometry, 'pose', fused.append, 100)
    joints = probe.create_publisher(JointState, 'joint_states', 10)
    fixes = probe.create_publisher(PoseWithCovarianceStamped, 'fix', 10)
    spin_until(executor, lambda: joints.get_subscription_count() and fixes.get_subscription_count())
    info = probe.get_publishers_info_by_topic('/tf')
    assert [i.node_name for i in info] == ['odometry']
    assert str(info[0].topic_type_hash) == JAZZY_TFMESSAGE_HASH
    for k in range(40):                                      # 2 s of a gentle left turn
        joints.publish(_joint_states(1.0 + 0.05 * k, 3.0, 3.5))
        if k == 20:                                          # one fix, off the odometry
            fix = PoseWithCovarianceStamped()
            fix.header.frame_id = 'map'
            fix.header.stamp = ns_to_stamp(int(2.0e9))
            fix.pose.pose.position.x, fix.pose.pose.position.y = 0.35, 0.05
            fix.pose.pose.orientation = yaw_to_quaternion(0.1)
            fix.pose.covariance = list(np.diag([1e-4, 1e-4, 0, 0, 0, 1e-3]).ravel())
            fixes.publish(fix)
        spin_until(executor, lambda k=k: len(tfs) > k and len(fused) > k, timeout_s=5)
    last, last_odom, last_fused = tfs[-1], pose_from_odometry(odoms[-1]), pose_from_odometry(fused[-1])
    frames = {(t.header.frame_id, t.child_frame_id): t for t in last.transforms}
    assert set(frames) == {('odom', 'base_link'), ('map', 'odom')}
    assert frames[('odom', 'base_link')].header.stamp == odoms[-1].header.stamp
    base_in_odom = _pose(frames[('odom', 'base_link')])
    np.testing.assert_allclose([base_in_odom.x, base_in_odom.y, base_in_odom.yaw],
                               [last_odom.x, last_odom.y, last_odom.yaw], atol=1e-9)
    # Composed, map -> odom -> base_link is the fused pose (what tf2 will compute).
    m = _pose(frames[('map', 'odom')])
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    composed = Pose2D(m.x + c * base_in_odom.x - s * base_in_odom.y,
                      m.y + s * base_in_odom.x + c * base_in_odom.y,
                      wrap_angle(m.yaw + base_in_odom.yaw))
    np.testing.assert_allclose([composed.x, composed.y, composed.yaw],
                               [last_fused.x, last_fused.y, last_fused.yaw], atol=1e-6)
    assert math.hypot(m.x, m.y) > 1e-3                       # the fix moved map off odom


def test_frame_between_closed_form():
    """T_parent_child from one body's pose in both frames, against the inverse by hand."""
    body_in_map, body_in_odom = Pose2D(3.0, 1.0, 0.5), Pose2D(2.0, -1.0, 0.2)
    t = frame_between(body_in_map, body_in_odom)
    c, s = math.cos(t.yaw), math.sin(t.yaw)
    np.testing.assert_allclose([t.x + c * 2.0 - s * -1.0, t.y + s * 2.0 + c * -1.0, t.yaw + 0.2],
                               [3.0, 1.0, 0.5], atol=1e-12)


def test_tf_can_be_left_to_another_node(executor):
    from pip_rover_planner.odometry_node import OdometryNode
    odom = make_node(executor, OdometryNode, 'odometry', {'enable_odom_tf': False})
    assert odom._tf_pub is None
    assert not odom.get_publishers_info_by_topic('/tf')


#: What each rviz2 display class subscribes to.
RVIZ_TYPES = {'rviz_default_plugins/Path': 'nav_msgs/msg/Path',
              'rviz_default_plugins/MarkerArray': 'visualization_msgs/msg/MarkerArray',
              'rviz_default_plugins/Polygon': 'geometry_msgs/msg/PolygonStamped',
              'rviz_default_plugins/Odometry': 'nav_msgs/msg/Odometry'}


def test_the_rviz2_config_shows_topics_the_graph_publishes(executor):
    """config/pip_rover.rviz (rviz2 cannot run here): every display's topic is published
    by the graph with the display's type, with a QoS the display's subscription can match
    (a transient-local display needs a transient-local publisher, a reliable one a
    reliable publisher), the fixed frame is odometry's, and the TF display has /tf."""
    import yaml
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from helpers import ROOT, load_params
    from pip_rover_planner.odometry_node import OdometryNode
    from pip_rover_planner.planner_node import PathPlannerNode
    from pip_rover_sim.sim_node import RoverSimNode
    config = ROOT / 'config' / 'rover.yaml'
    make_node(executor, RoverSimNode, 'rover_sim', load_params(config, 'rover_sim') | {'fast': True})
    odo = make_node(executor, OdometryNode, 'odometry', {})
    make_node(executor, PathPlannerNode, 'path_planner', {})
    rviz = yaml.safe_load((ROOT / 'config' / 'pip_rover.rviz').read_text())
    manager = rviz['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == odo.frames[0] == 'odom'
    displays = manager['Displays']
    assert {d['Class'] for d in displays} >= set(RVIZ_TYPES) | {'rviz_default_plugins/TF'}
    checked = 0
    for d in displays:
        topic = d.get('Topic', {}).get('Value') or ('/tf' if d['Class'].endswith('/TF') else None)
        if topic is None:
            continue
        spin_until(executor, lambda t=topic: odo.get_publishers_info_by_topic(t), timeout_s=5)
        infos = odo.get_publishers_info_by_topic(topic)
        want = RVIZ_TYPES.get(d['Class'], 'tf2_msgs/msg/TFMessage')
        assert {i.topic_type for i in infos} == {want}, (d['Name'], topic)
        qos = d.get('Topic', {})
        for info in infos:
            if qos.get('Durability Policy') == 'Transient Local':
                assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL, d['Name']
            if qos.get('Reliability Policy', 'Reliable') == 'Reliable' and 'Topic' in d:
                assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE, d['Name']
        checked += 1
    assert checked == 7                    # TF, markers, obstacle, two paths, two odometries
