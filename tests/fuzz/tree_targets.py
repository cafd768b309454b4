"""Fuzz targets for the readers of whole capture folders: TACO, HOLD, video and MyoDM.

Each target writes the reader's real-layout fixture once per process (the writers of
``tests/sources/test_*.py``), breaks it with a list of :func:`~tests.fuzz.mutate.tree_mutations`
(a leaf of a pickle, checkpoint, ``.npy`` or ``.npz`` broken or replaced, a file cut,
corrupted or removed), runs the reader, and puts every byte back.  The property is the
one of :mod:`tests.fuzz.targets`: a valid Demonstration, or a
:class:`~pkda_datagen.errors.PkdaError` naming the entry.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Callable, Iterator
from unittest import mock

import numpy as np
from hypothesis import strategies as st
from pydantic import BaseModel

from pkda_datagen.errors import PkdaError
from tests.fuzz.mutate import ARRAY_MUTATION, FixtureTree, mutate_array, tree_mutations

REPLACEMENTS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.floats(-10, 10), max_size=4),
    st.dictionaries(st.text(max_size=4), st.none(), max_size=2),
)
TREE_MUTATIONS = tree_mutations(REPLACEMENTS)
_FIXTURES: dict[str, tuple[FixtureTree, dict]] = {}


@contextmanager
def _private_cache() -> Iterator[None]:
    """Meshes the readers convert go to a throw-away cache, not the user's."""
    tmp = tempfile.mkdtemp(prefix="pkda_fuzz_cache_")
    try:
        with mock.patch.dict(os.environ, {"PKDA_CACHE_DIR": tmp}):
            yield
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _fixture(name: str, write: Callable[[Path], dict]) -> tuple[FixtureTree, dict]:
    if name not in _FIXTURES:
        root = Path(tempfile.mkdtemp(prefix=f"pkda_fuzz_{name}_"))
        info = write(root)
        _FIXTURES[name] = (FixtureTree.snapshot(root), info)
    return _FIXTURES[name]


def _run_reader(
    tree: FixtureTree,
    mutations: list,
    source: Callable[[], BaseModel],
    entry_id: str,
    private_cache: bool = True,
) -> str:
    """Break ``tree``, read it, put it back; ``private_cache``: converted meshes go to a throw-away cache."""
    from pkda_datagen.sources import load_demonstration

    try:
        tree.apply(mutations)
        with _private_cache() if private_cache else nullcontext():
            try:
                demo = load_demonstration(source(), entry_id)
            except PkdaError as exc:
                assert entry_id in str(exc), f"error does not name the entry: {exc}"
                return "error"
        demo.validate()
        return "ok"
    finally:
        tree.restore()


# ----------------------------------------------------------------------------- TACO
def check_taco(mutations: list) -> str:
    """The ``taco`` source on a mutated Hand_Poses / Object_Poses / Object_Models tree."""
    from pkda_datagen.sources import taco
    from tests.sources.test_taco import write_taco

    tree, fx = _fixture("taco", write_taco)
    return _run_reader(
        tree,
        mutations,
        lambda: taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]),
        "fuzz_taco",
    )


# ----------------------------------------------------------------------------- HOLD
def check_hold(mutations: list) -> str:
    """The ``hold`` source on a mutated HOLD result folder (checkpoint, misc, build data, MANO)."""
    from pkda_datagen.sources import hold
    from tests.sources.test_hold import write_hold

    tree, fx = _fixture("hold", write_hold)
    return _run_reader(
        tree,
        mutations,
        lambda: hold.HoldInput(kind="hold", path=fx["run"], mano_model=fx["mano"]),
        "fuzz_hold",
    )


# ----------------------------------------------------------------------------- video
#: Broken tracker output too: a mutation of one HandTrack array, applied after the folder's.
TRACK_FIELDS = ("detected", "landmarks_px", "world_landmarks_m", "score")
VIDEO_MUTATIONS = st.tuples(
    TREE_MUTATIONS, st.lists(st.tuples(st.sampled_from(TRACK_FIELDS), ARRAY_MUTATION), max_size=1)
)


def _write_video(root: Path) -> dict:
    from tests.sources.test_video import write_inputs

    return write_inputs(root)


def check_video(mutations: tuple) -> str:
    """The ``video`` source with a mutated object track and mesh, and a mutated tracker output."""
    import dataclasses

    from pkda_datagen.sources import video_tracking
    from tests.sources.test_video import fake_track, make_input, truth_joints_cam

    tree, fx = _fixture("video", _write_video)
    tree_ops, track_ops = mutations
    j_cam, _ = truth_joints_cam()

    def track(path: Path, **_kw) -> video_tracking.HandTrack:
        t = fake_track(path, j_cam, missing=(3,))
        for name, op in track_ops:
            out = mutate_array(getattr(t, name), *op)
            t = dataclasses.replace(t, **{name: np.zeros(0) if out is None else out})
        return t

    with mock.patch.object(video_tracking, "track_video", track):
        return _run_reader(tree, tree_ops, lambda: make_input(fx), "fuzz_video")


# ----------------------------------------------------------------------------- MyoDM
MYODM_TASK = "mug_drink3"


def _write_myodm(root: Path) -> dict:
    from pkda_datagen.sources import grab_myodm

    files = grab_myodm._task_files_cached(grab_myodm.ensure_myodm_data())
    path = root / files[MYODM_TASK].name
    shutil.copyfile(files[MYODM_TASK], path)
    return {"path": path}


def check_myodm(mutations: list) -> str:
    """The ``grab-myodm`` source reading a mutated copy of one MyoDM task file."""
    from pkda_datagen.sources import grab_myodm

    tree, fx = _fixture("myodm", _write_myodm)
    with mock.patch.object(grab_myodm, "_task_files_cached", lambda root: {MYODM_TASK: fx["path"]}):
        # The shared MyoDM data stays in the user's cache (it is downloaded once); this reader converts no mesh.
        return _run_reader(
            tree,
            mutations,
            lambda: grab_myodm.GrabMyoDMInput(kind="grab-myodm", task=MYODM_TASK),
            "fuzz_myodm",
            private_cache=False,
        )


TREE_TARGETS = {
    "taco": (TREE_MUTATIONS, check_taco),
    "hold": (TREE_MUTATIONS, check_hold),
    "video": (VIDEO_MUTATIONS, check_video),
    "grab-myodm": (TREE_MUTATIONS, check_myodm),
}
