"""``odometry``: rebuild the rover's trajectory from its wheel speeds (thin rclpy adapter).

* sub ``joint_states`` (sensor_msgs/JointState): both wheel speeds of each
  sample in one stamped message, from rover_sim or wheel_io;
* pub ``odom`` (nav_msgs/Odometry, frame ``odom``, child ``base_link``; twist
  in base_link; covariance from each wheel's speed noise: ``wheel_speed_noise_std_rad_s``
  until the wheel's controller reports what it measures);
* sub ``wheel/<side>/closed_loop`` (pip_rover_interfaces/ClosedLoop): that noise, from
  ten samples after the report's stamp (``odometry.NOISE_REPORT_DELAY_SAMPLES``);
* pub ``trajectory`` (nav_msgs/Path): the pose history (the newest
  ``trajectory_max_poses``), the paper's Figure 11;
* srv ``~/reset`` (std_srvs/Trigger, ``/odometry/reset``): back to the initial pose,
  history cleared; with fixes the fused pose too, with a wide prior, so that the
  next fix places it wherever the rover is;
* pub ``/tf`` (tf2_msgs/TFMessage): ``odom -> base_link`` each sample
  (``enable_odom_tf``), and with fixes ``map -> odom`` (``enable_map_tf``), as
  robot_localization does: switch either off for a node that owns it. This is what
  tf2_ros's TransformBroadcaster does (a TFMessage publisher on ``/tf``, depth 100), done
  with a plain publisher because tf2_ros is not on the PyPI path; without tf2_msgs
  (neither apt's nor the one scripts/setup builds) ``/tf`` is off, said once.

With ``fix_topic`` set (e.g. ``sim/pose_fix``), absolute fixes are fused too
(:mod:`.fusion`): ``odom`` stays the wheels' alone (continuous, as REP-105 wants
of the odom frame), and

* sub ``fix_topic`` (geometry_msgs/PoseWithCovarianceStamped, frame ``map_frame``):
  each applied at its own stamp, outliers gated;
* pub ``pose`` (nav_msgs/Odometry, frame ``map_frame``, child ``base_frame``): the
  fused pose with its covariance, once per wheel sample;
* pub ``diagnostics``: wheel samples rejected, and missing between two that came
  (``missed_samples``, WARN while it rises: the pose is integrated across the gap);
  fixes applied, outliers, too old, rejected (not finite, a
  covariance that is not positive semi-definite, another frame), and the wheel radii
  and track estimated from the fixes with their standard errors; WARN, then ERROR,
  when every fix has been gated as an outlier for 5 s, then 15 s.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from pip_rover_interfaces.msg import ClosedLoop
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.kinematics import Pose2D, frame_between
from pip_rover_common.readiness import Readiness

try:                                    # apt's, or the one scripts/setup builds on path (b)
    from tf2_msgs.msg import TFMessage
except ImportError:                     # pragma: no cover - only without either
    TFMessage = None

from .fusion import GATED_ERROR_S, GATED_WARN_S, Fix, PoseFusion
from .odometry import OdometryIntegrator, RestDetector
from .odometry_spec import PARAMETERS, RENAMED, setup_from_parameters

DIAG_PERIOD_S = 1.0
#: joint_states queue: a lock-step sim can run ahead of this node for a moment (another
#: process takes the core), and every sample dropped from the queue is distance lost.
JOINT_STATES_DEPTH = 1000


class OdometryNode(Node):
    def __init__(self, node_name: str = 'odometry', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = ru.declare_spec(self, PARAMETERS, RENAMED)
        setup = setup_from_parameters(v)
        self.core = OdometryIntegrator(setup.odometry)
        for side in ('left', 'right'):
            self.create_subscription(ClosedLoop, f'wheel/{side}/closed_loop',
                                     lambda m, side=side: self._on_closed_loop(side, m),
                                     ru.LATCHED)
        self.initial = setup.initial
        self.core.reset(self.initial)
        self.rest = RestDetector(setup.rest_after_s, setup.sample_time_s)
        self.joints = tuple(v['joint_names'])
        self.frames = (v['odom_frame'], v['base_frame'])
        self.every = int(v['trajectory_every'])
        self.max_poses = int(v['trajectory_max_poses'])
        self._path = Path()
        self._path.header.frame_id = self.frames[0]
        self._n = 0
        self._odom_pub = self.create_publisher(Odometry, 'odom', ru.SAMPLE_DEPTH)
        self._path_pub = self.create_publisher(Path, 'trajectory', 10)
        self.create_subscription(JointState, 'joint_states', self._on_joints, JOINT_STATES_DEPTH)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.map_frame = v['map_frame']
        self.fusion: PoseFusion | None = None
        self.rejected_fixes = 0
        self._warned_frame = False
        self._fix_problem = ''
        if setup.fusion is not None:
            self.fusion = PoseFusion(setup.fusion, self.initial, self.core.noise)
            self._pose_pub = self.create_publisher(Odometry, 'pose', ru.SAMPLE_DEPTH)
            self._pose_msg = Odometry()
            self.create_subscription(PoseWithCovarianceStamped, v['fix_topic'], self._on_fix, 50)
        self.tf_frames = {'odom': bool(v['enable_odom_tf']),
                          'map': bool(v['enable_map_tf']) and self.fusion is not None}
        self._tf_pub = None
        if any(self.tf_frames.values()):
            if TFMessage is None:
                self.get_logger().warn('no tf2_msgs here: /tf is off (on the PyPI path '
                                       'scripts/setup builds it; on apt: ros-jazzy-tf2-msgs)')
            else:
                self._tf_pub = self.create_publisher(TFMessage, '/tf', 100)
        self._diag = ru.DiagnosticReporter(self, f'{self.get_name()}: odometry', 'odometry',
                                           DIAG_PERIOD_S)
        self.create_timer(DIAG_PERIOD_S, self._publish_diagnostics, clock=ru.steady_clock())
        self._rises: dict[str, tuple[int, int]] = {}   # counter: (value seen, since when)
        self.readiness = Readiness(self, v['wait_for_nodes'] or [])
        self._rejecting = False

    def _on_joints(self, msg: JointState) -> None:
        try:
            il, ir = msg.name.index(self.joints[0]), msg.name.index(self.joints[1])
            wl, wr = msg.velocity[il], msg.velocity[ir]
        except (ValueError, IndexError):
            return                           # another robot's joints, or no velocities
        drive = (msg.effort[il], msg.effort[ir]) if len(msg.effort) > max(il, ir) else None
        wl, wr = self.rest(wl, wr, drive)
        t = msgs.stamp_to_ns(msg.header.stamp) * 1e-9      # any stamp (rclpy refuses negative ones)
        rejected = self.core.rejected
        pose = self.core.update(wl, wr, t)
        good = self.core.rejected == rejected
        poses = self._path.poses
        poses.append(msgs.pose_stamped(pose, msg.header.stamp, self.frames[0]))
        if len(poses) > self.max_poses:
            del poses[:len(poses) - self.max_poses]
        self._odom_pub.publish(msgs.odometry(
            pose, self.core.v, self.core.w, msg.header.stamp, *self.frames,
            pose_covariance=self.core.pose_covariance(),
            twist_covariance=self.core.twist_covariance()))
        if self.fusion is not None:
            if good:
                self.fusion.predict(t, wl, wr)
            self._pose_pub.publish(msgs.odometry(
                self.fusion.pose, self.core.v, self.core.w, msg.header.stamp, self.map_frame,
                self.frames[1], pose_covariance=self.fusion.pose_covariance(),
                twist_covariance=self.core.twist_covariance(), into=self._pose_msg))
        # /tf only while something listens (a tf2 buffer, rviz2, a recorder): no message
        # built and serialised for nobody in every sample.
        if self._tf_pub is not None and self._tf_pub.get_subscription_count():
            frames = []
            if self.tf_frames['odom']:
                frames.append(msgs.transform(pose, msg.header.stamp, *self.frames))
            if self.tf_frames['map']:
                frames.append(msgs.transform(frame_between(self.fusion.pose, pose),
                                             msg.header.stamp, self.map_frame, self.frames[0]))
            self._tf_pub.publish(TFMessage(transforms=frames))
        self._report_change()
        self._n += 1
        if self._n % self.every == 0:
            self._path.header.stamp = msg.header.stamp
            self._path_pub.publish(self._path)

    def _on_closed_loop(self, side: str, msg: ClosedLoop) -> None:
        """The noise a wheel's controller measures, for the covariances."""
        self.core.noise.report(side, msg.speed_noise_std_rad_s,
                               msgs.stamp_to_ns(msg.header.stamp) * 1e-9)

    def _on_fix(self, msg: PoseWithCovarianceStamped) -> None:
        if msg.header.frame_id != self.map_frame:
            self.rejected_fixes += 1
            if not self._warned_frame:
                self._warned_frame = True
                self.get_logger().warn(f'fix in frame {msg.header.frame_id!r} ignored: expected '
                                       f'{self.map_frame!r} (no TF here)')
            return
        try:
            p = msg.pose.pose
            fix = Fix.from_pose_covariance(
                msgs.stamp_to_ns(msg.header.stamp) * 1e-9,
                Pose2D(p.position.x, p.position.y, msgs.quaternion_to_yaw(p.orientation)),
                msg.pose.covariance)
        except ValueError as exc:
            self.rejected_fixes += 1
            if str(exc) != self._fix_problem:              # said once per kind, counted
                self._fix_problem = str(exc)
                self.get_logger().warn(f'fix rejected: {exc} (said once until it changes; '
                                       'counted as rejected on diagnostics)')
            return
        self._fix_problem = ''
        self.fusion.add_fix(fix)
        self._report_change()

    def _state(self) -> tuple[int, str]:
        """The level and message of the odometry's state (no numbers: those are values).
        Rejecting wheel samples, or missing some, is a state from the first one until a
        report period has gone without another."""
        now = time.monotonic_ns()
        if self._rose_recently('rejected', self.core.rejected, now):
            return ru.WARN, ('wheel samples rejected (not finite or beyond '
                             'reject_wheel_speed_rad_s)')
        if self._rose_recently('missed', self.core.missed, now):
            return ru.WARN, 'samples missing from joint_states: integrated across the gap'
        if self.fusion is None:
            return ru.OK, 'integrating wheel speeds'
        st = self.fusion.stats
        if st.fixes == 0:
            return ru.WARN, 'no fixes yet'
        gated = self.fusion.gated_for_s()
        if gated >= GATED_ERROR_S:
            return ru.ERROR, f'every fix gated as an outlier for over {GATED_ERROR_S:g} s'
        if gated >= GATED_WARN_S:
            return ru.WARN, f'every fix gated as an outlier for over {GATED_WARN_S:g} s'
        return ru.OK, 'fusing fixes' + (' (outliers gated)' if st.outliers else '')

    def _rose_recently(self, name: str, count: int, now_ns: int) -> bool:
        """Whether the counter ``name`` rose within the last report period."""
        seen, when = self._rises.get(name, (0, -(1 << 62)))
        if count != seen:
            self._rises[name] = (count, now_ns)
            return True
        return now_ns - when < DIAG_PERIOD_S * 1e9

    def _report_change(self) -> None:
        """On every sample: report at once if the state changed, with one log line when
        wheel samples start or stop being rejected (the 1 Hz timer sends the summary)."""
        if self._diag.changed(*self._state()):
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        """At once on a change of state, and once a second: the wheel samples left out,
        and the fusion's state with fixes."""
        core = self.core
        level, message = self._state()
        values = {'rejected_samples': core.rejected, 'skipped_samples': core.skipped,
                  'missed_samples': core.missed,
                  'rest_samples': self.rest.rest_samples}
        rejecting = level == ru.WARN and message.startswith('wheel samples rejected')
        if rejecting != self._rejecting:
            if rejecting:
                self.get_logger().warn(f'{message} (said once until they stop; counted as '
                                       'rejected_samples on diagnostics)')
            else:
                self.get_logger().info(f'wheel samples usable again ({core.rejected} rejected)')
            self._rejecting = rejecting
        if self.fusion is not None:
            st = self.fusion.stats
            values.update({'fixes': st.fixes, 'applied': st.applied, 'outliers': st.outliers,
                           'too_old': st.too_old, 'rejected': self.rejected_fixes,
                           'last_nis': st.last_nis, 'gated_for_s': self.fusion.gated_for_s()})
            for name, (est, std) in (self.fusion.calibration() or {}).items():
                values[name] = est
                values[f'{name}_std'] = std
        self._diag.publish(self.get_clock().now().to_msg(), level, message, values)

    def safe_stop(self) -> None:
        """On shutdown, with fixes: one line of what the filter made of them."""
        if self.fusion is None:
            return
        st, cal = self.fusion.stats, self.fusion.calibration() or {}
        self.get_logger().info(
            f'fusion: {st.applied} of {st.fixes} fixes applied, {st.outliers} outliers, '
            f'{st.too_old} too old, {self.rejected_fixes} rejected'
            + ''.join(f'; {name} {est:.5f} +- {std:.5f}' for name, (est, std) in cal.items()))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.core.reset(self.initial)
        if self.fusion is not None:
            # The rover may be anywhere: a wide prior, so that the next fix places it.
            self.fusion.reset(self.initial, known=False)
        self._path.poses = []
        response.success = True
        response.message = (f'odometry reset to ({self.initial.x:g}, {self.initial.y:g}, '
                            f'{self.initial.yaw:g})')
        return response


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(OdometryNode, args, prog='odometry')


if __name__ == '__main__':
    raise SystemExit(main())
