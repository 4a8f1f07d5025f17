"""Geometry conventions of interfaces.md: azimuth clockwise from north, e2 = e1 turned clockwise."""

import numpy as np

from radar_bias_ros.core.geometry import directions, plane_to_polar, polar_to_plane, unit_vectors


def test_north_and_east():
    site = np.array([100.0, -50.0])
    p = polar_to_plane(site, np.array([10.0, 10.0]), np.array([0.0, np.pi / 2]))
    assert np.allclose(p, [[100.0, -40.0], [110.0, -50.0]])


def test_round_trip_and_azimuth_range():
    rng = np.random.default_rng(0)
    site = rng.uniform(-1e5, 1e5, (500, 2))
    r = rng.uniform(1.0, 4e5, 500)
    az = rng.uniform(0, 2 * np.pi, 500)
    r2, az2 = plane_to_polar(site, polar_to_plane(site, r, az))
    assert np.allclose(r2, r, rtol=1e-12)
    assert np.allclose(np.angle(np.exp(1j * (az2 - az))), 0.0, atol=1e-9)
    assert np.all((az2 >= 0) & (az2 < 2 * np.pi))
    _, az3 = plane_to_polar([0.0, 0.0], [[-1e-300, 1.0], [-1.0, 0.0]])  # just west of north; west
    assert np.all(az3 < 2 * np.pi) and np.isclose(az3[1], 1.5 * np.pi)


def test_directions_e2_is_clockwise_turn_and_growing_azimuth():
    site = np.array([[0.0, 0.0]])
    pts = np.array([[3.0, 4.0], [-2.0, -7.0]])
    r, e1, e2 = directions(site, pts)
    assert np.allclose(r, [5.0, np.hypot(2, 7)])
    assert np.allclose(e2, np.stack((e1[:, 1], -e1[:, 0]), -1))
    _, az = plane_to_polar(site, pts)
    assert np.allclose(e2, np.stack((np.cos(az), -np.sin(az)), -1))
    _, az_moved = plane_to_polar(site, pts + 1e-3 * e2)
    assert np.all(az_moved > az)  # e2 points towards growing azimuth
    assert np.allclose(unit_vectors(az)[0], e1)


def test_positive_bias_turns_plot_clockwise_by_r_lambda_e2():
    site, r, az, lam = np.zeros(2), 1e5, 0.7, 1e-5
    shift = polar_to_plane(site, r, az + lam) - polar_to_plane(site, r, az)
    _, _, e2 = directions(site, polar_to_plane(site, r, az))
    assert np.allclose(shift, r * lam * e2, atol=1e-6)


def test_point_on_site_gives_nan_directions():
    r, e1, e2 = directions(np.array([1.0, 2.0]), np.array([[1.0, 2.0], [2.0, 2.0]]))
    assert r[0] == 0 and np.all(np.isnan(e1[0])) and np.all(np.isnan(e2[0]))
    assert np.all(np.isfinite(e1[1]))
