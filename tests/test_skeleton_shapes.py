"""The visual model on analytic clouds: the geometry must come out of the model and losses.

Each shape is fitted briefly (two samplings of it, a few hundred Adam steps with the
real losses and phases) and the skeleton is checked against the shape's known medial axis.
"""
import numpy as np
import pytest
import torch

from softgpt_cli.skeleton.config import SkeletonConfig
from softgpt_cli.skeleton.synthetic import capsule_cloud, sphere_cloud, two_balls_cloud
from softgpt_cli.skeleton.train import fit

P = 256
FIT = SkeletonConfig(batch_size=2, epoch_frames=100, pretrain_epochs=1, epochs=4)
"""50 Chamfer pre-training steps, then 200 Point2Skeleton steps, on batches of 2."""


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One thread: steady timings on a busy 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def fitted(make) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit the model to two samplings of a shape; its skeleton and radii on a third."""
    clouds = np.stack([make(np.random.default_rng(i)) for i in range(3)])  # (3, P, 3)
    trainer, history = fit(clouds[:2], FIT, seed=0)
    assert history[-1]["losses/total"] < history[1]["losses/total"]
    s, r = trainer.model.skeletonise(torch.from_numpy(clouds[2:]))
    return clouds[2], s[0].numpy(), r[0].numpy()


@pytest.fixture(scope="module")
def sphere():
    return fitted(lambda rng: sphere_cloud(P, (0.5, 0.1, 0.5), 0.1, rng))


@pytest.fixture(scope="module")
def capsule():
    return fitted(lambda rng: capsule_cloud(P, (0.5, 0.1, 0.5), half_length=0.25, radius=0.04, rng=rng))


@pytest.fixture(scope="module")
def two_balls():
    return fitted(lambda rng: two_balls_cloud(P, gap=0.3, radius=0.07, rng=rng))


def test_sphere_points_near_centre_radii_near_R(sphere):
    _, s, r = sphere
    assert s.shape == (30, 3) and r.shape == (30,)
    d = np.linalg.norm(s - [0.5, 0.1, 0.5], axis=1)
    assert np.median(d) < 0.025 and d.max() < 0.05  # R = 0.1
    assert abs(np.median(r) - 0.1) < 0.02


def test_capsule_points_on_axis_radii_near_capsule_radius(capsule):
    _, s, r = capsule
    off_axis = np.linalg.norm(s[:, 1:] - [0.1, 0.5], axis=1)
    assert np.median(off_axis) < 0.01 and np.percentile(off_axis, 90) < 0.02  # radius 0.04
    assert abs(np.median(r) - 0.04) < 0.008
    x = s[:, 0] - 0.5
    assert x.min() < -0.1 and x.max() > 0.1  # spread along the axis, not bunched


def test_two_balls_get_points_in_both(two_balls):
    _, s, r = two_balls
    left, right = s[:, 0] < 0.5, s[:, 0] > 0.5
    assert left.sum() >= 5 and right.sum() >= 5
    for c, side in ((0.35, left), (0.65, right)):
        d = np.linalg.norm(s[side] - [c, 0.1, 0.5], axis=1)
        assert np.median(d) < 0.035  # radius 0.07
        assert abs(np.median(r[side]) - 0.07) < 0.014


@pytest.mark.parametrize("shape", ["sphere", "capsule", "two_balls"])
def test_skeleton_inside_bounding_box(shape, request):
    cloud, s, r = request.getfixturevalue(shape)
    assert (s >= cloud.min(0) - 1e-6).all() and (s <= cloud.max(0) + 1e-6).all()
    assert (r > 0).all()


def test_spheres_stay_thin_on_flattened_dough():
    """A cake 0.05 thick: the paper's 8 corner samples let radii grow to ~sqrt(3) x the half-
    thickness; the axis samples and the thickness term keep them near it (limited by P's spacing)."""
    import dataclasses

    from softgpt_cli.skeleton.synthetic import box_cloud
    h = 0.025
    clouds = np.stack([box_cloud(P, (0.5, h, 0.5), (0.15, h, 0.15), np.random.default_rng(i)) for i in range(3)])
    cfg = dataclasses.replace(FIT, epochs=2)
    radii = {}
    for name, kw in (("paper", dict(w_thickness=0.0, axis_samples=False)), ("thin", {})):
        trainer, _ = fit(clouds[:2], dataclasses.replace(cfg, **kw), seed=0)
        radii[name] = float(trainer.model.skeletonise(torch.from_numpy(clouds[2:]))[1].mean())
    assert radii["paper"] > 1.6 * h, radii  # the failure this guards against
    assert radii["thin"] < 0.9 * radii["paper"] and radii["thin"] < 1.7 * h, radii
