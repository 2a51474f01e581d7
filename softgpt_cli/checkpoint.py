"""Checkpoints and file replacement: one save, one load, RNG states, one atomic write.

A checkpoint is one dict (model config, weights, optimiser, step, run config, RNG
states, the sha256 of the data it came from; see datasets/FORMAT.md). Every file
loads with ``torch.load(weights_only=True)``: a checkpoint holds only tensors and
plain Python values, so a model file from someone else cannot run code when it is
opened. :func:`save_checkpoint` stores numpy arrays as tensors (``as_numpy`` turns
them back) and :func:`rng_state` keeps the RNG states in that form.

Every stage replaces its files with :func:`atomic_write`: a kill leaves the old
file or the new one, never half of one. numpy and torch are imported inside the
functions: the CLI imports this module, and ``softgpt --help`` must stay light.
"""
from __future__ import annotations

import contextlib
import os
import random
from pathlib import Path
from typing import Callable, Iterator

from softgpt_cli.errors import UserError


# ---------------------------------------------------------------- atomic replace
def fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """Context manager yielding a temp path beside ``path``; on success fsync it and os.replace.

    On an exception the temp file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write(path: str | Path, data: str | bytes | Callable[[Path], None]) -> Path:
    """Replace ``path`` atomically with ``data``: text, bytes, or a function writing the path it gets."""
    with replacing(path) as tmp:
        if callable(data):
            data(tmp)
        elif isinstance(data, str):
            tmp.write_text(data)
        else:
            tmp.write_bytes(data)
    return Path(path)


# ---------------------------------------------------------------- tensors only
def as_tensors(obj):
    """``obj`` with numpy arrays as tensors and numpy scalars as Python scalars (weights_only-safe)."""
    import numpy as np
    import torch
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, str) and type(obj) is not str:  # torch.__version__ is a str subclass
        return str(obj)
    if isinstance(obj, dict):
        return {k: as_tensors(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(as_tensors(v) for v in obj)
    return obj


def as_numpy(obj):
    """Inverse of :func:`as_tensors` for a part of a checkpoint that is numpy in memory."""
    import torch
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: as_numpy(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(as_numpy(v) for v in obj)
    return obj


# ---------------------------------------------------------------- save / load
def save_checkpoint(path: str | Path, ckpt: dict) -> Path:
    """torch.save ``ckpt`` (numpy parts as tensors) atomically to ``path``."""
    import torch
    blob = as_tensors(ckpt)
    return atomic_write(path, lambda tmp: torch.save(blob, tmp))


def load_checkpoint(path: str | Path, what: str, *, kind: str | tuple | None = None,
                    keys: tuple[str, ...] = (), hint: str = "", device="cpu") -> dict:
    """The checkpoint dict at ``path``, loaded with weights_only=True, or one UserError.

    ``what`` names the expected file in messages ("SoftGPT checkpoint"); ``kind`` is the
    value (or a tuple of values, None for "absent") its "kind" entry must have, ``keys``
    entries it must hold; ``hint`` ends the
    message for a missing file. Checked before torch is imported where possible, so a
    file of the wrong kind is refused at once: an HDF5 file is named as such.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{what} {str(path)!r} does not exist" + (f"; {hint}" if hint else ""))
    if path.suffix == ".safetensors":
        ck = read_weights(path, what, device)
        return _checked(ck, path, what, kind, keys)
    with open(path, "rb") as f:
        head = f.read(8)
    if head == b"\x89HDF\r\n\x1a\n":
        raise UserError(f"{str(path)!r} is an HDF5 data file, not a {what}")
    import pickle
    import torch
    try:
        ck = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as e:
        if "GLOBAL" in str(e):  # torch's weights-only unpickler met a class or function to call
            raise UserError(f"{str(path)!r} is refused: it holds Python objects other than tensors and plain "
                            f"values, which could run code when loaded; it is not a {what}") from None
        raise UserError(f"{str(path)!r} is not a readable {what} (not a torch file of tensors)") from None
    except Exception as e:  # noqa: BLE001 - torch raises several types for a non-checkpoint file
        raise UserError(f"{str(path)!r} is not a readable {what} ({type(e).__name__})") from None
    return _checked(ck, path, what, kind, keys)


def _checked(ck, path: Path, what: str, kind, keys) -> dict:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(ck, dict) or (kind is not None and ck.get("kind") not in kinds) \
            or any(k not in ck for k in keys):
        found = ck.get("kind") if isinstance(ck, dict) else None
        raise UserError(f"{str(path)!r} is not a {what}" + (f" (it is a {found} file)" if found else ""))
    return ck


# ---------------------------------------------------------------- shipped weights
TRAINING_STATE = ("optimizer", "scheduler", "rng", "history", "best_state")
"""Checkpoint entries that only a resumed training needs: never shipped."""


def write_weights(ckpt: dict, path: str | Path) -> tuple[Path, Path]:
    """Ship a checkpoint: its weights (``ckpt["model"]``, a state dict) as ``path`` (safetensors,
    the ecosystem's format for weights that loads without running code) and every other entry
    but the training state as JSON beside it (``path`` with .json). Both written atomically."""
    import json

    from safetensors.torch import save_file

    path = Path(path).with_suffix(".safetensors")
    meta = {k: v for k, v in ckpt.items() if k != "model" and k not in TRAINING_STATE}
    text = json.dumps(as_numpy(meta), indent=1, sort_keys=True, default=_plain)
    tensors = {k: v.detach().cpu().clone().contiguous() for k, v in ckpt["model"].items()}  # no shared storage
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp)))
    return path, atomic_write(path.with_suffix(".json"), text + "\n")


def read_weights(path: str | Path, what: str = "weights file", device="cpu") -> dict:
    """The checkpoint dict that :func:`write_weights` shipped (``"model"``: the state dict)."""
    import json

    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    meta_path = path.with_suffix(".json")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"{str(path)!r} has no readable {meta_path.name} beside it ({type(e).__name__}); "
                        f"a shipped {what} is the pair NAME.safetensors + NAME.json") from None
    try:
        weights = load_file(str(path), device=str(device))
    except (SafetensorError, OSError, ValueError) as e:
        raise UserError(f"{str(path)!r} is not a readable safetensors file ({e})") from None
    return {**meta, "model": weights}


def _plain(value):
    """JSON for what ``as_numpy`` leaves: numpy arrays and scalars."""
    import numpy as np
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"a {type(value).__name__} cannot be shipped as JSON")


# ---------------------------------------------------------------- RNG states
def rng_state(generator=None) -> dict:
    """Python, numpy and torch (CPU, CUDA) global RNG states, as tensors and plain values.

    ``generator`` (a torch.Generator or a numpy Generator) is captured too, as "generator".
    """
    import numpy as np
    import torch
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {"torch": torch.get_rng_state(),
             "numpy": {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                       "has_gauss": int(has_gauss), "gauss": float(gauss)},
             "python": list(random.getstate()[1]), "python_gauss": random.getstate()[2]}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    if isinstance(generator, torch.Generator):
        state["generator"] = generator.get_state()
    elif generator is not None:
        state["generator"] = generator.bit_generator.state  # a dict of Python ints
    return state


def set_rng_state(state: dict, generator=None) -> None:
    """Restore what :func:`rng_state` captured (the generator into ``generator``)."""
    import numpy as np
    import torch
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], np.asarray(n["keys"]).astype(np.uint32), n["pos"], n["has_gauss"],
                         n["gauss"]))
    random.setstate((3, tuple(state["python"]), state.get("python_gauss")))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    if generator is None:
        return
    if isinstance(generator, torch.Generator):
        generator.set_state(state["generator"])
    else:
        generator.bit_generator.state = state["generator"]
