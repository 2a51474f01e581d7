"""Pure-torch FPS and ball query against brute force; the link graph; the losses' basics."""
import numpy as np
import pytest
import torch

from softgpt_cli.skeleton.graph import edges, links
from softgpt_cli.skeleton.losses import chamfer, quality, union_surface
from softgpt_cli.skeleton.model import Point2Skeleton, SkeletonModelConfig
from softgpt_cli.skeleton.ops import ball_query, farthest_point_sample, gather, nearest
from softgpt_cli.skeleton.synthetic import sphere_cloud


def fps_reference(x: np.ndarray, n: int) -> list[int]:
    """Textbook farthest point sampling, one point at a time, from point 0."""
    chosen = [0]
    dist = np.full(len(x), np.inf)
    for _ in range(n - 1):
        dist = np.minimum(dist, ((x - x[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(np.argmax(dist)))
    return chosen


@pytest.mark.parametrize("B,N,n", [(1, 5, 5), (2, 17, 6), (3, 64, 16), (2, 200, 50)])
def test_fps_matches_brute_force(B, N, n):
    x = torch.rand(B, N, 3, generator=torch.Generator().manual_seed(N), dtype=torch.float64)
    idx = farthest_point_sample(x, n)
    assert idx.shape == (B, n)
    for b in range(B):
        assert idx[b].tolist() == fps_reference(x[b].numpy(), n)
        assert len(set(idx[b].tolist())) == n  # distinct points while any remain


def test_fps_refuses_more_samples_than_points():
    with pytest.raises(ValueError):
        farthest_point_sample(torch.rand(1, 4, 3), 5)


def test_ball_query_is_nearest_within_radius():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 50, 3, generator=g, dtype=torch.float64)
    c = gather(x, torch.tensor([[0, 7, 9], [3, 4, 5]]))  # centres are cloud points
    small, big = ball_query(c, x, radii=(0.2, 0.4), nsamples=(4, 8))
    assert small.shape == (2, 3, 4) and big.shape == (2, 3, 8)
    d = torch.cdist(c, x)  # (B, S, N) brute force
    for b in range(2):
        for s in range(3):
            for r, ns, got in ((0.2, 4, small), (0.4, 8, big)):
                inside = [int(i) for i in torch.argsort(d[b, s]) if d[b, s, i] <= r][:ns]
                want = inside + [inside[0]] * (ns - len(inside))  # padded with the nearest
                assert got[b, s].tolist() == want


def test_nearest_distance_and_gradient():
    a = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]], requires_grad=True)
    b = torch.tensor([[[0.0, 0.5, 0], [3, 0, 0], [1, 0, 0]]])
    d, i = nearest(a, b)
    assert i.tolist() == [[0, 2]] and torch.allclose(d, torch.tensor([[0.5, 0.0]]), atol=1e-5)
    d.sum().backward()
    assert torch.isfinite(a.grad).all()  # no NaN from the zero distance
    assert torch.allclose(chamfer(a, a), torch.tensor(0.0), atol=1e-5)


def test_links_have_no_self_loops_and_every_node_an_edge():
    rng = np.random.default_rng(0)
    s = rng.random((5, 30, 3))
    s[0, 3] = s[0, 4]  # coincident nodes still link to another node
    link = links(s)
    assert link.shape == (5, 30)
    k = np.arange(30)
    assert (link != k).all()
    for t in range(5):
        d = ((s[t, :, None] - s[t, None]) ** 2).sum(-1) + np.diag(np.full(30, np.inf))
        assert np.allclose(d[k, link[t]], d.min(1))  # the nearest other node
        e = edges(link[t])
        assert (e[0] != e[1]).all()
        assert set(e[0]) == set(k)  # every node has an edge
        pairs = set(map(tuple, e.T))
        assert all((j, i) in pairs for i, j in pairs)  # symmetric
        assert all((i, link[t, i]) in pairs for i in k)


def test_links_on_a_chain():
    s = np.array([[0.0, 0, 0], [1, 0, 0], [2.1, 0, 0], [3.3, 0, 0]])
    assert links(s).tolist() == [1, 0, 1, 2]
    assert edges(links(s)).T.tolist() == [[0, 1], [1, 0], [1, 2], [2, 1], [2, 3], [3, 2]]


def test_untrained_model_shapes_and_bounding_box():
    torch.manual_seed(0)
    cfg = SkeletonModelConfig.for_points(128)
    model = Point2Skeleton(cfg)
    x = torch.rand(3, 128, 3) * torch.tensor([0.3, 0.1, 0.2]) + 0.4  # (B, P, 3)
    s, r = model.skeletonise(x)
    assert s.shape == (3, 30, 3) and r.shape == (3, 30)
    assert (r >= 0).all()
    lo, hi = x.min(1, keepdim=True).values, x.max(1, keepdim=True).values
    assert ((s >= lo - 1e-6) & (s <= hi + 1e-6)).all()
    # Any P >= the first layer's centres runs, and frames are independent of their batch.
    s2, _ = model.skeletonise(torch.cat([x[:1], torch.rand(1, 128, 3)]))
    assert torch.allclose(s2[0], s[0], atol=1e-6)


def test_quality_of_the_exact_sphere():
    x = torch.from_numpy(sphere_cloud(2000, radius=0.1))[None]  # (1, P, 3)
    s = torch.tensor([[0.5, 0.1, 0.5]]).expand(1, 30, 3)  # 30 coincident skeletal points
    q = quality(x, s, torch.full((1, 30), 0.1))
    assert q["point_to_sphere"].item() < 1e-5
    assert q["chamfer"].item() < 0.006  # only the sampling densities
    q = quality(x, s, torch.full((1, 30), 0.05))
    assert abs(q["point_to_sphere"].item() - 0.05) < 1e-4
    assert abs(q["chamfer"].item() - 0.05) < 0.005
    # Two spheres: samples inside the other sphere are not on the union's surface.
    s = torch.tensor([[[0.45, 0.1, 0.5], [0.55, 0.1, 0.5]]])
    _, keep = union_surface(s, torch.full((1, 2), 0.1))
    assert abs(keep.float().mean() - 0.75) < 0.03  # a cap of height r/2 of each is inside
