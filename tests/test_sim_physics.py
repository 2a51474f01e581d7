"""What a physicist would check: conservation, stability, plasticity, and each tool's effect.

Scenes at the cpu preset (32^3, 1500 particles); the tool is driven pose by pose with its own action
semantics at small per-step scales, and after every environment step the dough must
be finite, inside the walls, and nowhere deeper than dx inside the tool.
"""
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy import ndimage

from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.engine import MPMSimulator, init_taichi
from softgpt_cli.sim.metrics import mass_grid, occupancy
from softgpt_cli.sim.shapes import make_shape

# The cpu preset in the suite; SOFTGPT_TEST_PRESET=paper runs the same checks at the paper's size.
CFG = SimConfig.of_preset(os.environ.get("SOFTGPT_TEST_PRESET", "cpu"))
N = CFG.n_particles
DX = 1 / CFG.grid
FLOOR = 3 * DX
STEP = dict(move=0.005, rotate=0.05, gap=0.008)  # pose change per environment step at |a| = 1


@pytest.fixture(scope="module", autouse=True)
def taichi():
    init_taichi("cpu")


def scene(tool: str, shape: str = "ball", seed: int = 0):
    sim = MPMSimulator(CFG, tool)
    x = make_shape(shape, N, np.random.default_rng(seed), randomize=False, floor_y=sim.tool.floor_y)
    sim.set_tool_pose(sim.tool.initial_pose(x))
    sim.reset(x)
    return sim


def drive(sim, action, steps: int) -> None:
    """``steps`` environment steps, each one action of the tool at the small STEP scales."""
    scale = sim.tool.action_scale(STEP["move"], STEP["rotate"], STEP["gap"])
    for _ in range(steps):
        sim.step_to(sim.tool.next_pose(sim.tool_pose(), np.asarray(action, float), scale))
        check(sim)


def check(sim) -> None:
    x = sim.particles()
    assert np.isfinite(x).all() and np.isfinite(sim.velocities()).all()
    assert x.min() >= FLOOR - 1e-6 and x.max() <= 1 - FLOOR + 1e-6
    depth = -sim.tool.sdf(sim.tool_pose(), x).min()
    assert depth < DX, f"a particle lies {depth:.4f} inside the {sim.tool.name}"


def height(x: np.ndarray, radius: float | None = None) -> float:
    """Dough height above the floor (98th percentile), optionally within ``radius`` of the vertical axis."""
    if radius is not None:
        x = x[np.hypot(x[:, 0] - 0.5, x[:, 2] - 0.5) < radius]
    return float(np.percentile(x[:, 1], 98)) - FLOOR


def footprint(x: np.ndarray) -> int:
    """Floor cells the dough covers."""
    cells = np.unique(np.floor(x[:, [0, 2]] / DX).astype(int), axis=0)
    return len(cells)


def components(x: np.ndarray) -> list[int]:
    """Particles per connected component of the occupied grid nodes, largest first."""
    labels, k = ndimage.label(occupancy(mass_grid(x, CFG.grid)))
    idx = np.clip(np.round(x * CFG.grid).astype(int), 0, CFG.grid - 1)
    counts = np.bincount(labels[idx[:, 0], idx[:, 1], idx[:, 2]], minlength=k + 1)[1:]
    return sorted(counts.tolist(), reverse=True)


def test_at_rest_for_0_2_s_mass_conserved_and_settled():
    sim = scene("rolling-ball")
    sim.substep()
    assert sim.grid_mass() == pytest.approx(N * sim.p_mass, rel=1e-5)
    settled = None
    for k in range(round(0.2 / CFG.step_time)):
        sim.step()
        check(sim)
        if k == round(0.06 / CFG.step_time):  # a ball on a floor first flattens a little at the contact
            settled = sim.particles()
    x = sim.particles()
    assert sim.grid_mass() == pytest.approx(N * sim.p_mass, rel=1e-5)
    assert np.abs(x.mean(0) - settled.mean(0)).max() < 0.005
    assert abs(height(x) - height(settled)) < 0.01 * height(settled)
    assert np.linalg.norm(sim.velocities(), axis=1).mean() < 0.1  # slow next to the tools' ~1 m/s
    sim.close()


def test_pressed_ball_stays_flat_after_the_tool_lifts():
    sim = scene("rolling-pin")
    h0 = height(sim.particles())
    def under_pin(x):  # the strip under the pin (radius 0.05, axis along x through the centre)
        return height(x[(np.abs(x[:, 2] - 0.5) < 0.03) & (np.abs(x[:, 0] - 0.5) < 0.1)])

    drive(sim, (0, 0, -1), 26)  # the pin's bottom 0.11 below the ball's top
    h1 = under_pin(sim.particles())
    drive(sim, (0, 0, 1), 20)
    drive(sim, (0, 0, 0), 20)
    h2 = under_pin(sim.particles())
    assert h1 < 0.8 * h0
    assert (h2 - h1) < 0.1 * (h0 - h1), f"height {h0:.3f} -> pressed {h1:.3f} -> released {h2:.3f}"
    sim.close()


def test_rolling_pin_flattens_a_ball():
    sim = scene("rolling-pin")
    x0 = sim.particles()
    drive(sim, (0, 0, -1), 30)
    for roll in (1, -1, -1, 1):  # roll forward and back across the dough
        drive(sim, (roll, 0, 0), 16)
    drive(sim, (0, 0, 1), 10)
    x = sim.particles()
    assert height(x) < 0.7 * height(x0), f"height {height(x0):.3f} -> {height(x):.3f}"
    assert footprint(x) > 1.2 * footprint(x0)
    assert sim.grid_mass() == pytest.approx(N * sim.p_mass, rel=1e-5)
    sim.close()


def test_knife_through_the_centre_leaves_two_parts():
    sim = scene("knife")
    assert len(components(sim.particles())) == 1
    drive(sim, (0, -1, 0), 45)  # down to the floor
    drive(sim, (0, 1, 0), 10)
    parts = components(sim.particles())
    assert len(parts) >= 2 and parts[1] >= 0.25 * N, parts
    sim.close()


def test_dual_flats_bring_two_balls_together():
    sim = scene("dual-flats", "two-balls")
    x0 = sim.particles()
    left = x0[:, 0] < 0.5
    gap0 = x0[~left, 0].mean() - x0[left, 0].mean()
    assert len(components(x0)) == 2
    drive(sim, (0, 0, 0, 0, 0, 0, -1), 45)
    x = sim.particles()
    assert x[~left, 0].mean() - x[left, 0].mean() < 0.6 * gap0
    assert components(x)[0] > 0.9 * N  # one piece now
    sim.close()


def test_rolling_ball_leaves_a_dent():
    sim = scene("rolling-ball")
    x0 = sim.particles()
    centre0, ring0 = height(x0, 0.02), height(x0[np.hypot(x0[:, 0] - 0.5, x0[:, 2] - 0.5) > 0.05], 0.08)
    drive(sim, (0, -1, 0), 16)  # 0.06 into the top of the ball
    drive(sim, (0, 1, 0), 16)
    drive(sim, (0, 0, 0), 10)
    x = sim.particles()
    centre, ring = height(x, 0.02), height(x[np.hypot(x[:, 0] - 0.5, x[:, 2] - 0.5) > 0.05], 0.08)
    assert centre0 > ring0 and centre < ring, (centre0, ring0, centre, ring)
    assert centre < centre0 - 0.03
    sim.close()


def test_warm_started_svd_tracks_a_deforming_F():
    """The engine's SVD follows F through 300 large random deformation increments."""
    import taichi as ti

    from softgpt_cli.sim.ti_math import svd_warm

    F = ti.Matrix.field(3, 3, float, 64)
    Vr, U = ti.Matrix.field(3, 3, float, 64), ti.Matrix.field(3, 3, float, 64)
    sig = ti.Vector.field(3, float, 64)

    @ti.kernel
    def deform_and_decompose(G: ti.types.ndarray(dtype=ti.math.mat3, ndim=1)):
        for p in range(64):
            F[p] = (ti.Matrix.identity(float, 3) + G[p]) @ F[p]
            u, s, v = svd_warm(F[p], Vr[p])
            U[p], sig[p], Vr[p] = u, s, v

    rng = np.random.default_rng(0)
    eye = np.broadcast_to(np.eye(3, dtype=np.float32), (64, 3, 3)).copy()
    F.from_numpy(eye)
    Vr.from_numpy(eye)
    for _ in range(300):  # each step strains by up to ~1%: 100x a substep's in these scenes
        deform_and_decompose((0.02 * (rng.random((64, 3, 3)) - 0.5)).astype(np.float32))
    f, u, s, v = F.to_numpy(), U.to_numpy(), sig.to_numpy(), Vr.to_numpy()
    np.testing.assert_allclose(np.einsum("nij,nj,nkj->nik", u, s, v), f, atol=2e-5 * np.abs(f).max())
    for m in (u, v):
        np.testing.assert_allclose(np.einsum("nji,njk->nik", m, m), eye, atol=2e-6)
        np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.sort(np.abs(s), 1), np.sort(np.linalg.svd(f, compute_uv=False), 1), rtol=1e-4)


RUN = textwrap.dedent("""
    import json, sys
    import numpy as np
    from softgpt_cli.sim.config import SimConfig
    from softgpt_cli.sim.engine import MPMSimulator, init_taichi
    from softgpt_cli.sim.shapes import make_shape

    def run(cfg):
        sim = MPMSimulator(cfg, "knife")
        x = make_shape("ball", cfg.n_particles, np.random.default_rng(7), randomize=True, floor_y=3 / cfg.grid)
        sim.set_tool_pose(sim.tool.initial_pose(x))
        sim.reset(x)
        goal = sim.tool_pose() - np.array([0, 0.12, 0, 0, 0, 0, 0])
        for k in range(1, 16):
            sim.step_to(sim.tool_pose() + (goal - sim.tool_pose()) / (16 - k))
        out = sim.particles()
        sim.close()
        return out
""")


def test_same_seed_same_bits_in_the_deterministic_setting(tmp_path):
    """Two runs in a deterministic (one-thread) process are bit-identical, and on the CPU
    they also equal a multi-threaded run (the scatter's order is fixed)."""
    child = RUN + textwrap.dedent(f"""
        init_taichi("cpu", deterministic=True)
        cfg = SimConfig(n_particles=600, deterministic=True)
        a, b = run(cfg), run(cfg)
        np.save({str(tmp_path / "a.npy")!r}, a)
        np.save({str(tmp_path / "b.npy")!r}, b)
    """)
    subprocess.run([sys.executable, "-c", child], check=True, timeout=300)
    a, b = np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy")
    assert np.array_equal(a, b)
    ns: dict = {}
    exec(RUN, ns)
    c = ns["run"](SimConfig(n_particles=600))  # this process: all cores
    assert np.array_equal(a, c), json.dumps({"max_diff": float(np.abs(a - c).max())})
