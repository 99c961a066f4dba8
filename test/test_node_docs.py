"""docs/nodes/<node>.md are generated: their parameter tables are the specs', their
topic tables what the nodes hold, and a page that differs is found."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from helpers import ROOT, own_domain_env
from pip_rover_sim.node_docs import BEGIN, END, NODES, parameter_table, renamed_of, spec_of

PAGES = ROOT / 'docs' / 'nodes'


def block(page: str, name: str) -> str:
    m = re.search(re.escape(BEGIN.format(name)) + r'\n(.*?)\n' + re.escape(END), page, re.S)
    assert m, f'no block {name}'
    return m.group(1)


def test_every_executable_node_has_its_page():
    assert sorted(p.stem for p in PAGES.glob('*.md')) == sorted(d.executable for d in NODES)
    assert {d.executable for d in NODES} == {'rover_sim', 'pip_controller', 'path_planner',
                                             'odometry', 'twist_to_wheels', 'wheel_io',
                                             'prbs_experiment'}


@pytest.mark.parametrize('doc', NODES, ids=lambda d: d.executable)
def test_a_pages_parameter_table_is_its_nodes_spec(doc):
    page = (PAGES / f'{doc.executable}.md').read_text()
    table = block(page, 'parameters')
    assert table == parameter_table(spec_of(doc), renamed_of(doc))
    for p in spec_of(doc):
        assert f'| `{p.name}` |' in table
    for heading in ('## Topics and services', '## Parameters', '## Diagnostics'):
        assert heading in page


@pytest.mark.ros
@pytest.mark.processes
def test_the_pages_are_what_the_nodes_give_and_a_stale_one_is_found(tmp_path):
    """scripts/docs --check starts every node and compares; a page with a row changed
    by hand is named, exit 1."""
    env = own_domain_env(48)
    done = subprocess.run([str(ROOT / 'scripts' / 'docs'), '--check'], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert 'docs: 7 pages checked' in done.stdout
    pages = tmp_path / 'nodes'
    shutil.copytree(PAGES, pages)
    odometry = pages / 'odometry.md'
    odometry.write_text(odometry.read_text().replace('keep last 100 ', 'keep last 10 '))
    done = subprocess.run([str(ROOT / 'scripts' / 'docs'), '--check', '--dir', str(pages)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == (f'docs: {odometry} differ from the code: '
                                                    f'run scripts/docs')
