"""rmpc_controller.core is numpy-only: importing it must not pull in ROS, CAN or plotting."""

from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]
CORE = REPO / 'rmpc_controller' / 'core'
FORBIDDEN = ('rclpy', 'can', 'canopen', 'matplotlib', 'rosbags')
MODULES = ['rmpc_controller.core'] + sorted(
    f'rmpc_controller.core.{p.stem}' for p in CORE.glob('*.py') if p.stem != '__init__'
)

CHECK = """
import importlib, sys
importlib.import_module(sys.argv[1])
forbidden = sys.argv[2].split(',')
loaded = sorted(m for m in forbidden if m in sys.modules)
if loaded:
    sys.exit('importing %s loaded: %s' % (sys.argv[1], ', '.join(loaded)))
"""


def test_core_has_modules():
    assert (CORE / '__init__.py').is_file()
    assert len(MODULES) > 1


@pytest.mark.parametrize('module', MODULES)
def test_core_module_imports_without_ros_can_or_plotting(module):
    proc = subprocess.run(
        [sys.executable, '-c', CHECK, module, ','.join(FORBIDDEN)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
