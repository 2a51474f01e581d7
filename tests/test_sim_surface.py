"""The surface cloud: on the shell, and without resampling noise between frames."""
import numpy as np

from softgpt_cli.sim.shapes import make_shape
from softgpt_cli.sim.surface import surface_points


def chamfer(a, b):
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return 0.5 * (d.min(0).mean() + d.min(1).mean())


def test_tracked_surface_follows_the_particles_not_the_sampler():
    p = make_shape("ball", 2000, np.random.default_rng(0), False)
    centre = p.mean(0)
    radius = np.linalg.norm(p - centre, axis=1).max()
    moved = p + np.random.default_rng(1).normal(0, 1e-4, p.shape).astype(np.float32)
    priority = np.random.default_rng(2).random(len(p))
    a = surface_points(p, 256, 0.03, None, 1024, priority)
    b = surface_points(moved, 256, 0.03, None, 1024, priority)
    assert a.shape == (256, 3) and a.dtype == np.float32
    # the shell: every point is in the outer layer of the ball
    assert np.linalg.norm(a - centre, axis=1).min() > 0.7 * radius
    # a dough that did not move gives (almost) the same cloud; fresh resampling does not
    fresh = [surface_points(x, 256, 0.03, np.random.default_rng(s)) for x, s in ((p, 3), (moved, 4))]
    assert chamfer(a, b) < 0.2 * chamfer(*fresh)
