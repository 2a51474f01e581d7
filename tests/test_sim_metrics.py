"""PlasticineLab's metrics on the mass grid: splat, losses, soft IoU, normalized incremental IoU."""
import numpy as np
import pytest

from softgpt_cli.sim.metrics import (Target, Tracker, contact_loss, mass_grid, measure, particle_mass,
                                     soft_iou)
from softgpt_cli.sim.shapes import make_shape

KEYS = {"density_loss", "sdf_loss", "contact_loss", "loss", "iou", "norm_inc_iou"}
FAR = np.array([[0.5, 0.9, 0.5]])


@pytest.fixture(scope="module")
def ball():
    return make_shape("ball", 1500, np.random.default_rng(0), randomize=False)


@pytest.fixture(scope="module")
def cake():
    return make_shape("cuboid", 1500, np.random.default_rng(1), randomize=False)


def test_mass_grid_conserves_mass_and_splats_a_node_exactly():
    x = np.random.default_rng(0).uniform(0.1, 0.9, (500, 3))
    m = mass_grid(x)
    assert m.shape == (64, 64, 64) and m.dtype == np.float32
    assert m.sum(dtype=np.float64) == pytest.approx(500 * particle_mass(), rel=1e-5)
    # A particle on node (20, 30, 40): weight 0.75 there, 0.125 on each axis neighbour.
    one = mass_grid(np.array([[20, 30, 40]]) / 64.0, p_mass=1.0)
    assert one[20, 30, 40] == pytest.approx(0.75 ** 3)
    assert one[21, 30, 40] == pytest.approx(0.125 * 0.75 ** 2)


def test_target_against_itself(ball):
    target = Target.from_particles(ball)
    m = measure(ball, target, FAR, iou_0=0.1)
    assert set(m) == KEYS
    assert m["iou"] == pytest.approx(target.self_iou)  # the IoU of the target with itself
    assert 0 < target.self_iou < 1  # soft IoU: below 1 even for identical grids
    assert m["density_loss"] == 0.0
    assert m["norm_inc_iou"] == 1.0


def test_normalized_incremental_iou_is_0_at_start_and_1_at_target(ball, cake):
    target = Target.from_particles(cake)
    tracker = Tracker(target, ball, FAR)
    assert tracker.measure(ball, FAR)["norm_inc_iou"] == 0.0
    assert tracker.measure(cake, FAR)["norm_inc_iou"] == 1.0
    halfway = np.where(np.arange(len(ball))[:, None] % 2 == 0, ball, cake)  # half the particles moved
    assert 0.0 < tracker.measure(halfway, FAR)["norm_inc_iou"] < 1.0
    # Further from the target than the start: clipped to 0, and the loss is higher.
    away = ball + np.array([0.2, 0.0, 0.0], np.float32)
    assert tracker.measure(away, FAR)["norm_inc_iou"] == 0.0
    assert tracker.measure(away, FAR)["loss"] > tracker.initial["loss"]


def test_sdf_is_zero_inside_and_grows_outside(ball):
    target = Target.from_particles(ball)
    assert (target.sdf[target.occupied] == 0).all()
    assert target.sdf.max() > 20  # cells to the far corner
    near = measure(ball + np.float32(0.02), target, FAR)["sdf_loss"]
    far = measure(ball + np.float32(0.1), target, FAR)["sdf_loss"]
    assert measure(ball, target, FAR)["sdf_loss"] < near < far


def test_soft_iou_symmetric_and_bounded(ball, cake):
    a, b = mass_grid(ball), mass_grid(cake)
    assert soft_iou(a, b) == pytest.approx(soft_iou(b, a))
    assert 0 < soft_iou(a, b) < soft_iou(a, a) <= 1


def test_rescaled_target_keeps_the_shape(ball):
    target = Target.from_particles(ball)
    big = target.rescaled(3 * float(target.mass.sum()))
    assert big.mass.sum() == pytest.approx(3 * target.mass.sum(), rel=1e-5)
    assert (big.occupied == target.occupied).all()
    assert big.self_iou == pytest.approx(target.self_iou)


def test_contact_loss_is_the_squared_gap(ball):
    top = ball[:, 1].max()
    centre = np.array([[0.5, top + 0.1, 0.5]])
    assert contact_loss(ball, centre) == pytest.approx(0.1 ** 2, rel=0.05)
    # With a tool SDF (a sphere of radius 0.04 here) the gap is to its surface.
    sdf = lambda p: np.linalg.norm(p - centre, axis=1)[None] - 0.04  # noqa: E731
    assert contact_loss(ball, centre, sdf) == pytest.approx(0.06 ** 2, rel=0.1)
    touching = lambda p: np.linalg.norm(p - centre, axis=1)[None] - 0.2  # noqa: E731
    assert contact_loss(ball, centre, touching) == 0.0
