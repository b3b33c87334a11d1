"""Validation of the controller / robot configuration and of scenarios.yaml."""

import math

import pytest

from rmpc_controller.core.config import (
    ConfigError,
    ControllerConfig,
    RobotConfig,
    controller_schema,
    paper_config,
)
from rmpc_controller.tools import scenarios

NUMERIC = [(name, spec) for name, spec in controller_schema().items()
           if spec.kind in (int, float) and spec.choices is None]
CHOICES = [(name, spec) for name, spec in controller_schema().items()
           if spec.choices is not None]


def test_defaults_are_the_papers_bounds_and_weights():
    c = ControllerConfig()
    assert (c.period, c.u1_max, c.u2_max, c.du1_max, c.du2_max) == (0.1, 0.5, 7.57, 0.833, 2.0)
    assert (c.q_x1, c.r_u1, c.q_xi1, c.q_xi2, c.r_u2) == (0.1,) * 5
    assert c.xi_max == pytest.approx(10 * math.sqrt(2))
    p = paper_config()
    assert (p.n1, p.nu1, p.n2, p.nu2, p.heading_mode, p.scaling) == (3, 2, 3, 2, 'paper', 'none')


@pytest.mark.parametrize('name, spec', NUMERIC)
def test_out_of_range_values_are_rejected_with_name_and_range(name, spec):
    bad = [math.nan, math.inf, 'x']
    if spec.lo is not None:
        bad.append(spec.lo if spec.lo_open else spec.lo - 1)
    if spec.hi is not None:
        bad.append(spec.hi + 1)
    for value in bad:
        with pytest.raises(ConfigError, match=rf'{name} \(=.*\) must be .* in [\[(]'):
            ControllerConfig.from_dict({name: value})


@pytest.mark.parametrize('name, spec', CHOICES)
def test_unknown_choices_are_rejected(name, spec):
    with pytest.raises(ConfigError, match=rf"{name} \(='bogus'\) must be one of"):
        ControllerConfig.from_dict({name: 'bogus'})


@pytest.mark.parametrize('data, match', [
    ({'nu1': 6, 'n1': 5}, r'nu1 \(=6\) must be in \[1, n1 = 5\]'),
    ({'nu2': 9, 'n2': 8}, r'nu2 \(=9\) must be in \[1, n2 = 8\]'),
    ({'excitation_lambda': 0.0}, r'excitation_lambda \(=0\) must be nonzero'),
    ({'n1': 2.5}, r'n1 \(=2.5\) must be an integer'),
    ({'q_x1': -0.1}, r'q_x1 \(=-0.1\) must be a finite number in \(0'),
    ({'r_u2': 0.0}, r'r_u2 \(=0.0\) must be a finite number in \(0'),
    ({'velocity_constraint': 'yes'}, r'velocity_constraint .* must be true or false'),
    ({'horizon': 3}, r"unknown controller parameter\(s\) \['horizon'\]"),
])
def test_inconsistent_or_unknown_values(data, match):
    with pytest.raises(ConfigError, match=match):
        ControllerConfig.from_dict(data)


def test_robot_config_validation():
    assert RobotConfig().wheel_radius == 0.195
    with pytest.raises(ConfigError, match=r'wheel_radius \(=-1.0\) must be'):
        RobotConfig(wheel_radius=-1.0)
    with pytest.raises(ConfigError, match=r"unknown robot parameter\(s\) \['wheels'\]"):
        RobotConfig.from_dict({'wheels': 2})


def test_scenarios_yaml_loads_with_the_papers_values():
    data = scenarios.load()
    sc = data['scenarios']
    assert sorted(sc) == ['fig6', 'fig7', 'fig8', 'fig9']
    assert sc['fig6'].start == (3.0, 2.0, 0.0)
    assert sc['fig6'].paper == {'lambda': 1.2, 'alpha': 0.62}
    assert sc['fig7'].paper == {'lambda': 1.05, 'alpha': 0.2}
    assert sc['fig8'].paper == sc['fig9'].paper == {'lambda': 1.1, 'alpha': 0.04}
    assert sc['fig7'].start[2] == pytest.approx(-math.pi / 3)
    assert (sc['fig6'].robot.mass, sc['fig7'].robot.mass) == (85.0, 121.0)


@pytest.mark.parametrize('text, match', [
    ('bogus: 1\n', r"unknown key\(s\) \['bogus'\]"),
    ('robots: {r: {mass: 1}}\nscenarios: {s: {robot: r, start: [0, 0, 0], paper: '
     '{lambda: 1, alpha: 1}, color: red}}\nrandom_starts: '
     '{robot: r, xy_max: 1}\n', r'scenario s: unknown key'),
    ('robots: {r: {mass: 1}}\nscenarios: {s: {robot: q, start: [0, 0, 0], paper: '
     '{lambda: 1, alpha: 1}}}\nrandom_starts: '
     '{robot: r, xy_max: 1}\n', r"robot \(='q'\) must be one of"),
    ('robots: {r: {mass: -1}}\nscenarios: {}\nrandom_starts: {}\n', r'mass \(=-1'),
    ('robots: {r: {mass: 1}}\nscenarios: {}\nrandom_starts: {robot: r, xy_max: 1, tuned: '
     '{lambda: 1, alpha: 1}}\n', r"random_starts: 'tuned' was dropped: .*config/<robot>.yaml"),
    ('robots: {r: {mass: 1}}\nscenarios: {s: {robot: r, start: [0, 0, 0], paper: {lambda: 1, '
     'alpha: 1}, tuned: {lambda: 1, alpha: 1}}}\nrandom_starts: {robot: r, xy_max: 1}\n',
     r"scenario s: 'tuned' was dropped"),
    ('controller: {}\nrobots: {r: {mass: 1}}\nscenarios: {}\nrandom_starts: {robot: r, '
     'xy_max: 1}\n', r"'controller' was dropped: .*rmpc_node section"),
    ('robots: {r: {mass: 1}}\nscenarios: {}\nrandom_starts: {robot: r, xy_max: 0}\n',
     r'xy_max \(=0\) must be a number in \(0, 1000\]'),
])
def test_bad_scenario_files(tmp_path, text, match):
    path = tmp_path / 'scenarios.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        scenarios.load(path)
