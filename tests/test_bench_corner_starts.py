"""bench.corner_starts' start poses."""

import numpy as np

from bench.corner_starts import corner_poses, edge_poses


def test_edge_starts_lie_by_a_long_side_within_the_range_and_clear_of_the_short_sides():
    half_extent = np.array([2.5, 1.0])
    poses = np.array(edge_poses(half_extent, 200, seed=3, within=(0.02, 0.1)))
    to_long_side = half_extent[1] - np.abs(poses[:, 1])
    assert np.all((to_long_side >= 0.02) & (to_long_side <= 0.1))
    assert np.all(half_extent[0] - np.abs(poses[:, 0]) >= 0.5)
    assert (poses[:, 1] > 0).any() and (poses[:, 1] < 0).any()  # both long sides
    assert np.ptp(poses[:, 2]) > 5.0  # facing any way
    assert edge_poses(half_extent, 5, seed=3, within=(0.02, 0.1)) == edge_poses(half_extent, 5, seed=3, within=(0.02, 0.1))


def test_corner_starts_lie_within_half_a_metre_of_two_sides():
    half_extent = np.array([2.5, 1.0])
    poses = np.array(corner_poses(half_extent, 100, seed=0))
    to_sides = half_extent - np.abs(poses[:, :2])
    assert np.all((to_sides >= 0.2) & (to_sides <= 0.5))
