"""Headless pictures and videos of dough states (matplotlib Agg): one state, a grid of snapshots, or
an episode as an MP4 (imageio's ffmpeg, the binary imageio-ffmpeg ships; a GIF where there is none).

A frame shows the dough (particles or a surface cloud, coloured by height), the tool at its pose,
and optionally the goal as a grey ghost and skeletal spheres (a graph file's nodes)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from softgpt_cli.quat import qmat
from softgpt_cli.tools.base import surface_samples
from softgpt_cli.world import make_tool

MAX_DRAWN = 4000
"""Particles drawn per panel (an even subsample above this keeps files small)."""
PANEL_INCHES, DPI = 3.2, 100
"""One panel is 320 x 320 pixels (a multiple of 16: what video encoders want)."""
FPS = 4
"""Video frames per second: one frame per agent action (the envs' render_fps)."""
SPHERE_POINTS = 48
"""Points drawn on each skeletal sphere."""


def _tool_points(tool_name: str, pose) -> np.ndarray:
    model = make_tool(tool_name, floor_y=0.0)
    centres, quats = model.prim_poses(np.asarray(pose, float))
    pts = [surface_samples(p) @ qmat(q).T + c for p, c, q in zip(model.primitives, centres, quats)]
    return np.concatenate(pts)


def _thin(x) -> np.ndarray:
    x = np.asarray(x)
    return x[:: int(np.ceil(len(x) / MAX_DRAWN))] if len(x) > MAX_DRAWN else x


def sphere_points(centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """SPHERE_POINTS points on each sphere (K,3), (K,): a Fibonacci lattice, (K * SPHERE_POINTS, 3)."""
    i = np.arange(SPHERE_POINTS) + 0.5
    phi, z = np.pi * (1 + 5 ** 0.5) * i, 1 - 2 * i / SPHERE_POINTS
    unit = np.stack([np.sqrt(1 - z ** 2) * np.cos(phi), z, np.sqrt(1 - z ** 2) * np.sin(phi)], 1)
    return (centres[:, None, :] + radii[:, None, None] * unit[None]).reshape(-1, 3)


def _draw(ax, particles, tool_name, pose, title, ghost=None, spheres=None, top=False):
    # World y is up; matplotlib's 3-D z is up, so plot (x, z, y).
    if ghost is not None:
        g = _thin(ghost)
        ax.scatter(g[:, 0], g[:, 2], g[:, 1], s=4.0, c="0.4", alpha=0.35 if top else 0.2, linewidths=0)
    if particles is not None:
        x = _thin(particles)
        ax.scatter(x[:, 0], x[:, 2], x[:, 1], s=1.0, c=x[:, 1], cmap="copper", vmin=0.0, vmax=0.35, linewidths=0)
    if spheres is not None:
        sp = sphere_points(*spheres)
        ax.scatter(sp[:, 0], sp[:, 2], sp[:, 1], s=1.0, c="tab:green", alpha=0.35, linewidths=0)
    if tool_name is not None and pose is not None:
        t = _tool_points(tool_name, pose)
        ax.scatter(t[:, 0], t[:, 2], t[:, 1], s=1.5, c="tab:blue", alpha=0.5, linewidths=0)
    ax.set_xlim(0.15, 0.85)
    ax.set_ylim(0.15, 0.85)
    ax.set_zlim(0.0, 0.5)
    ax.set_box_aspect((1, 1, 0.5 / 0.7))
    ax.view_init(elev=90, azim=-90) if top else ax.view_init(elev=25, azim=-60)
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_zlabel("" if top else "y")
    ax.tick_params(labelsize=6)
    if top:
        ax.set_zticks([])
    if title:
        ax.set_title(title, fontsize=9)


def render_state(particles: np.ndarray, tool_name: str | None, pose, path, title: str | None = None) -> Path:
    """Write a PNG of the dough particles and the tool at ``pose``; returns the path."""
    return render_sequence([(particles, pose)], tool_name, path, [title] if title else None)


def render_sequence(frames: list, tool_name: str | None, path, titles: list | None = None) -> Path:
    """Write one PNG with a row of snapshots, one per (particles, pose) frame."""
    return render_grid([frames], tool_name, path, [titles] if titles else None)


def render_grid(rows: list[list], tool_name: str | None, path, titles: list[list] | None = None) -> Path:
    """Write one PNG with a grid of snapshots: rows of (particles, pose) frames, or (particles, pose,
    ghost, top) ones: a ghost (N,3) behind the dough, seen from above when ``top``."""
    plt = _pyplot()
    n, m = max(len(r) for r in rows), len(rows)
    fig = plt.figure(figsize=(PANEL_INCHES * n, PANEL_INCHES * m), dpi=DPI)
    for j, frames in enumerate(rows):
        for i, (particles, pose, *more) in enumerate(frames):
            ghost, top = (*more, None, False)[:2] if more else (None, False)
            ax = fig.add_subplot(m, n, j * n + i + 1, projection="3d")
            _draw(ax, particles, tool_name, pose, titles[j][i] if titles else None, ghost, top=top)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def render_array(particles: np.ndarray, tool_name: str | None, pose) -> np.ndarray:
    """The same picture as an RGB array (H, W, 3) uint8, for gymnasium's rgb_array mode."""
    return render_frames([(particles, pose)], tool_name)[0]


def render_frames(frames: list, tool_name: str | None, ghost: np.ndarray | None = None, titles: list | None = None,
                  spheres: list | None = None) -> list[np.ndarray]:
    """One RGB array (320, 320, 3) uint8 per (particles, pose) frame, the goal ``ghost`` (N,3) behind
    each, and per frame optionally skeletal ``spheres`` (centres (K,3), radii (K,)): a video's frames."""
    plt = _pyplot()
    fig = plt.figure(figsize=(PANEL_INCHES, PANEL_INCHES), dpi=DPI)
    out = []
    for i, (particles, pose) in enumerate(frames):
        fig.clear()
        _draw(fig.add_subplot(1, 1, 1, projection="3d"), particles, tool_name, pose, titles[i] if titles else None,
              ghost, spheres[i] if spheres else None)
        fig.canvas.draw()
        out.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    return out


# ---------------------------------------------------------------- films (evaluate/plan --video)
FILM_PIXELS = 640
"""A film frame is 640 x 640 pixels, framed on the dough."""
FILM_FPS = 20
"""Film frames per second: two real steps a second at sim.lqt_points = 10 frames a step."""
_HULLS: dict = {}


def _tool_triangles(tool_name: str, pose) -> np.ndarray:
    """The tool at ``pose`` as a solid: each primitive's convex hull, (T, 3, 3) triangles."""
    from scipy.spatial import ConvexHull
    model = make_tool(tool_name, floor_y=0.0)
    centres, quats = model.prim_poses(np.asarray(pose, float))
    tris = []
    for k, (prim, c, q) in enumerate(zip(model.primitives, centres, quats)):
        key = (tool_name, k)
        if key not in _HULLS:  # every primitive is convex: its hull is the solid
            local = surface_samples(prim, 12)
            _HULLS[key] = (local, ConvexHull(local).simplices)
        local, simplices = _HULLS[key]
        tris.append((local @ qmat(q).T + c)[simplices])
    return np.concatenate(tris)


def _film_box(frames: list, ghost) -> tuple[np.ndarray, float]:
    """Centre (3,) and half-width of a cube around the dough of every frame and the goal (not the tool)."""
    pts = np.concatenate([_thin(p) for p, _ in frames if p is not None] + ([_thin(ghost)] if ghost is not None else []))
    lo, hi = pts.min(0), pts.max(0)
    centre = (lo + hi) / 2
    half = max(0.08, 0.65 * float((hi - lo).max()))
    centre[1] = max(centre[1], half * 0.6)  # the floor near the bottom of the picture
    return centre, half


def film_frames(frames: list, tool_name: str | None, ghost: np.ndarray | None = None,
                titles: list | None = None) -> list[np.ndarray]:
    """Video frames (640, 640, 3) uint8 of (particles, pose) frames, framed on the dough: the dough
    coloured by height, the tool as a shaded solid, the goal ``ghost`` as a faint overlay."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    plt = _pyplot()
    centre, half = _film_box(frames, ghost)
    fig = plt.figure(figsize=(FILM_PIXELS / DPI, FILM_PIXELS / DPI), dpi=DPI)
    light = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    g = None if ghost is None else _thin(ghost)
    out = []
    for i, (particles, pose) in enumerate(frames):
        fig.clear()
        ax = fig.add_subplot(1, 1, 1, projection="3d")
        if g is not None:  # world y is up; matplotlib's 3-D z is up: plot (x, z, y)
            ax.scatter(g[:, 0], g[:, 2], g[:, 1], s=14, c="tab:cyan", alpha=0.12, linewidths=0)
        if particles is not None:
            x = _thin(particles)
            ax.scatter(x[:, 0], x[:, 2], x[:, 1], s=7, c=x[:, 1], cmap="copper", vmin=0.0,
                       vmax=max(0.05, float(centre[1] + half)), linewidths=0, depthshade=True)
        if tool_name is not None and pose is not None:
            tri = _tool_triangles(tool_name, pose)[..., [0, 2, 1]]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
            shade = 0.35 + 0.65 * np.abs(n @ light[[0, 2, 1]])
            colours = np.clip(np.array([0.2, 0.45, 0.85])[None] * shade[:, None], 0, 1)
            ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, edgecolors="none", alpha=0.85))
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[2] - half, centre[2] + half)
        ax.set_zlim(0.0, 2 * half * 0.75)
        ax.set_box_aspect((1, 1, 0.75))
        ax.view_init(elev=28, azim=-60)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x"), ax.set_ylabel("z"), ax.set_zlabel("y")
        if titles:
            ax.set_title(titles[i], fontsize=11)
        fig.tight_layout()
        fig.canvas.draw()
        out.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    return out


def write_video(images: list[np.ndarray], path, fps: int = FPS) -> Path:
    """Write ``images`` (RGB uint8) as an H.264 MP4 at ``path``; as a GIF when ``path`` ends in .gif or
    where no ffmpeg is available (then ``path`` with .gif). Returns the file written."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif" or not _has_ffmpeg():
        path = path.with_suffix(".gif")
        imageio.mimsave(path, images, duration=1000 / fps, loop=0)
        return path
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)  # ffmpeg picks the container by the suffix
    with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=16,
                            ffmpeg_log_level="error") as w:
        for im in images:
            w.append_data(im)
    tmp.replace(path)
    return path


def _has_ffmpeg() -> bool:
    try:
        import imageio_ffmpeg
        imageio_ffmpeg.get_ffmpeg_exe()
        return True
    except (ImportError, RuntimeError):
        return False


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


# ---------------------------------------------------------------- recorded episodes (softgpt dataset show)
def show_episode(path, episode: str, out) -> Path:
    """A video of one recorded episode of an interaction or demos file (its clouds and tool) or a graph
    file (its skeletal spheres, over the clouds of the interaction episode it came from when that file
    is still there). ``episode``: its number K in the file's order, or its key tool/shape/episode_NNNNNN."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.errors import UserError

    if not str(out).lower().endswith((".mp4", ".gif")):
        raise UserError(f"-o {str(out)!r}: a video is written as .mp4 (or .gif)")
    with fmt.open_dataset(path, ("interaction", "graph", "demos")) as ds:
        refs = ds.episodes()
        ref = _episode_ref(refs, episode, path)
        fields = ("skeleton", "radius", "tool_pose") if ds.kind == "graph" else ("points", "tool_pose")
        data = ds.read(ref, fields)
        source = ds.episode_attrs(ref).get("source", ref.key)
        kind = ds.kind
    spheres, clouds = None, data.get("points")
    if kind == "graph":
        spheres = list(zip(data["skeleton"], data["radius"]))
        clouds = _source_clouds(path, source, len(spheres))
    frames = [(None if clouds is None else clouds[t], data["tool_pose"][t]) for t in range(len(data["tool_pose"]))]
    titles = [f"{ref.key} t={t}" for t in range(len(frames))]
    tool = ref.tool
    if kind == "demos":  # a demonstration's group names its task: the task's tool drew it
        from softgpt_cli.world import get_task
        tool = get_task(ref.tool).tool
    return write_video(render_frames(frames, tool, titles=titles, spheres=spheres), out)


def _episode_ref(refs: list, episode: str, path):
    from softgpt_cli.errors import UserError

    if str(episode).isdigit():
        k = int(episode)
        if k >= len(refs):
            raise UserError(f"{str(path)!r} has {len(refs)} episodes (0-{len(refs) - 1}); no episode {k}")
        return refs[k]
    for r in refs:
        if r.key == episode:
            return r
    raise UserError(f"{str(path)!r} has no episode {episode!r}; give its number or tool/shape/episode_NNNNNN")


def _source_clouds(path, key: str, frames: int) -> np.ndarray | None:
    """The clouds of interaction episode ``key`` in a graph file's interaction parents, if one is there."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.errors import UserError

    for source in fmt.interaction_sources(Path(path)):
        try:
            with fmt.open_dataset(source, "interaction") as ds:
                if key in ds.f and len(ds.f[key]["points"]) == frames:
                    return ds.f[key]["points"][()]
        except UserError:
            continue
    return None
