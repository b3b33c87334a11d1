"""Names under a namespace: frame prefixes, parameter-file sections, per-robot identities.

Several robots share one DDS domain when every topic and service of a node is relative (its
namespace then tells the robots apart), its frames carry a prefix, and its diagnostics name
the node's fully qualified name. The rules here follow ros2_control's diff_drive_controller
(``tf_frame_prefix_enable``, ``tf_frame_prefix``) and rcl's parameter files (section keys
``/**``, ``/**/node``, ``/ns/node``, ``node``; ``*`` one name, ``**`` any number of them).
"""

from __future__ import annotations

import difflib
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Iterable, Sequence

import yaml


def frame_prefix(enable: bool, prefix: str, namespace: str) -> str:
    """Return the prefix of the node's frame ids (diff_drive_controller's rule).

    Off (``enable`` false): ``''``. On: ``prefix``, or the node's ``namespace`` when
    ``prefix`` is empty; without a leading ``/`` and with a trailing one, so that under
    ``/rob1`` the odometry frame ``odom`` becomes ``rob1/odom``, and under ``/`` it stays
    ``odom``.
    """
    if not enable:
        return ''
    tf_prefix = (prefix or namespace).strip('/')
    return tf_prefix + '/' if tf_prefix else ''


def section_matches(key: str, fully_qualified_name: str) -> bool:
    """Return whether the parameter-file section ``key`` applies to the node (rcl's rule)."""
    if key == '/**':
        return True
    want = [s for s in key.strip('/').split('/') if s]
    have = [s for s in fully_qualified_name.strip('/').split('/') if s]

    def match(i: int, j: int) -> bool:
        if i == len(want):
            return j == len(have)
        if want[i] == '**':
            return any(match(i + 1, k) for k in range(j, len(have) + 1))
        return j < len(have) and fnmatchcase(have[j], want[i]) and match(i + 1, j + 1)
    return match(0, 0)


def params_files(argv: Iterable[str] | None) -> list[str]:
    """Return the ``--params-file`` arguments of a command line's ``--ros-args`` part."""
    out, ros, args = [], False, list(argv or ())
    for i, arg in enumerate(args):
        if arg == '--ros-args':
            ros = True
        elif arg == '--':
            ros = False
        elif ros and arg == '--params-file' and i + 1 < len(args):
            out.append(args[i + 1])
    return out


def names_in_file(path: str, fully_qualified_name: str) -> set[str]:
    """Return the parameter names that the file gives the node (empty if unreadable)."""
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError):
        return set()
    names: set[str] = set()
    if not isinstance(data, dict):
        return names
    for key, section in data.items():
        if isinstance(section, dict) and section_matches(str(key), fully_qualified_name):
            names.update(_flatten(section.get('ros__parameters') or {}))
    return names


def _flatten(params: dict, prefix: str = '') -> set[str]:
    out: set[str] = set()
    for name, value in params.items():
        full = f'{prefix}{name}'
        if isinstance(value, dict):
            out |= _flatten(value, full + '.')
        else:
            out.add(full)
    return out


def unused_params_files(argv: Sequence[str] | None, fully_qualified_name: str,
                        declared: Iterable[str]) -> list[str]:
    """Return the ``--params-file`` files of ``argv`` giving none of ``declared``."""
    declared = set(declared) | ROS_OWN   # rclpy's own parameters

    def gives(name: str) -> bool:
        return name in declared or name.startswith('qos_overrides.')
    return [f for f in params_files(argv)
            if not any(gives(n) for n in names_in_file(f, fully_qualified_name))]


def warn_unused_params_files(node, declared: Iterable[str],
                             cli_args: Sequence[str] | None = None) -> list[str]:
    """Warn (and return the files) when a ``--params-file`` gave the node none of its parameters.

    The files come from the process's command line (``sys.argv``, as rclpy's global
    arguments) and the node's own ``cli_args``. A section keyed by the bare node name does not
    apply under a namespace: the warning says so, and names the file and the node.
    """
    import sys
    fqn = node.get_fully_qualified_name()
    argv = [*sys.argv, *(cli_args or ())]
    unused = unused_params_files(argv, fqn, declared)
    for f in unused:
        node.get_logger().warning(
            f'parameter file {f} gives {fqn} none of its parameters: no section of it '
            f"matches the node (key it '/**/{node.get_name()}:' to apply under any "
            'namespace); every parameter keeps its default')
    return unused


#: parameters every node has that no schema of ours declares (rclpy's own)
ROS_OWN = frozenset({'use_sim_time', 'start_type_description_service'})
#: parameters that were renamed: old name -> new name (named in the message of an old file)
RENAMED = {'u1_max': 'omega_max'}


def _known(name: str, declared: set[str]) -> bool:
    return name in declared or name in ROS_OWN or name.startswith('qos_overrides.')


def _names_the_node(key: str, node_name: str) -> bool:
    """Whether a section key names the node itself (its last part is not a wildcard)."""
    last = key.strip('/').rsplit('/', 1)[-1]
    return bool(last) and not any(c in last for c in '*?[') and last == node_name


def unknown_params(argv: Sequence[str] | None, fully_qualified_name: str,
                   declared: Iterable[str], known_anywhere: Iterable[str] = ()) -> list[str]:
    """Return a message for each key of the node's parameter-file sections it does not declare.

    A section that names the node (``/**/rmpc_node``, ``/rob1/rmpc_node``, ``rmpc_node``)
    may hold only the node's parameters; a wildcard section (``/**``, ``/**/*``) applies to
    every node, so a key in it is refused only when it is no node's (``known_anywhere``).
    Each message names the file, the section, the key and the nearest declared name.
    ``use_sim_time`` and ``qos_overrides.*`` are rclpy's and always allowed.  A file that
    cannot be read or parsed is a message too.
    """
    declared = set(declared)
    anywhere = declared | set(known_anywhere)
    node_name = fully_qualified_name.rsplit('/', 1)[-1]
    out = []
    for path in params_files(argv):
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            out.append(f'parameter file {path}: cannot be read as YAML: '
                       f'{str(e).splitlines()[0]}')
            continue
        if not isinstance(data, dict):
            out.append(f'parameter file {path}: not a mapping of node sections')
            continue
        for key, section in data.items():
            if not isinstance(section, dict) or not section_matches(str(key),
                                                                    fully_qualified_name):
                continue
            own = _names_the_node(str(key), node_name)
            for name in sorted(_flatten(section.get('ros__parameters') or {})):
                if _known(name, declared if own else anywhere):
                    continue
                near = difflib.get_close_matches(name, sorted(declared), n=1, cutoff=0.6)
                if RENAMED.get(name) in declared:
                    hint = f"; it was renamed '{RENAMED[name]}'"
                else:
                    hint = f"; did you mean '{near[0]}'?" if near else ''
                out.append(f"parameter file {path}, section '{key}': '{name}' is not a "
                           f'parameter of {fully_qualified_name}{hint}')
    return out


def hardware_id(fully_qualified_name: str, device: str) -> str:
    """Return a diagnostics hardware_id unique per robot: the namespace, then the device."""
    namespace = fully_qualified_name.rsplit('/', 1)[0].strip('/')
    return f'{namespace}/{device}' if namespace else device


__all__ = ['RENAMED', 'ROS_OWN', 'frame_prefix', 'hardware_id', 'names_in_file', 'params_files',
           'section_matches', 'unknown_params', 'unused_params_files',
           'warn_unused_params_files']
