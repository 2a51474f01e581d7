"""The dataset format: round trip, crash safety, corruption, versions, info, merge."""
import json
import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from softgpt_cli import dataformat as fmt
from softgpt_cli.errors import UserError
from tests.helpers import interaction_episode, write_interaction


def test_round_trip_every_field_and_attribute(tmp_path):
    path = tmp_path / "d.h5"
    w = fmt.DatasetWriter(path, "interaction", json.dumps({"name": "r"}), 7,
                          [{"path": "x", "sha256": "ab"}], {"s": 1})
    data = interaction_episode("dual-flats", T=5, particles=True)
    w.write_episode("dual-flats", "random", data, {"seed": 3, "shape_params": "{}"})
    w.finalize()
    with fmt.open_dataset(path, "interaction") as ds:
        a = ds.attrs
        assert a["format"] == fmt.FORMAT_NAME and a["format_version"] == fmt.FORMAT_VERSION
        assert a["kind"] == "interaction" and a["seed"] == 7
        assert json.loads(a["recipe"]) == {"name": "r"}
        assert json.loads(a["parents"]) == [{"path": "x", "sha256": "ab"}]
        assert a["created_utc"].endswith("+00:00")
        (ref,) = ds.episodes("dual-flats", "random")
        assert ref.name == "episode_000000"
        back = ds.read(ref)
        assert set(back) == set(data)
        for k in data:
            np.testing.assert_array_equal(back[k], data[k])
            assert back[k].dtype == np.dtype(fmt.SCHEMA["interaction"][k][0])
        ea = ds.episode_attrs(ref)
        assert ea["complete"] and ea["length"] == 5 and ea["seed"] == 3
        assert ea["n_contact"] == int(data["contact"].sum())
        dset = ds.f[ref.key]["points"]
        assert dset.chunks == (1, 64, 3) and dset.fletcher32 and dset.compression == "gzip"
    assert fmt.validate(path) == []
    assert not (tmp_path / "d.h5.parts").exists()


def test_schema_violation_is_refused(tmp_path):
    w = fmt.DatasetWriter(tmp_path / "d.h5", "interaction", "{}", 0, [], {})
    bad = interaction_episode("knife", T=3)
    bad["reward"] = bad["reward"][:2]
    with pytest.raises(ValueError):
        w.write_episode("knife", "ball", bad, {})
    w.close()


WRITER = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, {root!r})
    from softgpt_cli import dataformat as fmt
    from tests.helpers import interaction_episode
    w = fmt.DatasetWriter({path!r}, "interaction", "{{}}", 0, [], {{"s": 1}})
    start = len(w.episodes())
    for e in range(start, {n}):
        w.write_episode("knife", "ball", interaction_episode("knife", T=3, seed=e), {{"seed": e}})
        print(e, flush=True)
        time.sleep({pause})
    w.finalize()
""")


def test_sigkill_mid_write_then_resume(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = str(tmp_path / "d.h5")
    script = tmp_path / "w.py"
    script.write_text(WRITER.format(root=root, path=path, n=12, pause=0.05))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    for _ in range(4):
        proc.stdout.readline()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # every complete episode is intact; the final file is not half-written
    w = fmt.DatasetWriter(path, "interaction", "{}", 0, [], {"s": 1})
    n_done = len(w.episodes())
    assert n_done >= 4
    w.close()
    script.write_text(WRITER.format(root=root, path=path, n=12, pause=0.0))
    subprocess.run([sys.executable, str(script)], check=True, capture_output=True)
    with fmt.open_dataset(path) as ds:
        refs = ds.episodes()
        assert [r.name for r in refs] == [fmt.episode_name(i) for i in range(12)]
        for i, r in enumerate(refs):  # no duplicates, nothing lost, in order
            assert ds.episode_attrs(r)["seed"] == i
            np.testing.assert_array_equal(ds.read(r)["points"], interaction_episode("knife", T=3, seed=i)["points"])
    assert fmt.validate(path) == []


def test_second_writer_is_refused(tmp_path):
    w = fmt.DatasetWriter(tmp_path / "d.h5", "interaction", "{}", 0, [], {})
    with pytest.raises(UserError, match="another softgpt process"):
        fmt.DatasetWriter(tmp_path / "d.h5", "interaction", "{}", 0, [], {})
    w.close()


def test_other_settings_refused_unless_overwrite(tmp_path):
    path = tmp_path / "d.h5"
    write_interaction(path, settings={"a": 1})
    with pytest.raises(UserError, match="other settings"):
        fmt.DatasetWriter(path, "interaction", "{}", 0, [], {"a": 2})
    w = fmt.DatasetWriter(path, "interaction", "{}", 0, [], {"a": 2}, overwrite=True)
    w.write_episode("knife", "ball", interaction_episode("knife"), {})
    # until the new file is finalised, the old one is untouched
    with fmt.open_dataset(path) as ds:
        assert len(ds.episodes()) == 2
    w.finalize()
    with fmt.open_dataset(path) as ds:
        assert len(ds.episodes()) == 1


def test_truncated_file_is_a_clear_error(tmp_path):
    path = tmp_path / "d.h5"
    write_interaction(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="truncated or corrupt"):
        fmt.open_dataset(path)


def test_flipped_byte_in_chunk_fails_checksum(tmp_path):
    path = tmp_path / "d.h5"
    write_interaction(path, T=6)
    with h5py.File(path, "r") as f:
        ds = f["knife/ball/episode_000000/points"]
        offset, size = ds.id.get_chunk_info(2).byte_offset, ds.id.get_chunk_info(2).size
    raw = bytearray(path.read_bytes())
    raw[offset + size // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    problems = fmt.validate(path)
    assert any("checksum" in p for p in problems)
    with fmt.open_dataset(path) as ds:
        with pytest.raises(UserError, match="checksum"):
            ds.read(ds.episodes()[0], ["points"])


def test_newer_major_version_refused_older_minor_read(tmp_path):
    path = tmp_path / "d.h5"
    write_interaction(path)
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = "2.0.0"
    with pytest.raises(UserError, match=r"newer than this softgpt .* supports \(1\.x\)"):
        fmt.open_dataset(path)
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = "1.0.0-old" if False else "1.0.0"
    with fmt.open_dataset(path) as ds:
        assert ds.version == "1.0.0"


def test_wrong_kind_and_not_hdf5(tmp_path):
    path = tmp_path / "d.h5"
    write_interaction(path)
    with pytest.raises(UserError, match="is a interaction file; expected graph"):
        fmt.open_dataset(path, "graph")
    txt = tmp_path / "x.h5"
    txt.write_text("hello")
    with pytest.raises(UserError, match="not an HDF5 file"):
        fmt.open_dataset(txt)
    with pytest.raises(UserError, match="does not exist"):
        fmt.open_dataset(tmp_path / "missing.h5")


def test_composition_counts_what_was_written(tmp_path):
    path = tmp_path / "d.h5"
    written = write_interaction(path, cells=(("knife", "ball"), ("dual-flats", "random")), episodes=3, T=5)
    with fmt.open_dataset(path) as ds:
        comp = ds.composition()
    for cell in (("knife", "ball"), ("dual-flats", "random")):
        eps = [d for (t, s, _), d in written.items() if (t, s) == cell]
        assert comp[cell] == {"episodes": 3, "steps": 15, "contact": int(sum(d["contact"].sum() for d in eps))}


def test_split_is_seeded_and_recorded(tmp_path):
    write_interaction(tmp_path / "a.h5", episodes=10, seed=1)
    write_interaction(tmp_path / "b.h5", episodes=10, seed=1)
    with fmt.open_dataset(tmp_path / "a.h5") as a, fmt.open_dataset(tmp_path / "b.h5") as b:
        assert a.split() == b.split()
        train, valid = a.split()
        assert len(valid) == 2 and len(train) == 8 and not set(train) & set(valid)


def test_merge_two_shards(tmp_path):
    wa = write_interaction(tmp_path / "a.h5", episodes=2, seed=1)
    wb = write_interaction(tmp_path / "b.h5", episodes=3, seed=2)
    fmt.merge([tmp_path / "a.h5", tmp_path / "b.h5"], tmp_path / "m.h5")
    with fmt.open_dataset(tmp_path / "m.h5") as ds:
        refs = ds.episodes("knife", "ball")
        assert [r.name for r in refs] == [fmt.episode_name(i) for i in range(5)]
        expected = list(wa.values()) + list(wb.values())
        for r, d in zip(refs, expected):
            np.testing.assert_array_equal(ds.read(r)["action"], d["action"])
        parents = json.loads(ds.attrs["parents"])
        assert [p["sha256"] for p in parents] == [fmt.file_sha256(tmp_path / n) for n in ("a.h5", "b.h5")]
    assert fmt.validate(tmp_path / "m.h5") == []


def test_merge_refuses_mixed_kinds_and_versions(tmp_path):
    write_interaction(tmp_path / "a.h5")
    write_interaction(tmp_path / "b.h5")
    fmt.write_bank(tmp_path / "t.h5", "rolling", {}, [], "{}", 0, complete=True)
    with pytest.raises(UserError, match="different kinds"):
        fmt.merge([tmp_path / "a.h5", tmp_path / "t.h5"], tmp_path / "m.h5")
    with h5py.File(tmp_path / "b.h5", "a") as f:
        f.attrs["format_version"] = "0.9.0"
    with pytest.raises(UserError, match="different format versions"):
        fmt.merge([tmp_path / "a.h5", tmp_path / "b.h5"], tmp_path / "m.h5")
    assert not (tmp_path / "m.h5").exists()


def test_the_writers_running_count_matches_the_files_across_a_resume(tmp_path):
    """count() is read from the files once, then kept as episodes are written: it must agree with
    what a fresh writer reads back, over a finished file and new parts, and name episodes in order."""
    path = tmp_path / "d.h5"
    w = fmt.DatasetWriter(path, "interaction", "{}", 0, [], {"s": 1})
    for i in range(3):
        w.write_episode("knife", "ball", interaction_episode("knife", T=2 + i, seed=i), {"seed": i})
    w.finalize()
    w = fmt.DatasetWriter(path, "interaction", "{}", 0, [], {"s": 1})  # resumes over the final file
    assert w.count("knife", "ball")["episodes"] == 3
    for i in range(3, 5):
        w.write_episode("knife", "ball", interaction_episode("knife", T=2 + i, seed=i), {"seed": i})
        w.write_episode("dual-flats", "random", interaction_episode("dual-flats", T=3, seed=i), {"seed": i})
    kept = {cell: w.count(*cell) for cell in (("knife", "ball"), ("dual-flats", "random"))}
    w.close()
    w = fmt.DatasetWriter(path, "interaction", "{}", 0, [], {"s": 1})
    assert kept == {cell: w.count(*cell) for cell in kept}
    assert kept[("knife", "ball")]["steps"] == 2 + 3 + 4 + 5 + 6
    assert [r.name for r in w.episodes("knife", "ball")] == [fmt.episode_name(i) for i in range(5)]
    w.finalize()
    with fmt.open_dataset(path) as ds:
        assert ds.composition() == kept


def test_settings_diff_names_the_changed_recipe_key_once_and_not_fields_added_at_their_value():
    from softgpt_cli.config import Recipe, load_recipe
    from softgpt_cli.dataformat.writer import settings_diff

    old_recipe = Recipe().to_dict()
    del old_recipe["finetune"]["think_dropout"]  # a file written before the field existed
    new = load_recipe(None, ["finetune.lam=0.25"])
    lines = settings_diff({"a": "0" * 16, "b": "1" * 16}, {"a": "2" * 16, "b": "3" * 16}, old_recipe, new.to_dict())
    assert lines == ["finetune.lam: 0.5 in the file, 0.25 now"]
