"""``prbs_experiment``: open-loop PRBS excitation of the wheels, recorded for ``identify``.

In place of the controllers it answers every ``wheel/<side>/speed`` sample
with the next PRBS value on ``wheel/<side>/command`` (stamped with the sample it
answers, as a controller does), against rover_sim or wheel_io alike, and records
u and y at every sample.  When the sequence ends it commands 0, writes the CSV
atomically and exits.

CSV columns: ``k, t`` (t = k / sample_rate_hz), then per wheel
``u_<side>_percent, y_<side>_rad_s, y_<side>_rpm``.  For example::

    identify prbs.csv --input u_right_percent --output y_right_rpm --orders 1:2 1:2 1:2
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState

from pip_rover_common import msgs
from pip_rover_common import ros_util as ru
from pip_rover_common.fileio import writable_dir
from pip_rover_common.params import JOINT_NAMES, SAMPLE_RATE_HZ, build, rows

from .ident import PRBSSpec, prbs
from .ident.data import write_csv_atomic

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

P = ru.Param
#: The node's one parameter spec (all fixed at start: the experiment is planned once).
PARAMETERS: list[ru.Param] = [
    P('wheels', ['left', 'right'], 'wheels to excite', fixed=True),
    SAMPLE_RATE_HZ,
    *rows(PRBSSpec, 'prbs.'),
    P('output_csv', 'prbs.csv', 'where the record is written (its directory must exist)',
      fixed=True),
]


class PRBSExperimentNode(Node):
    """Drive the wheels with a PRBS and record; ``finished`` turns true when written."""

    def __init__(self, node_name: str = 'prbs_experiment', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = ru.declare_spec(self, PARAMETERS)
        self.wheels = list(v['wheels'])
        if not self.wheels or any(w not in ('left', 'right') for w in self.wheels):
            raise ValueError(f'wheels must be a non-empty list of left/right, found {self.wheels}')
        self.spec = build(PRBSSpec, v, 'prbs.')
        base = prbs(self.spec)
        # The right wheel gets the same sequence a quarter of a period later: both are
        # equally exciting, and the rover does not just drive straight.
        shift = (2 ** self.spec.nbits - 1) * self.spec.clock_period // 4
        self.inputs = {'left': base, 'right': np.roll(base, shift)}
        self.rate = float(v['sample_rate_hz'])
        self.output_csv = v['output_csv']
        # Checked now, not when the experiment is over and its record would be lost.
        writable_dir(self.output_csv)
        self.records: dict[str, list[tuple[float, float]]] = {w: [] for w in self.wheels}
        self.finished = False
        self._pubs = {w: self.create_publisher(JointState, f'wheel/{w}/command', 10)
                      for w in self.wheels}
        joints = dict(zip(('left', 'right'), JOINT_NAMES.default, strict=True))
        self._commands = {w: msgs.WheelMessage(joints[w], 'effort') for w in self.wheels}
        self._last = {w: 0 for w in self.wheels}            # stamp of the newest sample
        for w in self.wheels:
            self.create_subscription(JointState, f'wheel/{w}/speed',
                                     lambda m, w=w: self._on_speed(w, m), 10)
        self._next_report = 0.1
        self.get_logger().info(f'PRBS on {self.wheels}: {self.spec.length} samples '
                               f'({self.spec.length / self.rate:.1f} s), writing {self.output_csv}')

    def _command(self, wheel: str, u: float) -> None:
        self._pubs[wheel].publish(self._commands[wheel](self._last[wheel], u))

    def _on_speed(self, wheel: str, msg: JointState) -> None:
        got = msgs.wheel_value(msg, 'velocity')
        if got is None:
            return
        joint, stamp, y = got
        self._last[wheel] = stamp
        if joint and joint != self._commands[wheel].msg.name[0]:
            self._commands[wheel].msg.name = [joint]      # answer in the I/O node's joint name
        rec = self.records[wheel]
        k = len(rec)
        u_seq = self.inputs[wheel]
        if k >= u_seq.size:
            self._command(wheel, 0.0)
            if not self.finished and all(len(r) >= u_seq.size for r in self.records.values()):
                self._write()
            return
        u = float(u_seq[k])
        self._command(wheel, u)
        rec.append((u, y))
        done = min(len(r) for r in self.records.values()) / u_seq.size
        if done >= self._next_report:
            self.get_logger().info(f'PRBS {100 * done:.0f} %')
            self._next_report += 0.1

    def _write(self) -> None:
        n = min(len(r) for r in self.records.values())
        header = ['k', 't']
        for w in self.wheels:
            header += [f'u_{w}_percent', f'y_{w}_rad_s', f'y_{w}_rpm']
        rows = []
        for k in range(n):
            row: list[float] = [k, k / self.rate]
            for w in self.wheels:
                u, y = self.records[w][k]
                row += [u, y, y * RPM_PER_RAD_S]
            rows.append(row)
        write_csv_atomic(self.output_csv, header, rows)
        self.get_logger().info(f'wrote {n} samples to {self.output_csv}')
        self.finished = True

    def safe_stop(self) -> None:
        for w in self.wheels:
            self._command(w, 0.0)


def main(args: Sequence[str] | None = None) -> int:
    return ru.run_node(PRBSExperimentNode, args, prog='prbs_experiment')


if __name__ == '__main__':
    raise SystemExit(main())
