"""The one parameter schema (core.schema): checks, messages, configs built from it."""

from dataclasses import dataclass
import math
from typing import ClassVar

import pytest

from rmpc_controller.core.config import ControllerConfig
from rmpc_controller.core.robot import RobotConfig
from rmpc_controller.core.schema import Config, ConfigError, Param, param, schema_of
from rmpc_controller.drive.config import BRIDGE_SCHEMA, BridgeConfig


@pytest.mark.parametrize('p, value, out', [
    (Param(True, ''), False, False),
    (Param(1, '', lo=0, hi=3), 2.0, 2),
    (Param(1, '', lo=0, hi=3, lo_open=True), 3, 3),
    (Param(0.5, '', lo=0.0, hi=1.0), 1, 1.0),
    (Param('a', '', choices=('a', 'b')), 'b', 'b'),
    (Param(1, '', choices=(-1, 1)), -1.0, -1),
    (Param('', ''), '', ''),
    (Param((1.0, 2.0), '', length=2, lo=0.0), [3, 4.5], (3.0, 4.5)),
    (Param(('x',), ''), ['a', 'b'], ('a', 'b')),
])
def test_values_are_accepted_and_converted(p, value, out):
    got = p.check('k', value)
    assert got == out and type(got) is type(out)


@pytest.mark.parametrize('p, value, match', [
    (Param(True, ''), 1, r'k \(=1\) must be true or false$'),
    (Param(1, '', lo=0, hi=3), 1.5, r'k \(=1.5\) must be an integer in \[0, 3\]$'),
    (Param(1, '', lo=0, hi=3), True, r'k \(=True\) must be an integer'),
    (Param(1, '', lo=0, hi=3), math.inf, r'k \(=inf\) must be an integer'),
    (Param(1, '', lo=0, hi=3, lo_open=True), 0, r'k \(=0\) must be an integer in \(0, 3\]$'),
    (Param(1, '', lo=0, hi=3), 4, r'k \(=4\) must be an integer in \[0, 3\]$'),
    (Param(0.5, '', lo=0.0), math.nan, r'k \(=nan\) must be a finite number in \[0, inf\]$'),
    (Param(0.5, '', hi=1.0), math.inf, r'k \(=inf\) must be a finite number in \[-inf, 1\]'),
    (Param(0.5, ''), '0.5', r"k \(='0.5'\) must be a finite number"),
    (Param('a', '', choices=('a', 'b')), 'c', r"k \(='c'\) must be one of 'a', 'b'$"),
    (Param(1, '', choices=(-1, 1)), 0, r'k \(=0\) must be one of -1, 1$'),
    (Param('a', '', nonempty=True), '', r"k \(=''\) must be a non-empty string$"),
    (Param('a', ''), 3, r'k \(=3\) must be a string$'),
    (Param((1.0, 2.0), '', length=2, lo=0.0), [1.0], r'must be a list of 2 finite numbers in \[0'),
    (Param((1.0, 2.0), '', length=2, lo=0.0), [1.0, -1.0], r'list of 2 finite numbers'),
    (Param((1.0, 2.0), '', length=2), [1.0, math.nan], r'list of 2 finite numbers$'),
    (Param((1.0, 2.0), '', length=2), 'ab', r'list of 2 finite numbers$'),
    (Param((1.0, 2.0), '', length=2), [True, 1.0], r'list of 2 finite numbers$'),
    (Param(('x',), ''), ['a', 1], r'must be a list of strings$'),
    (Param(('x',), '', nonempty=True), [], r'must be a non-empty list of strings$'),
])
def test_bad_values_name_the_parameter_value_and_range(p, value, match):
    with pytest.raises(ConfigError, match=match):
        p.check('k', value)


def test_a_default_outside_its_range_or_an_empty_list_default_is_a_definition_error():
    with pytest.raises(ConfigError, match=r'default \(=5\) must be an integer in \[0, 3\]'):
        Param(5, '', lo=0, hi=3)
    with pytest.raises(TypeError, match='non-empty default'):
        Param((), '')


@dataclass(frozen=True)
class _Cfg(Config):
    a: int = param(1, 'an int', lo=0, hi=3)
    b: float = param(0.5, 'a float', lo=0.0, hi=1.0)
    c: tuple[float, ...] = param((1.0,), 'a list', length=1)

    KIND: ClassVar[str] = 'test'

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.a > 2 and self.b > 0.9:
            raise ConfigError(f'b (={self.b}) must be <= 0.9 when a > 2')


def test_config_checks_fields_then_its_own_rules_and_rejects_unknown_keys():
    c = _Cfg.from_dict({'a': 2.0, 'c': [3]})
    assert (c.a, c.b, c.c) == (2, 0.5, (3.0,)) and type(c.a) is int
    assert _Cfg.from_dict({'b': 0.25}, base=c) == _Cfg(a=2, b=0.25, c=(3.0,))
    assert c.to_dict() == {'a': 2, 'b': 0.5, 'c': (3.0,)}
    assert list(_Cfg.schema()) == ['a', 'b', 'c'] == list(schema_of(c))
    with pytest.raises(ConfigError, match=r'a \(=4\) must be an integer in \[0, 3\]'):
        _Cfg(a=4)
    with pytest.raises(ConfigError, match=r'b \(=1.0\) must be <= 0.9'):
        _Cfg(a=3, b=1.0)
    with pytest.raises(ConfigError, match=r"unknown test parameter\(s\) \['d'\]; allowed: "
                                          r"\['a', 'b', 'c'\]"):
        _Cfg.from_dict({'d': 1})


def test_a_field_whose_annotation_is_not_its_defaults_type_is_refused():
    @dataclass(frozen=True)
    class Bad(Config):
        gain: float = param(1, 'an int default on a float field')

    with pytest.raises(TypeError, match='Bad.gain: annotation float but default 1 is a int'):
        Bad()

    @dataclass(frozen=True)
    class Plain(Config):
        x: int = 1

    with pytest.raises(TypeError, match=r'Plain.x must be a param\(...\) field'):
        Plain()


@pytest.mark.parametrize('cls', [ControllerConfig, RobotConfig, BridgeConfig])
def test_every_config_is_built_from_the_one_schema(cls):
    schema = cls.schema()
    assert schema and all(isinstance(p, Param) for p in schema.values())
    default = cls()
    assert all(getattr(default, n) == p.default for n, p in schema.items())
    for name, p in schema.items():
        if p.kind in (int, float) and p.choices is None and p.hi is not None:
            with pytest.raises(ConfigError, match=rf'^{name} \(=.*\) must be .* in [\[(].*\]'):
                cls.from_dict({name: p.hi + 1})


def test_bridge_schema_is_the_fields_of_bridge_config():
    assert BRIDGE_SCHEMA == BridgeConfig.schema()
    assert BridgeConfig().pose_covariance_diagonal == BRIDGE_SCHEMA[
        'pose_covariance_diagonal'].default
