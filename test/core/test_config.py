"""Validation of the controller / robot configuration and of scenarios.yaml."""

import math

import pytest

from rmpc_controller.core.config import (
    ConfigError,
    ControllerConfig,
    controller_schema,
    paper_config,
)
from rmpc_controller.core.robot import RobotConfig
from rmpc_controller.tools import scenarios

NUMERIC = [(name, spec) for name, spec in controller_schema().items()
           if spec.kind in (int, float) and spec.choices is None]
CHOICES = [(name, spec) for name, spec in controller_schema().items()
           if spec.choices is not None]


def test_defaults_are_the_papers_bounds_and_weights():
    c = ControllerConfig()
    assert (c.period, c.omega_max, c.u2_max, c.du1_max, c.du2_max) == (0.1, 0.5, 7.57, 0.833, 2.0)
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
    ({'align_exit_lateral': 0.1, 'align_max_lateral': 0.08},
     r'align_max_lateral \(=0.08\) must be in \[align_exit_lateral = 0.1, 10\]'),
    ({'hold_q_lateral': -1.0}, r'hold_q_lateral \(=-1.0\) must be a finite number in \[0'),
])
def test_inconsistent_or_unknown_values(data, match):
    with pytest.raises(ConfigError, match=match):
        ControllerConfig.from_dict(data)


def test_robot_config_validation():
    assert RobotConfig().wheel_radius == 0.195
    rob2 = scenarios.robot_config('rob2', {'mass': 121.0})
    bridge = scenarios.robot_params('rob2')['rmpc_can_bridge']
    assert (rob2.wheel_radius, rob2.encoder_lines, rob2.omega_max, rob2.mass) == (
        bridge['wheel_radius'], bridge['encoder_lines'], bridge['omega_max'], 121.0)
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
    ('robots: {rob1: {mass: 1}}\nscenarios: {s: {robot: rob1, start: [0, 0, 0], paper: '
     '{lambda: 1, alpha: 1}, color: red}}\nrandom_starts: '
     '{robot: rob1, xy_max: 1}\n', r'scenario s: unknown key'),
    ('robots: {rob1: {mass: 1}}\nscenarios: {s: {robot: q, start: [0, 0, 0], paper: '
     '{lambda: 1, alpha: 1}}}\nrandom_starts: '
     '{robot: rob1, xy_max: 1}\n', r"robot \(='q'\) must be one of"),
    ('robots: {rob1: {mass: -1}}\nscenarios: {}\nrandom_starts: {}\n', r'mass \(=-1'),
    # a robot is its parameter file (config/<name>.yaml): scenarios.yaml adds only the mass
    ('robots: {nobot: {mass: 1}}\nscenarios: {}\nrandom_starts: {}\n',
     r'robot nobot: no parameter file .*nobot.yaml'),
    ('robots: {rob1: {mass: 1, wheel_radius: 0.2}}\nscenarios: {}\nrandom_starts: {}\n',
     r"robot rob1: unknown key\(s\) \['wheel_radius'\]; allowed: \['mass'\]"),
    ('robots: {rob1: {mass: 1}}\nscenarios: {}\nrandom_starts: {robot: rob1, xy_max: 1, tuned: '
     '{lambda: 1, alpha: 1}}\n', r"random_starts: 'tuned' was dropped: .*config/<robot>.yaml"),
    ('robots: {rob1: {mass: 1}}\nscenarios: {s: {robot: rob1, start: [0, 0, 0], paper: '
     '{lambda: 1, alpha: 1}, tuned: {lambda: 1, alpha: 1}}}\nrandom_starts: {robot: rob1, '
     'xy_max: 1}\n',
     r"scenario s: 'tuned' was dropped"),
    ('controller: {}\nrobots: {rob1: {mass: 1}}\nscenarios: {}\nrandom_starts: {robot: rob1, '
     'xy_max: 1}\n', r"'controller' was dropped: .*rmpc_node section"),
    ('robots: {rob1: {mass: 1}}\nscenarios: {}\nrandom_starts: {robot: rob1, xy_max: 0}\n',
     r'xy_max \(=0\) must be a number in \(0, 1000\]'),
])
def test_bad_scenario_files(tmp_path, text, match):
    path = tmp_path / 'scenarios.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        scenarios.load(path)


def test_the_controllers_velocity_box_may_not_exceed_the_bridges(tmp_path, monkeypatch):
    """One physical limit, two sections: rmpc_node's v_max/omega_max <= rmpc_can_bridge's."""
    import yaml
    data = yaml.safe_load((scenarios.config_dir() / 'rob1.yaml').read_text())
    (tmp_path / 'scenarios.yaml').write_text((scenarios.config_dir() / 'scenarios.yaml')
                                             .read_text())
    data['/**/rmpc_node']['ros__parameters']['omega_max'] = 0.6
    (tmp_path / 'rob1.yaml').write_text(yaml.safe_dump(data))
    (tmp_path / 'rob2.yaml').write_text((scenarios.config_dir() / 'rob2.yaml').read_text())
    monkeypatch.setenv('RMPC_CONFIG_DIR', str(tmp_path))
    with pytest.raises(ConfigError, match=r"rob1.yaml: rmpc_node's omega_max \(=0.6\) must "
                       r"be in \(0, 0.5\], the rmpc_can_bridge section's omega_max"):
        scenarios.load()
    data['/**/rmpc_node']['ros__parameters']['omega_max'] = 0.4   # a smaller box is allowed
    (tmp_path / 'rob1.yaml').write_text(yaml.safe_dump(data))
    assert scenarios.load()['robots']['rob1'].omega_max == 0.5


def test_the_shipped_robot_files_agree_with_the_robot_description():
    """Each robot file's sections give the same wheels and velocity box to every node."""
    from rmpc_controller.core.robot import VelocityLimits, WheelGeometry
    for name in scenarios.load()['robots']:
        params = scenarios.robot_params(name)
        bridge = params['rmpc_can_bridge']
        for key in VelocityLimits.schema():
            assert params['rmpc_node'][key] == bridge[key], (name, key)
        assert set(WheelGeometry.schema()) <= set(bridge), name
