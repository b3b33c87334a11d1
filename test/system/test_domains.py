"""The DDS domains a run draws from: RMPC_DOMAIN_IDS, and a slice of its own per test worker."""

import os

import pytest

from rmpc_controller.tools.stack import launch


def test_the_default_range_is_1_to_100(monkeypatch):
    monkeypatch.delenv(launch.DOMAIN_IDS_ENV, raising=False)
    assert launch.domain_id_range() == (1, 100)
    assert all(1 <= launch.random_domain_id() <= 100 for _ in range(200))


def test_a_range_from_the_environment_is_honoured(monkeypatch):
    monkeypatch.setenv(launch.DOMAIN_IDS_ENV, '140-143')
    assert launch.domain_id_range() == (140, 143)
    drawn = {launch.random_domain_id() for _ in range(400)}
    assert drawn == {140, 141, 142, 143}
    monkeypatch.setenv(launch.DOMAIN_IDS_ENV, '7-7')
    assert launch.random_domain_id() == 7


@pytest.mark.parametrize('text', ['7', 'a-b', '10-5', '-1-4', '0-233', '1-2-3'])
def test_a_malformed_range_is_rejected_with_the_variable_named(monkeypatch, text):
    monkeypatch.setenv(launch.DOMAIN_IDS_ENV, text)
    with pytest.raises(ValueError, match=launch.DOMAIN_IDS_ENV):
        launch.domain_id_range()


def test_this_test_process_has_its_own_slice_and_its_domain_is_in_it():
    """test/conftest.py: under pytest -n the workers' slices of 1-200 do not overlap."""
    lo, hi = launch.domain_id_range()
    assert lo <= int(os.environ['ROS_DOMAIN_ID']) <= hi
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    if worker.startswith('gw'):
        size = 200 // int(os.environ['PYTEST_XDIST_WORKER_COUNT'])
        index = int(worker[2:])
        assert (lo, hi) == (1 + index * size, (index + 1) * size)
