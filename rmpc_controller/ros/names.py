"""Names under a namespace: frame prefixes, parameter-file sections, per-robot identities.

Several robots share one DDS domain when every topic and service of a node is relative (its
namespace then tells the robots apart), its frames carry a prefix, and its diagnostics name
the node's fully qualified name. The rules here follow ros2_control's diff_drive_controller
(``tf_frame_prefix_enable``, ``tf_frame_prefix``) and rcl's parameter files (section keys
``/**``, ``/**/node``, ``/ns/node``, ``node``; ``*`` one name, ``**`` any number of them).
"""

from __future__ import annotations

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
    declared = set(declared) | {'use_sim_time'}   # rclpy's own parameter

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


def hardware_id(fully_qualified_name: str, device: str) -> str:
    """Return a diagnostics hardware_id unique per robot: the namespace, then the device."""
    namespace = fully_qualified_name.rsplit('/', 1)[0].strip('/')
    return f'{namespace}/{device}' if namespace else device


__all__ = ['frame_prefix', 'hardware_id', 'names_in_file', 'params_files', 'section_matches',
           'unused_params_files', 'warn_unused_params_files']
