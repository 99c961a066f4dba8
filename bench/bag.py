#!/usr/bin/env python3
"""Bag benchmark: run with ``scripts/bench bag [--runs N]``.

In one run:

* **What recording costs the mission.** Alternating, the in-process mission
  (``mission.run_mission``) with no bag (only the topics the record is built
  from are heard) and with ``mission.mcap`` (every topic of the graph): wall time, the
  lock step's steady ms per tick, and the bag's size; then the time
  ``mission_report`` takes to rebuild the record and summary from the bag.
* **Which library writes the bag.** The messages of one mission's bag (raw
  CDR, as recorded), written three ways and read back: mcap with zstd chunks
  (what the mission writes), mcap uncompressed (rosbag2's default), and
  rosbags' rosbag2 writer (a folder: metadata.yaml and an .mcap), if rosbags is
  importable (it is not in the lock: ``pip install rosbags`` in a scratch venv
  to compare); write time, size, read time, and whether every message comes
  back byte for byte.  And decoding: mcap-ros2-support (pure Python, from the
  schemas in the bag) against rclpy's ``deserialize_message``, on the same
  2000 messages (``test/test_bag.py`` checks that the two agree field by field).
* **Where recording's time goes.** Messages a tick recorded, against those the
  mission hears without a bag; and a profile of one recording mission (own
  time: mcap's writer, the recorder and its log, the rest).

Writes results/bench_bag.json.
"""

import argparse
import cProfile
import sys
import tempfile
import time
from pathlib import Path

import numpy as np  # noqa: E402
from _common import ROOT, profile_shares, write_result  # noqa: E402  (the network rule)


def mission(bag: bool) -> dict:
    from pip_rover_sim.mission import prepare, run_mission
    from pip_rover_sim.mission_report import read_bag, report
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        setup = prepare(ROOT / 'config' / 'rover.yaml', {}, out)
        t = time.monotonic()
        o = run_mission(setup, in_process=True, out=out, bag=out / 'mission.mcap' if bag else None)
        wall = time.monotonic() - t
        row = {'wall_s': wall, 'ms_per_tick': 1e3 * (wall - o.start_wall_s) / o.samples,
               'samples': o.samples}
        if bag:
            path = out / 'mission.mcap'
            row['bag_mb'] = path.stat().st_size / 1e6
            t = time.monotonic()
            log, meta, _lost = read_bag(path)
            _rec, summary = report(log, meta)
            row['report_s'] = time.monotonic() - t
            row['same_summary'] = summary == o.summary
    return row


def recorded(path: Path) -> list[tuple[str, str, bytes, int]]:
    from pip_rover_sim.bag import read_messages
    return list(read_messages(path))


def write_bag(msgs, path: Path, compressed: bool) -> None:
    """The project's own writer (``bag.BagWriter``), with or without zstd chunks."""
    from pip_rover_sim.bag import BagWriter
    with BagWriter(path, compressed=compressed) as w:
        for topic, type_name, data, t in msgs:
            if not w.has_topic(topic):
                w.add_topic(topic, type_name)
            w.write(topic, data, t)


def read_bag_bytes(path: Path) -> list[bytes]:
    from pip_rover_sim.bag import read_messages
    return [data for _topic, _type, data, _t in read_messages(path)]


def write_rosbags(msgs, folder: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    from pip_rover_sim.bag import message_definition
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(folder, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for topic, type_name, data, t in msgs:
            if topic not in conns:
                if type_name not in store.types:
                    store.register(get_types_from_msg(message_definition(type_name), type_name))
                conns[topic] = w.add_connection(topic, type_name, typestore=store)
            w.write(conns[topic], t, data)


def read_rosbags(folder: Path) -> list[bytes]:
    from rosbags.rosbag2 import Reader
    with Reader(folder) as r:
        return [bytes(raw) for _c, _t, raw in r.messages()]


def size(path: Path) -> float:
    return (sum(p.stat().st_size for p in path.rglob('*') if p.is_file()) if path.is_dir()
            else path.stat().st_size) / 1e6


def libraries(msgs, repeats: int) -> dict:
    want = [d for _topic, _type, d, _t in msgs]
    ways = {'mcap, zstd chunks (the mission\'s)': (lambda p: write_bag(msgs, p, True),
                                                read_bag_bytes),
            'mcap, uncompressed': (lambda p: write_bag(msgs, p, False), read_bag_bytes)}
    try:
        import rosbags  # noqa: F401
        ways['rosbags (rosbag2 folder, uncompressed mcap)'] = (lambda p: write_rosbags(msgs, p),
                                                               read_rosbags)
    except ImportError:
        print('bench: rosbags is not installed here: its row is skipped', flush=True)
    out = {}
    for name, (write, read) in ways.items():
        w_s, r_s, ok = [], [], True
        for i in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / f'b{i}' if 'rosbags' in name else Path(tmp) / f'b{i}.mcap'
                t = time.monotonic()
                write(path)
                w_s.append(time.monotonic() - t)
                t = time.monotonic()
                back = read(path)
                r_s.append(time.monotonic() - t)
                ok &= back == want
                mb = size(path)
        out[name] = {'write_s_median': float(np.median(w_s)), 'read_s_median': float(np.median(r_s)),
                     'mb': mb, 'byte_exact': ok}
        print(f'bench: {name}: write {out[name]["write_s_median"]:.3f} s, {mb:.2f} MB, read '
              f'{out[name]["read_s_median"]:.3f} s, byte-exact {ok}', flush=True)
    return out


def decoders(bag: Path, count: int) -> dict:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import deserialize_message

    from pip_rover_sim.record import message_class
    with open(bag, 'rb') as fh:
        items = []
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            items.append((schema, channel, message))
            if len(items) >= count:
                break
    factory = DecoderFactory()
    t = time.monotonic()
    for schema, channel, message in items:
        factory.decoder_for(channel.message_encoding, schema)(message.data)
    mcap_s = time.monotonic() - t
    t = time.monotonic()
    for s, _c, m in items:
        deserialize_message(m.data, message_class(s.name))
    rclpy_s = time.monotonic() - t
    return {'messages': len(items), 'mcap_ros2_support_s': mcap_s, 'rclpy_s': rclpy_s}


def profile_recording() -> dict:
    """Where a recording mission's time goes (cProfile, own time): mcap's writer, the
    recorder and its log, the rest."""
    from pip_rover_sim.mission import prepare, run_mission
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        setup = prepare(ROOT / 'config' / 'rover.yaml', {}, out)
        prof.enable()
        run_mission(setup, in_process=True, out=out, bag=out / 'mission.mcap')
        prof.disable()

    def group_of(path: str, func: str) -> str:
        if '/mcap/' in path or 'zstandard' in path or 'zstd' in func:
            return 'mcap writer (records, chunks, zstd)'
        if path.endswith(('record.py', 'bag.py', 'mission_report.py')):
            return 'the recorder and its log'
        return 'the rest (the graph, rclpy, DDS)'
    return profile_shares(prof, group_of)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=3)
    args = ap.parse_args()
    rows: dict[str, list] = {'no bag': [], 'bag': []}
    for i in range(args.runs):
        for key in ('no bag', 'bag'):
            rows[key].append(mission(key == 'bag'))
        a, b = rows['no bag'][-1], rows['bag'][-1]
        print(f'bench: round {i + 1}: no bag {a["wall_s"]:.2f} s ({a["ms_per_tick"]:.2f} ms/tick), '
              f'bag {b["wall_s"]:.2f} s ({b["ms_per_tick"]:.2f} ms/tick, {b["bag_mb"]:.2f} MB); '
              f'report from the bag {b["report_s"]:.2f} s, same summary {b["same_summary"]}',
              flush=True)
    result: dict = {'runs': args.runs}
    for key, rs in rows.items():
        result[key] = {f: float(np.median([r[f] for r in rs])) for f in rs[0] if f != 'same_summary'}
    result['bag']['same_summary'] = all(r['same_summary'] for r in rows['bag'])
    result['ms_per_tick_ratio_bag_to_none'] = (result['bag']['ms_per_tick']
                                               / result['no bag']['ms_per_tick'])
    from pip_rover_sim.mission import prepare, run_mission
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        run_mission(prepare(ROOT / 'config' / 'rover.yaml', {}, out), in_process=True, out=out,
                    bag=out / 'mission.mcap')
        msgs = recorded(out / 'mission.mcap')
        result['messages'] = len(msgs)
        result['topics'] = len({m[0] for m in msgs})
        from pip_rover_sim.mission_report import LOG_TOPICS
        ticks = sum(1 for m in msgs if m[0] == '/clock')
        result['messages_per_tick'] = {
            'recorded': len(msgs) / ticks,
            'heard without a bag': sum(1 for m in msgs if m[0] in LOG_TOPICS) / ticks}
        result['libraries'] = libraries(msgs, args.runs)
        result['decoding'] = decoders(out / 'mission.mcap', 2000)
    d = result['decoding']
    print(f'bench: decoding {d["messages"]} messages: mcap-ros2-support {d["mcap_ros2_support_s"]:.3f} s, '
          f'rclpy {d["rclpy_s"]:.3f} s', flush=True)
    result['profile_recording'] = profile_recording()
    print(f'bench: a recording mission\'s profile: {result["profile_recording"]}', flush=True)
    write_result('bag', result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
