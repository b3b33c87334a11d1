"""The docs stay true: the README's size and commands, links and anchors, no work history.

Light enough for the quick loop: files are read, and the only child processes are one
``--help`` per console script the README shows (cached), which parses its arguments and exits.
"""

import functools
import os
from pathlib import Path
import re
import shlex
import subprocess
import sys

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
README = REPO / 'README.md'
DOCS = sorted((REPO / 'docs').glob('*.md'))
MARKDOWN = [README, REPO / 'CHANGELOG.md', *DOCS]
README_MAX_LINES = 350
#: commands of the system, ROS 2 and the shell, shown but not checked (but ``ros2 run`` /
#: ``ros2 launch`` of this package and the files ``python`` runs)
SYSTEM = {'ros2', 'colcon', 'source', 'git', 'pip', 'sudo', 'cd', 'mkdir', 'touch', 'rosdep',
          'python', 'python3', 'export', 'echo', 'for', 'do', 'done'}
SEPARATORS = {'&&', '||', ';', '|'}
PACKAGE = 'rmpc_controller'

ISSUE = re.compile(r'\bissues?\s*#?\d+', re.I)
WORK_ROUND = re.compile(
    r'\b(?:rounds?\s+of\s+work'
    r'|(?:second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth)\s+rounds?'
    r'|(?:round|session)\s+\d+'
    r'|(?:first|second|third|fourth|fifth|later|earlier|previous|last|next|this)\s+sessions?'
    r'|work\s+items?)\b', re.I)


def console_scripts() -> dict[str, tuple[str, str]]:
    """Return setup.py's console scripts: name -> (module, function)."""
    text = (REPO / 'setup.py').read_text()
    found = re.findall(r"'(\w+) = ([\w.]+):(\w+)'", text)
    assert found, 'no console_scripts found in setup.py'
    return {name: (module, func) for name, module, func in found}


SCRIPTS = console_scripts()
#: the ROS nodes take ROS arguments only (their --help would start a node)
NODES = {name for name, (module, _) in SCRIPTS.items() if module.startswith(f'{PACKAGE}.ros.')}


def strip_code(text: str) -> tuple[str, list[str]]:
    """Return the text without fenced code blocks, and the blocks' contents."""
    blocks = re.findall(r'^```[^\n]*\n(.*?)^```', text, re.S | re.M)
    return re.sub(r'^```[^\n]*\n.*?^```', '', text, flags=re.S | re.M), blocks


def block_commands(block: str) -> list[list[str]]:
    """Return the commands of a code block as token lists (continuation lines joined)."""
    lines: list[str] = []
    for line in block.splitlines():
        if line[:1].isspace() and lines:
            lines[-1] += ' ' + line.strip()
        elif line.strip():
            lines.append(line)
    commands = []
    for line in lines:
        tokens = shlex.split(line, comments=True)
        command: list[str] = []
        for token in tokens + [';']:
            if token in SEPARATORS:
                if command:
                    commands.append(command)
                command = []
            else:
                command.append(token)
    return commands


def readme_commands() -> list[list[str]]:
    """Return every command the README shows: its code blocks and inline commands."""
    prose, blocks = strip_code(README.read_text())
    commands = [c for b in blocks for c in block_commands(b)]
    for span in re.findall(r'`([^`]+)`', prose):
        words = span.split()
        first = words[0] if words else ''
        if script_name(first) in SCRIPTS or (first.startswith(('scripts/', '.ci/'))
                                             and not first.endswith('/')):
            commands.append(words)
    return commands


def options(tokens: list[str]) -> list[str]:
    """Return the ``--options`` of a command (none after ``--ros-args``)."""
    out = []
    for token in tokens[1:]:
        token = token.strip('[]')
        if token == '--ros-args':
            break
        if token.startswith('--'):
            out.append(token.split('=')[0])
    return out


def has_option(text: str, option: str) -> bool:
    """Return whether ``option`` appears in ``text`` as a whole word."""
    return re.search(rf'(?<![\w-]){re.escape(option)}(?![\w-])', text) is not None


def script_name(word: str) -> str:
    """Return the console script or command a command word names (``.venv/bin/`` dropped)."""
    return word[len('.venv/bin/'):] if word.startswith('.venv/bin/') else word


@functools.lru_cache(maxsize=None)
def help_text(name: str) -> str:
    """Return ``<name> --help`` of a console script of this tree (run once per script)."""
    module, func = SCRIPTS[name]
    code = (f'import sys; sys.argv = [{name!r}, "--help"]; '
            f'from {module} import {func}; sys.exit({func}())')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (str(REPO), os.environ.get('PYTHONPATH', '')) if p))
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120, env=env, cwd=REPO)
    assert proc.returncode == 0, f'{name} --help failed:\n{proc.stderr[-2000:]}'
    return proc.stdout


def check_command(tokens: list[str]) -> list[str]:
    """Return what is wrong with one command (its program and, for files, its options)."""
    name = script_name(tokens[0])
    if name in SYSTEM:
        verb, package, what = (tokens[1:4] + ['', '', ''])[:3]
        if name == 'ros2' and verb == 'run' and package == PACKAGE:
            return [] if what in SCRIPTS else [f'ros2 run: no console script {what!r}']
        if name == 'ros2' and verb == 'launch' and package == PACKAGE:
            launch = REPO / 'launch' / what
            return [] if launch.is_file() else [f'ros2 launch: no file {launch}']
        if name.startswith('python') and len(tokens) > 1 and tokens[1].endswith('.py'):
            return [] if (REPO / tokens[1]).is_file() else [f'no file {tokens[1]}']
        return []
    if name in SCRIPTS:
        if name in NODES:
            return [f'{name}: {o} (a node takes ROS arguments only)' for o in options(tokens)]
        return []   # options: test_readme_console_script_options_parse
    path = REPO / name
    if '/' not in name or not path.is_file():
        return [f'{" ".join(tokens)}: {name} is no console script of setup.py nor a file']
    text = path.read_text()
    return [f'{name}: {o} not in the script' for o in options(tokens) if not has_option(text, o)]


COMMANDS = readme_commands()
SHOWN = sorted({script_name(c[0]) for c in COMMANDS if script_name(c[0]) in SCRIPTS} - NODES)


def test_readme_is_at_most_350_lines():
    n = len(README.read_text().splitlines())
    assert n <= README_MAX_LINES, f'README.md has {n} lines (at most {README_MAX_LINES})'


def test_readme_commands_exist():
    assert COMMANDS, 'no command found in the README'
    wrong = [w for c in COMMANDS for w in check_command(c)]
    assert not wrong, '\n'.join(wrong)


@pytest.mark.parametrize('name', SHOWN)
def test_readme_console_script_options_parse(name):
    used = sorted({o for c in COMMANDS if script_name(c[0]) == name for o in options(c)})
    if not used:
        return
    text = help_text(name)
    missing = [o for o in used if not has_option(text, o)]
    assert not missing, f'{name} --help does not know {missing}'


def slug(heading: str) -> str:
    """Return GitHub's anchor of a heading (before duplicates get their -N)."""
    text = re.sub(r'\[([^\]]*)\]\([^)]*\)', r'\1', heading)
    text = re.sub(r'[^\w\- ]', '', text.strip().lower())
    return text.replace(' ', '-')


def anchors(path: Path) -> set[str]:
    """Return the anchors of a markdown file's headings."""
    prose, _ = strip_code(path.read_text())
    seen: dict[str, int] = {}
    out = set()
    for m in re.finditer(r'^#{1,6}\s+(.*?)\s*#*\s*$', prose, re.M):
        base = slug(m.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f'{base}-{n}')
    return out


def links(path: Path) -> list[str]:
    """Return the targets of the links and images of a markdown file (not in code)."""
    prose, _ = strip_code(path.read_text())
    prose = re.sub(r'`[^`]*`', '', prose)
    return re.findall(r'!?\[[^\]]*\]\(([^)\s]+)(?:\s+"[^"]*")?\)', prose)


@pytest.mark.parametrize('path', MARKDOWN, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_and_anchors_resolve(path):
    wrong = []
    for target in links(path):
        if re.match(r'^[a-z][a-z0-9+.-]*:', target):   # http:, https:, mailto:
            continue
        file, _, anchor = target.partition('#')
        dest = (path.parent / file).resolve() if file else path
        rel = dest.relative_to(REPO).as_posix() if dest.is_relative_to(REPO) else str(dest)
        if not dest.exists():
            wrong.append(f'{target}: no file {rel}')
            continue
        if anchor and anchor not in anchors(dest):
            wrong.append(f'{target}: no heading #{anchor} in {rel}')
    assert not wrong, '\n'.join(wrong)


@pytest.mark.parametrize('path', MARKDOWN, ids=lambda p: str(p.relative_to(REPO)))
def test_no_issue_numbers_or_work_rounds(path):
    text = path.read_text()
    found = ISSUE.findall(text) + WORK_ROUND.findall(text)
    assert not found, f'{path.name} names issues or rounds of work: {found}'


def test_the_patterns_catch_work_history_and_spare_maths():
    # the examples are split so that a search of the repository does not find them here
    for words in (('issue', '13'), ('Issue', '#4'), ('the third', 'round'),
                  ('two rounds of', 'work'), ('a later', 'session'), ('round', '2'),
                  ('work', 'item')):
        bad = ' '.join(words)
        assert ISSUE.search(bad) or WORK_ROUND.search(bad), bad
    for fine in ('round(x, 3)', 'rounding error', 'around the goal', 'a roundtrip on /tf',
                 'the fastest of 3 interleaved rounds', 'joins for the next round',
                 'the issue is the timeout'):
        assert not (ISSUE.search(fine) or WORK_ROUND.search(fine)), fine


def test_the_robot_files_differ_only_in_comments():
    # the README says so: the controller and drive parameters are the same for both robots
    rob1, rob2 = (yaml.safe_load((REPO / 'config' / f'{r}.yaml').read_text())
                  for r in ('rob1', 'rob2'))
    assert rob1 == rob2
    text = README.read_text()
    assert 'same for both robots' in text and 'config/scenarios.yaml' in text


def test_generated_sections_keep_their_markers():
    faults = (REPO / 'docs' / 'faults.md').read_text()
    for marker in ('faults', 'soak'):
        assert re.search(rf'<!-- {marker} -->\n.*<!-- /{marker} -->', faults, re.S), marker
    assert 'rmpc_faults --soak 60' in faults
