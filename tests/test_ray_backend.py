"""Scale-out of `simulate`: Ray tasks write the same files as the process pool, byte for
byte (a local Ray here; a cluster by --address)."""

from __future__ import annotations

from pathlib import Path

import pytest

from clutter_shape.cli.main import main
from clutter_shape.sim.generate import generate_split

pytest.importorskip("ray")


def files_of(split: Path) -> dict[str, bytes]:
    return {p.relative_to(split).as_posix(): p.read_bytes() for p in sorted(split.rglob("*")) if p.is_file()}


def test_ray_writes_the_process_pools_files_byte_for_byte(tmp_path):
    args = {"scenes": 3, "objects": (3, 4), "seed": 31, "workers": 2, "progress": False}
    assert generate_split(tmp_path / "pool", "test", **args) == [0, 1, 2]
    assert generate_split(tmp_path / "ray", "test", backend="ray", **args) == [0, 1, 2]
    pool, ray = files_of(tmp_path / "pool" / "test"), files_of(tmp_path / "ray" / "test")
    assert len(pool) > 30 and pool.keys() == ray.keys()
    assert [name for name in pool if pool[name] != ray[name]] == []
    assert (tmp_path / "pool" / "dataset.json").read_bytes() == (tmp_path / "ray" / "dataset.json").read_bytes()
    # resumed on Ray: the complete scenes stay, the missing one is made again
    assert generate_split(tmp_path / "ray", "test", backend="ray", **{**args, "scenes": 4}) == [3]


def test_the_backend_options_are_checked_in_one_line(tmp_path, capsys):
    base = ["simulate", str(tmp_path / "d"), "--split", "s", "--scenes", "1", "--objects", "3", "--seed", "0"]
    assert main([*base, "--address", "localhost:6379"]) == 2
    assert "--address applies to --backend ray only" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
