"""CiA 402 tables, counter arithmetic, EMCY texts and the bridge configuration (no bus)."""

from dataclasses import fields
import math

import pytest

from rmpc_controller.core.schema import ConfigError
from rmpc_controller.drive import cia402
from rmpc_controller.drive.cia402 import Command, State
from rmpc_controller.drive.config import BRIDGE_SCHEMA, BridgeConfig
from rmpc_controller.drive.elmo import describe_emcy, position_delta
from rmpc_controller.drive.od import build_object_dictionary


@pytest.mark.parametrize('statusword, state', [
    (0x0000, State.NOT_READY_TO_SWITCH_ON),
    (0x0040, State.SWITCH_ON_DISABLED),
    (0x0250, State.SWITCH_ON_DISABLED),  # remote + voltage bits do not matter
    (0x0021, State.READY_TO_SWITCH_ON),
    (0x0031, State.READY_TO_SWITCH_ON),
    (0x0023, State.SWITCHED_ON),
    (0x0027, State.OPERATION_ENABLED),
    (0x1637, State.OPERATION_ENABLED),
    (0x0007, State.QUICK_STOP_ACTIVE),
    (0x0017, State.QUICK_STOP_ACTIVE),
    (0x000F, State.FAULT_REACTION_ACTIVE),
    (0x0008, State.FAULT),
    (0x0238, State.FAULT),
])
def test_decode_state_masks(statusword, state):
    assert cia402.decode_state(statusword) is state


def test_decode_state_rejects_unknown_patterns():
    with pytest.raises(cia402.UnknownStatuswordError, match='0x0001'):
        cia402.decode_state(0x0001)


@pytest.mark.parametrize('state', list(State))
def test_state_bits_decode_to_their_state(state):
    assert cia402.decode_state(cia402.STATE_BITS[state]) is state


@pytest.mark.parametrize('controlword, command', [
    (0x0006, Command.SHUTDOWN), (0x0007, Command.SWITCH_ON),
    (0x000F, Command.ENABLE_OPERATION), (0x0000, Command.DISABLE_VOLTAGE),
    (0x0002, Command.QUICK_STOP), (0x000B, Command.QUICK_STOP),
    (0x0085, Command.DISABLE_VOLTAGE), (0x008F, Command.ENABLE_OPERATION),
])
def test_decode_command(controlword, command):
    assert cia402.decode_command(controlword) is command


def test_transition_numbers_are_the_specs():
    numbers = sorted({n for _, n in cia402.TRANSITIONS.values()})
    assert numbers == [2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 16]
    assert cia402.TRANSITIONS[(State.SWITCH_ON_DISABLED, Command.SHUTDOWN)] == (
        State.READY_TO_SWITCH_ON, 2)
    assert cia402.FAULT_RESET_TRANSITION[2] == 15


@pytest.mark.parametrize('target', sorted(cia402.PATHS))
@pytest.mark.parametrize('start', [State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON,
                                   State.SWITCHED_ON, State.OPERATION_ENABLED,
                                   State.QUICK_STOP_ACTIVE])
def test_routes_reach_their_target_through_the_transition_table(target, start):
    route, done = cia402.PATHS[target]
    state = start
    for _ in range(6):
        if state in done:
            break
        command, number = route[state]
        if state is State.QUICK_STOP_ACTIVE and number == 0:
            state = State.SWITCH_ON_DISABLED  # automatic 12 once the ramp is done
            continue
        state, made = cia402.TRANSITIONS[(state, command)]
        assert made == number
    assert state in done


@pytest.mark.parametrize('new, old, delta', [
    (10, 5, 5), (5, 10, -5),
    (-(2**31) + 99, 2**31 - 1, 100),  # forward across +2**31
    (2**31 - 1, -(2**31) + 99, -100),  # backward across it
    (2**31 - 1, -(2**31), -1),
])
def test_position_delta_is_wraparound_safe(new, old, delta):
    assert position_delta(new, old) == delta


@pytest.mark.parametrize('code, text', [(0x2310, 'continuous over-current'),
                                        (0x8130, 'life guard or heartbeat error'),
                                        (0x0000, 'error reset / no error'),
                                        (0xFF42, 'device specific'), (0x4321, 'temperature')])
def test_describe_emcy(code, text):
    assert describe_emcy(code) == text


def test_config_schema_and_fields_agree():
    assert {f.name for f in fields(BridgeConfig)} == set(BRIDGE_SCHEMA)
    cfg = BridgeConfig()
    assert cfg.counts_per_motor_turn == 8192
    assert cfg.counts_per_metre == pytest.approx(8192 * 85.33 / (2 * math.pi * 0.195))


@pytest.mark.parametrize('key, value, match', [
    ('wheel_radius', -0.1, r'wheel_radius \(=-0.1\) must be a finite number in \[0.01, 2\]'),
    ('wheel_radius', math.nan, r'wheel_radius \(=nan\)'),
    ('left_node_id', 0, r'left_node_id \(=0\) must be an integer in \[1, 127\]'),
    ('left_node_id', 1.5, r'left_node_id \(=1.5\)'),
    ('left_sign', 0, r'left_sign \(=0\) must be one of -1, 1'),
    ('auto_enable', 1, r'auto_enable \(=1\) must be true or false'),
    ('pose_covariance_diagonal', [1.0], r'pose_covariance_diagonal .* list of 6'),
    ('right_node_id', 1, r'right_node_id \(=1\) must differ'),
    ('master_node_id', 2, r'master_node_id \(=2\) must differ'),
    ('tpdo_timeout', 0.05, r'tpdo_timeout \(=0.05\) must be in \[0.0005, sync_period'),
    ('consumer_heartbeat_time', 0.05, r'consumer_heartbeat_time \(=0.05\) must be >'),
    ('drive_heartbeat_timeout', 0.05, r'drive_heartbeat_timeout \(=0.05\) must be >'),
])
def test_config_rejects_bad_values_with_name_and_range(key, value, match):
    with pytest.raises(ConfigError, match=match):
        BridgeConfig(**{key: value})


def test_config_rejects_unknown_keys():
    with pytest.raises(ConfigError, match=r"unknown .*\(s\) \['wheel_radus'\]"):
        BridgeConfig.from_dict({'wheel_radus': 0.2})


def test_object_dictionary_covers_the_bridge():
    od = build_object_dictionary(5)
    for index in (0x1000, 0x1006, 0x1016, 0x1017, 0x1018, 0x1400, 0x1600, 0x1800, 0x1A00,
                  0x1801, 0x1A01, 0x6007, 0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C,
                  0x6077, 0x6083, 0x6084, 0x6085, 0x60FF):
        assert index in od
    assert od[0x1400][1].default == 0x205 and od[0x1801][1].default == 0x80000285
    with pytest.raises(ValueError, match=r'node_id \(=0\) must be in \[1...127\]'):
        build_object_dictionary(0)


def test_every_target_has_a_route_and_shows_its_name():
    assert set(cia402.PATHS) == set(cia402.Target)
    assert cia402.Target('quick_stop') is cia402.Target.QUICK_STOP
    assert str(cia402.Target.ENABLED) == 'enabled' and f'{cia402.Target.OFF}' == 'off'
    with pytest.raises(ValueError):
        cia402.Target('on')
