"""Speed work must not change the physics (issue #24 item 3): a fixed-seed deterministic run of each
tool at tiny sizes gives the particles recorded in tests/data/physics_golden.npz, to float tolerance.
The file was made by this test with SOFTGPT_REGEN_GOLDEN=1; the code before issue #24's changes
(d49c9e8) gives the same particles bit for bit.

A change that moves them on purpose (new physics) regenerates the file and says why in its commit."""
import os
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).parent / "data" / "physics_golden.npz"
CELLS = (("rolling-pin", "ball"), ("knife", "cuboid"), ("rolling-ball", "ball"), ("dual-flats", "two-balls"))


def run_cell(tool: str, shape: str) -> np.ndarray:
    """Positions, velocities and deformation gradients after 3 random actions from a seeded start."""
    from softgpt_cli.sim.config import SimConfig
    from softgpt_cli.sim.env import DoughEnv
    env = DoughEnv(tool, shape, SimConfig(n_particles=300, lqt_points=2, deterministic=True))
    env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(3):
        env.step(rng.uniform(-1, 1, env.action_space.shape))
    st = env.state()
    env.close()
    return np.concatenate([st["x"].ravel(), st["v"].ravel(), st["F"].ravel()])


@pytest.mark.parametrize("tool,shape", CELLS)
def test_a_deterministic_run_gives_the_recorded_particles(tool, shape):
    from softgpt_cli.sim.engine import init_taichi
    init_taichi("cpu", deterministic=True)
    got = run_cell(tool, shape)
    key = f"{tool}/{shape}"
    if os.environ.get("SOFTGPT_REGEN_GOLDEN"):
        old = dict(np.load(GOLDEN)) if GOLDEN.exists() else {}
        np.savez_compressed(GOLDEN, **{**old, key: got})
        pytest.skip("regenerated")
    want = np.load(GOLDEN)[key]
    assert got.shape == want.shape
    # x (unit cube) and v (units/s) to 1e-4; F (near identity) to 1e-3: another machine or library build
    # rounds differently, and the plastic return mapping amplifies it (2026-12-24, an AMD EPYC with numpy
    # 2.4.6, the code of the recording reproduced: 1.1e-4 on 3 of dual-flats/two-balls' 2,700 F entries).
    n = len(got) // 15  # 3 position + 3 velocity + 9 gradient numbers per particle
    np.testing.assert_allclose(got[:6 * n], want[:6 * n], rtol=0, atol=1e-4)
    np.testing.assert_allclose(got[6 * n:], want[6 * n:], rtol=0, atol=1e-3)
