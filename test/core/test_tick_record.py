"""The tick record: frozen, one view per robot, and the ``~/debug`` row and layout from it."""

import dataclasses
from pathlib import Path
import re

import numpy as np
import pytest

from rmpc_controller.core.config import ControllerConfig
from rmpc_controller.core.record import (
    DEBUG_COLUMNS,
    DEBUG_LABELS,
    RobotSolution,
    RobotTick,
    SubsystemSolution,
    TickRecord,
    debug_layout_markdown,
)
from rmpc_controller.core.rmpc import RMPC

README = Path(__file__).resolve().parents[2] / 'README.md'
#: the labels bags recorded so far carry (rmpc_plot reads them by name): change deliberately
LABELS = ('t', 'x1', 'xi1', 'xi2', 'u1', 'u2', 'du1', 'du2', 'd1', 'd2_1', 'd2_2',
          'excitation', 'v', 'omega', 'iterations1', 'iterations2', 'residual1', 'residual2',
          'solve_time1', 'solve_time2', 'tick_time', 'fallback1', 'fallback2',
          'prediction_error', 'rearms')
STARTS = np.array([[3.0, 2.0, 0.0], [-1.0, 1.0, 1.5], [0.5, -2.0, -2.0]])


@pytest.fixture(scope='module')
def rec():
    ctrl = RMPC(ControllerConfig(solver='osqp', robust='paper'), batch=len(STARTS))
    ctrl.reset(STARTS)
    ctrl.step(STARTS)
    return ctrl.step(STARTS * 0.9)


def test_step_returns_a_frozen_record_embedding_the_subsystem_solutions(rec):
    assert isinstance(rec, TickRecord) and rec.batch == len(STARTS)
    assert isinstance(rec.sub1, SubsystemSolution) and isinstance(rec.sub2, SubsystemSolution)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.v = np.zeros(3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.sub1.iterations = np.zeros(3)
    # d1, d2 are the disturbance part of the plans (paper mode)
    np.testing.assert_array_equal(rec.d1, rec.sub1.z[:, rec.sub1.qp.nu])
    np.testing.assert_array_equal(rec.d2, rec.sub2.z[:, rec.sub2.qp.nu:rec.sub2.qp.nu + 2])


def test_the_robot_view_has_the_records_names_and_robot_is_values(rec):
    assert [f.name for f in dataclasses.fields(RobotTick)] == \
        [f.name for f in dataclasses.fields(TickRecord)]
    sub_names = {f.name for f in dataclasses.fields(SubsystemSolution)} - {'next_warm'}
    assert {f.name for f in dataclasses.fields(RobotSolution)} == sub_names
    for i in range(rec.batch):
        r = rec.robot(i)
        for f in dataclasses.fields(TickRecord):
            whole, one = getattr(rec, f.name), getattr(r, f.name)
            if f.name in ('sub1', 'sub2'):
                assert isinstance(one, RobotSolution)
                for g in sub_names - {'qp', 'solve_time'}:
                    np.testing.assert_array_equal(getattr(one, g), getattr(whole, g)[i])
                assert one.solve_time == whole.solve_time
                np.testing.assert_array_equal(one.qp.H, whole.qp.H[i:i + 1])
            elif f.name in ('t', 'tick_time'):
                assert one == whole
            else:
                np.testing.assert_array_equal(one, whole[i])


def test_debug_row_is_built_from_the_record(rec):
    assert DEBUG_LABELS == LABELS
    assert len(set(DEBUG_LABELS)) == len(DEBUG_COLUMNS)
    r = rec.robot(1)
    row = dict(zip(DEBUG_LABELS, r.debug_row()))
    assert all(isinstance(v, float) for v in row.values())
    assert row['t'] == rec.t and row['tick_time'] == rec.tick_time
    assert row['v'] == rec.v[1] and row['xi2'] == rec.xi2[1]
    assert row['d2_1'] == rec.d2[1, 0] and row['d2_2'] == rec.d2[1, 1]
    assert row['iterations2'] == rec.sub2.iterations[1]
    assert row['fallback1'] == float(rec.sub1.fallback[1])
    assert row['solve_time1'] == rec.sub1.solve_time
    assert row['rearms'] == rec.rearms[1]


def test_debug_array_message_carries_the_labels_and_the_row(rec):
    pytest.importorskip('std_msgs')
    from rmpc_controller.ros.conversions import debug_array
    msg = debug_array(rec.robot(0))
    assert msg.layout.dim[0].label == ','.join(DEBUG_LABELS)
    assert msg.layout.dim[0].size == len(DEBUG_LABELS)
    assert list(msg.data) == rec.robot(0).debug_row()


def test_readme_debug_layout_is_the_generated_one():
    text = README.read_text()
    m = re.search(r'<!-- debug -->\n(.*?)<!-- /debug -->', text, re.S)
    assert m, 'README.md lacks the <!-- debug --> section'
    assert m.group(1) == debug_layout_markdown(), \
        'README ~/debug layout is stale: run python -m rmpc_controller.core.record'
