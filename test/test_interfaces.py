"""pip_rover_interfaces: its messages' type hashes, built the same way on both paths.

A type's RIHS01 hash is a function of its type description alone: its own fields and
those of every type it uses (REP-2011).  Two oracles, neither the code under test:

* the hash recomputed here from the generated description, by REP-2011's rule (the
  description without default values, as compact JSON with ``', '`` and ``': '``,
  through SHA-256), equals the hash rosidl wrote and the one the middleware
  advertises for a live publisher;
* every type the messages use is described exactly as the installed Jazzy package of
  that type describes it (std_msgs, geometry_msgs, builtin_interfaces), so on the apt
  path, with the same ``.msg`` text and the same Jazzy packages, the hashes are the same.
"""

import copy
import hashlib
import json
from pathlib import Path

import pytest

from helpers import ROOT

MESSAGES = sorted(p.stem for p in (ROOT / 'src' / 'pip_rover_interfaces' / 'msg').glob('*.msg'))


def description(type_name: str) -> dict:
    """The installed ``share/<pkg>/msg/<Name>.json`` that rosidl generated for a type."""
    from ament_index_python.packages import get_package_share_directory
    pkg, _, name = type_name.split('/')
    return json.loads((Path(get_package_share_directory(pkg)) / 'msg' / f'{name}.json').read_text())


def rihs01(type_description_msg: dict) -> str:
    """REP-2011's RIHS01 hash of a type description (``type_description_msg``)."""
    hashable = copy.deepcopy(type_description_msg)
    for td in [hashable['type_description'], *hashable['referenced_type_descriptions']]:
        for field in td['fields']:
            del field['default_value']
    text = json.dumps(hashable, ensure_ascii=True, allow_nan=False, indent=None,
                      separators=(', ', ': '), sort_keys=False)
    return 'RIHS01_' + hashlib.sha256(text.encode('utf-8')).hexdigest()


def test_the_package_has_the_messages_the_graph_uses():
    assert MESSAGES == ['ClosedLoop', 'IOStatistics', 'LockStep', 'NodeReady', 'PlanSample',
                        'PlanStatus']


@pytest.mark.parametrize('name', MESSAGES)
def test_the_hash_is_rep_2011s_of_the_generated_description(name):
    d = description(f'pip_rover_interfaces/msg/{name}')
    own = {h['type_name']: h['hash_string'] for h in d['type_hashes']}
    assert rihs01(d['type_description_msg']) == own[f'pip_rover_interfaces/msg/{name}']
    # The oracle can fail: one field's name changed changes the hash.
    changed = copy.deepcopy(d['type_description_msg'])
    changed['type_description']['fields'][0]['name'] += '_'
    assert rihs01(changed) != own[f'pip_rover_interfaces/msg/{name}']


@pytest.mark.parametrize('name', MESSAGES)
def test_every_type_used_is_described_as_jazzys_own_package_describes_it(name):
    d = description(f'pip_rover_interfaces/msg/{name}')['type_description_msg']
    used = d['referenced_type_descriptions']
    assert used, 'every message carries a std_msgs/Header'
    for td in used:
        own = description(td['type_name'])['type_description_msg']['type_description']
        assert td == own, td['type_name']


@pytest.mark.ros
def test_the_middleware_advertises_the_same_hashes(ros_context):
    from pip_rover_interfaces import msg as interfaces
    from rclpy.node import Node
    node = Node('interfaces_hash_probe', context=ros_context)
    try:
        for name in MESSAGES:
            node.create_publisher(getattr(interfaces, name), f'hash_probe_{name}', 1)
            info = node.get_publishers_info_by_topic(f'/hash_probe_{name}')
            d = description(f'pip_rover_interfaces/msg/{name}')
            assert str(info[0].topic_type_hash) == d['type_hashes'][0]['hash_string'], name
    finally:
        node.destroy_node()
