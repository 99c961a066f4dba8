"""The README and docs/ run as written: their path (b) command blocks, in order, in a
temporary directory.

Every ``bash`` and ``console`` block starts with a marker line that says which path it
needs (README, *Two environments*). The blocks marked ``# path (b)`` or ``# both paths``
run here; ``# path (a)`` and ``# U12`` blocks cannot (no apt ROS, no LabJack), but each
path (a) block must be followed by a path (b) block that has its ``ros2 run`` lines as
executables run by name. A ``yaml`` block whose first line is ``# <file>.yaml`` is that
file, written before the blocks after it run. A console block's printed output is checked
against what the command prints (a line ending in ``...`` is a prefix); a bash block
says with ``# expect: TEXT`` lines what its output (stdout and stderr) must hold, so
that every block that runs checks what it printed, not only how it exited.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from helpers import ROOT, own_domain_env

README = ROOT / 'README.md'
#: The documents whose blocks run, in the order they run (each doc's files, such as a
#: model file a later block reads, are written before its later blocks).
DOCUMENTS = [README] + [ROOT / 'docs' / f'{name}.md' for name in (
    'design', 'nodes', 'bags', 'tracking', 'tdc', 'robustness', 'figures', 'benchmarks',
    'labjack', 'limits')]
MARKERS = ('# path (a)', '# path (b)', '# both paths', '# U12')
RUNNABLE = ('# path (b)', '# both paths')
BLOCK_TIMEOUT_S = 300


@dataclass(frozen=True)
class Block:
    lang: str
    line: int          # the document's line of the opening fence
    lines: tuple[str, ...]
    doc: str = 'README.md'

    @property
    def marker(self) -> str:
        first = self.lines[0].strip() if self.lines else ''
        return next((m for m in MARKERS if first == m or first.startswith(m + ' ')
                     or first.startswith(m + ':')), '')

    @property
    def label(self) -> str:
        return f'{self.doc} line {self.line} ({self.lang}, {self.marker or "no marker"})'


def readme_blocks(text: str, doc: str = 'README.md') -> list[Block]:
    """Every fenced block, dedented by its fence's indentation (blocks inside list items)."""
    blocks, lines = [], text.splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r'^(\s*)```(\w*)\s*$', lines[i])
        if not m:
            i += 1
            continue
        indent, lang, start = len(m.group(1)), m.group(2), i
        body = []
        i += 1
        while i < len(lines) and lines[i].strip() != '```':
            body.append(lines[i][indent:] if lines[i][:indent].strip() == '' else lines[i])
            i += 1
        blocks.append(Block(lang, start + 1, tuple(body), doc))
        i += 1
    return blocks


BLOCKS = [b for d in DOCUMENTS for b in readme_blocks(d.read_text(), str(d.relative_to(ROOT)))]
COMMAND_BLOCKS = [b for b in BLOCKS if b.lang in ('bash', 'console')]


def test_every_document_of_docs_is_run():
    assert sorted(DOCUMENTS[1:]) == sorted((ROOT / 'docs').glob('*.md'))


def logical_lines(block: Block) -> list[str]:
    """The block's commands: continuations joined, trailing comments and blank lines dropped."""
    out, pending = [], ''
    for raw in block.lines[1:]:
        line = re.sub(r'\s{2,}#.*$', '', raw).rstrip()
        if line.endswith('\\'):
            pending += line[:-1].strip() + ' '
            continue
        line = (pending + line.strip()).strip()
        pending = ''
        if line and not line.startswith('#'):
            out.append(line)
    return out


def test_the_readme_has_runnable_blocks():
    runnable = [b for b in COMMAND_BLOCKS if b.marker in RUNNABLE]
    assert len(runnable) >= 6, [b.label for b in runnable]


def expected_output(block: Block) -> list[str]:
    """The ``# expect: TEXT`` lines of a bash block: what its output must contain."""
    return [line.strip()[len('# expect:'):].strip() for line in block.lines[1:]
            if line.strip().startswith('# expect:')]


@pytest.mark.parametrize('block', [b for b in COMMAND_BLOCKS if b.marker in RUNNABLE],
                         ids=lambda b: block_id(b))
def test_every_block_that_runs_checks_what_it_prints(block):
    if block.lang == 'bash':
        assert expected_output(block), f'{block.label}: no `# expect: TEXT` line'
    else:
        assert any(printed for _, printed in console_commands(block)), \
            f'{block.label}: no command of it shows its output'


def block_id(b: Block) -> str:
    return f'{Path(b.doc).stem}-line{b.line}'


@pytest.mark.parametrize('block', COMMAND_BLOCKS, ids=block_id)
def test_every_command_block_says_which_path_it_needs(block):
    assert block.marker, f'{block.label}: the first line must be one of {MARKERS}'


@pytest.mark.parametrize('block', [b for b in COMMAND_BLOCKS if b.marker in RUNNABLE],
                         ids=block_id)
def test_no_ros2_command_on_path_b(block):
    commands = [c.removeprefix('$ ') for c in logical_lines(block)]
    assert not [c for c in commands if re.match(r'^(\S+=\S+\s+)*ros2\s', c)], block.label


@pytest.mark.parametrize('index', [i for i, b in enumerate(COMMAND_BLOCKS) if b.marker == '# path (a)'],
                         ids=lambda i: block_id(COMMAND_BLOCKS[i]))
def test_a_path_a_block_is_followed_by_its_path_b_equivalent(index):
    block = COMMAND_BLOCKS[index]
    assert index + 1 < len(COMMAND_BLOCKS) and COMMAND_BLOCKS[index + 1].doc == block.doc, \
        f'{block.label}: no block follows it in its document'
    after = COMMAND_BLOCKS[index + 1]
    assert after.marker == '# path (b)', f'{block.label}: the next block ({after.label}) is not path (b)'
    b_lines = set(logical_lines(after))
    for command in logical_lines(block):
        m = re.match(r'^ros2 run (\S+) (\S+)(.*)$', command)
        if m:   # `ros2 run PKG EXE ARGS` is `EXE ARGS` on path (b), after source scripts/env.sh
            by_name = f'{m.group(2)}{m.group(3)}'
            assert by_name in b_lines, f'{block.label}: path (b) lacks {by_name!r}'


# --- running the blocks --------------------------------------------------------------------


@pytest.fixture(scope='module')
def workdir(tmp_path_factory):
    """A temporary directory that looks like the repository root to the README's commands."""
    work = tmp_path_factory.mktemp('readme')
    for name in ('scripts', 'config', 'examples'):
        (work / name).symlink_to(ROOT / name)
    return work


def run_shell(script: str, cwd: Path) -> subprocess.CompletedProcess:
    """``script`` in bash after ``source scripts/env.sh``, in its own process group, which is
    ended afterwards whatever the script left in the background."""
    env = own_domain_env(15)
    proc = subprocess.Popen(['bash', '-c', f'set -eo pipefail\nsource scripts/env.sh\n{script}'],
                            cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=BLOCK_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        out, err = '', f'timed out after {BLOCK_TIMEOUT_S} s'
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                continue
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def console_commands(block: Block) -> list[tuple[str, list[str]]]:
    """(command, the output lines the README prints for it) for each ``$ `` line."""
    pairs: list[tuple[str, list[str]]] = []
    for line in block.lines[1:]:
        if line.startswith('$ '):
            pairs.append((line[2:], []))
        elif pairs and line.strip():
            pairs[-1][1].append(line)
    return pairs


def printed_line_found(expected: str, actual: str) -> bool:
    norm = lambda s: ' '.join(s.split())
    want = norm(expected)
    lines = [norm(a) for a in actual.splitlines()]
    if want.endswith('...'):
        return any(a.startswith(want[:-3].rstrip(' ,')) for a in lines)
    return want in lines


def runnable_steps() -> list[tuple[Block, str, list[str]]]:
    """The README's runnable steps in order: a file to write, a shell block, or a console command."""
    steps = []
    for b in BLOCKS:
        if b.lang == 'yaml' and b.lines and re.match(r'^# [\w.-]+\.ya?ml$', b.lines[0]):
            steps.append((b, 'file', list(b.lines)))
        elif b.lang == 'bash' and b.marker in RUNNABLE:
            steps.append((b, '\n'.join(b.lines[1:]), expected_output(b)))
        elif b.lang == 'console' and b.marker in RUNNABLE:
            steps.extend((b, cmd, printed) for cmd, printed in console_commands(b))
    return steps


STEPS = runnable_steps()


@pytest.mark.ros
@pytest.mark.processes
def test_the_readme_runs_on_path_b(workdir):
    """Every runnable step, in order, in one test: a later step reads what an earlier one
    wrote (a file block's file; a CSV that an experiment recorded, which another
    document's step identifies from), so the steps share one process and one directory
    whichever xdist worker runs them (the conftest starts this test first: it is the
    suite's longest)."""
    for step in STEPS:
        run_step(step, workdir)


def run_step(step: tuple[Block, str, list[str]], workdir: Path) -> None:
    """One step: write its file, or run its block or command and check what it printed."""
    block, script, printed = step
    if script == 'file':
        (workdir / printed[0][2:].strip()).write_text('\n'.join(printed[1:]) + '\n')
        return
    done = run_shell(script, workdir)
    assert done.returncode == 0, (f'{block.label}: `{script}` exited {done.returncode}\n'
                                  f'{done.stderr[-3000:]}')
    if block.lang == 'bash':
        output = done.stdout + done.stderr
        for text in printed:
            assert text in output, (f'{block.label}: expected {text!r} in the output:\n'
                                    f'{output[-3000:]}')
        return
    for line in printed:
        assert printed_line_found(line, done.stdout), (
            f'{block.label}: the README prints {line!r}, the command printed:\n{done.stdout}')


#: Words that tell a history (issue numbers, commit ids, what the code used to do): the
#: README, docs/, the code and the tests say what the code does (the history is
#: CHANGELOG.md's).  Built from parts so that this file does not match itself.
HISTORY = re.compile('|'.join([r'issue [0-9]+', 'the ' + 'card', r'at commit [0-9a-f]{7}',
                               'no ' + 'longer', 'the old ' + 'code', 'used ' + 'to be']),
                     re.IGNORECASE)


def test_no_history_in_the_readme_docs_code_or_tests():
    files = [README, *sorted((ROOT / 'docs').rglob('*.md'))] + sorted(
        p for d in ('src', 'test') for p in (ROOT / d).rglob('*')
        if p.suffix in ('.py', '.md', '.msg', '.yaml', '.xml', '.txt') and p.is_file())
    found = [f'{p.relative_to(ROOT)}:{i}: {line.strip()}'
             for p in files for i, line in enumerate(p.read_text().splitlines(), 1)
             if HISTORY.search(line)]
    assert not found, '\n'.join(found)
