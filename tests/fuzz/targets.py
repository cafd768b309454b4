"""Fuzz targets: what may come out of a reader when its input is wrong, and the inputs that try it.

Each target is a hypothesis strategy of broken inputs plus a ``check_*`` function
stating the property: the reader either returns a valid record, or raises one of
the project's own errors (:class:`~pkda_datagen.errors.PkdaError`) whose message
names the entry or file.  Anything else (an ``IndexError`` from deep inside, a
``UnicodeDecodeError``) is a bug.  ``tests/test_fuzz.py`` runs every target with
a fixed seed and a few examples; ``tools/fuzz.py`` runs many more.
"""

from __future__ import annotations

import copy
import io
import json
import math
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hypothesis import strategies as st

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError, HandError, ManifestError, PkdaError
from pkda_datagen.manifest import EntrySettings, load_manifest
from pkda_datagen.sources import SOURCE_KINDS
from tests.fuzz.mutate import ARRAY_MUTATION, ARRAY_OPS, FixtureTree, leaf_paths, mutate_array
from tests.fuzz.tree_targets import TREE_TARGETS

# ----------------------------------------------------------------------------- values
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=16),
    st.sampled_from(["", "ü日本", "../../etc", "nan", "-5", "1e400", "\u202e", "x" * 300]),
)


def _field_names(model, out: set[str]) -> set[str]:
    for name, f in model.model_fields.items():
        out.add(name)
        ann = f.annotation
        if isinstance(ann, type) and hasattr(ann, "model_fields"):
            _field_names(ann, out)
    return out


KNOWN_KEYS = sorted(
    _field_names(EntrySettings, set())
    | {"id", "source", "kind", "task", "path", "entries", "defaults", "output"}
    | {n for s in SOURCE_KINDS.values() for n in s.input_model.model_fields}
)
KEYS = st.one_of(st.sampled_from(KNOWN_KEYS), st.text(max_size=10))
JSON_LIKE = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(KEYS, inner, max_size=4)),
    max_leaves=16,
)


# ----------------------------------------------------------------------------- manifests
def _section(name: str):
    """A plausible ``<section>: {field: value}`` override with a real field name and a random value."""
    model = EntrySettings.model_fields[name].annotation
    fields = sorted(getattr(model, "model_fields", {})) or ["x"]
    return st.dictionaries(st.sampled_from(fields), JSON_LIKE, max_size=3)


SECTIONS = [
    n for n, f in EntrySettings.model_fields.items() if hasattr(f.annotation, "model_fields")
]
ENTRY = st.fixed_dictionaries(
    {
        "source": st.one_of(
            JSON_LIKE,
            st.fixed_dictionaries(
                {"kind": st.one_of(st.sampled_from(sorted(SOURCE_KINDS)), st.text(max_size=8))},
                optional={"task": SCALARS, "path": SCALARS},
            ),
        )
    },
    optional={
        "id": SCALARS,
        **{s: st.one_of(_section(s), JSON_LIKE) for s in SECTIONS},
        "hand": st.one_of(
            st.sampled_from(["adroit", "allegro", "leap", "nohand", "x.yaml"]), SCALARS
        ),
        "seed": SCALARS,
        "max_seconds": SCALARS,
        "pipeline": SCALARS,
    },
)
MANIFEST_DOCS = st.one_of(
    JSON_LIKE,
    st.fixed_dictionaries(
        {"entries": st.one_of(st.lists(st.one_of(ENTRY, JSON_LIKE), max_size=4), JSON_LIKE)},
        optional={
            "defaults": st.one_of(
                st.fixed_dictionaries({}, optional={s: _section(s) for s in SECTIONS}), JSON_LIKE
            ),
            "output": SCALARS,
        },
    ),
)


def _dump(doc: Any) -> bytes:
    return yaml.safe_dump(doc, allow_unicode=True).encode("utf-8")


MANIFEST_FILES = st.one_of(
    MANIFEST_DOCS.map(_dump),
    st.binary(max_size=200),
    st.text(max_size=200).map(lambda t: t.encode("utf-8")),
)


def check_manifest(data: bytes) -> str:
    """Load a manifest file holding ``data``; the outcome's kind ('ok', 'invalid entries', 'error')."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.yaml"
        path.write_bytes(data)
        try:
            manifest = load_manifest(path)
        except ManifestError as exc:
            assert str(path) in str(exc), f"error does not name the manifest: {exc}"
            return "error"
        finally:
            assert sorted(p.name for p in Path(tmp).iterdir()) == ["fuzz.yaml"], (
                "loading wrote files"
            )
        for bad in manifest.invalid:
            assert bad.problems, "an invalid entry without a reason"
            for problem in bad.problems:
                assert problem.startswith(f"entries[{bad.index}]"), (
                    f"problem does not name its entry: {problem}"
                )
        return "invalid entries" if manifest.invalid else "ok"


# ----------------------------------------------------------------------------- demonstrations (.npz)
def base_demo() -> Demonstration:
    """A small valid Demonstration in the documented layout (10 frames, one contact per finger)."""
    T = 10
    t = np.linspace(0.0, 1.0, T)[:, None]
    tips = np.stack(
        [np.array([0.1 + 0.02 * f, 0.0, 0.05]) + t * [0.0, 0.0, 0.1] for f in range(5)], axis=1
    )
    return Demonstration(
        fps=10.0,
        fingertips_world=tips,
        wrist_pos_world=np.c_[np.zeros(T), np.zeros(T), 0.1 + 0.1 * t[:, 0]],
        palm_rot_world=np.tile(np.eye(3), (T, 1, 1)),
        object_pos_world=np.c_[np.full(T, 0.15), np.zeros(T), 0.04 + 0.1 * t[:, 0]],
        object_quat_wxyz=np.tile([1.0, 0.0, 0.0, 0.0], (T, 1)),
        object_mesh="mug.obj",
        contacts_obj=np.zeros((5, 3)),
        contact_fingers=np.arange(5),
        source_kind="demo",
        source_id="fuzz",
        licence="CC0-1.0",
    )


def _base_arrays() -> dict[str, np.ndarray]:
    buf = io.BytesIO()
    base_demo().save(buf)
    with np.load(io.BytesIO(buf.getvalue()), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


NPZ_KEYS = sorted(_base_arrays())
ARRAY_MUTATIONS = st.one_of(
    st.tuples(st.just("array"), st.sampled_from(NPZ_KEYS), ARRAY_MUTATION),
    st.tuples(
        st.just("array"),
        st.sampled_from(["object_quat_wxyz", "object_pos_world", "fingertips_world"]),
        st.tuples(st.just("swap_axes_xyz"), st.just(0), st.just(0.0)),
    ),
    st.tuples(st.just("meta"), JSON_LIKE),
    st.tuples(
        st.just("meta_field"),
        st.sampled_from(
            [
                "object_mesh",
                "object_collision_meshes",
                "source_kind",
                "source_id",
                "licence",
                "object_name",
                "task",
                "extra",
            ]
        ),
        JSON_LIKE,
    ),
    st.tuples(st.just("meta_text"), st.text(max_size=20)),
)
BYTE_MUTATIONS = st.one_of(
    st.tuples(st.just("cut"), st.floats(0.0, 1.0)),
    st.tuples(st.just("flip"), st.floats(0.0, 1.0), st.integers(1, 255)),
)
DEMO_MUTATIONS = st.tuples(
    st.lists(ARRAY_MUTATIONS, min_size=1, max_size=3), st.lists(BYTE_MUTATIONS, max_size=1)
)


def _mutate_demo_arrays(arrays: dict[str, np.ndarray], m: tuple) -> None:
    op, key = m[0], m[1]
    if op.startswith("meta"):
        try:
            meta = json.loads(str(arrays.get("meta", "{}")))
        except json.JSONDecodeError:
            meta = {}
        meta = meta if isinstance(meta, dict) else {}
        if op == "meta":
            arrays["meta"] = np.array(json.dumps(key, allow_nan=True))
        elif op == "meta_field":
            meta[key] = m[2]
            arrays["meta"] = np.array(json.dumps(meta, allow_nan=True))
        else:
            arrays["meta"] = np.array(key)
        return
    if key in arrays:
        out = mutate_array(arrays[key], *m[2])
        if out is None:
            del arrays[key]
        else:
            arrays[key] = out


def demo_bytes(mutations: tuple) -> bytes:
    """The base demonstration's ``.npz`` with ``mutations`` (from :data:`DEMO_MUTATIONS`) applied."""
    array_ops, byte_ops = mutations
    arrays = _base_arrays()
    for m in array_ops:
        _mutate_demo_arrays(arrays, m)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = bytearray(buf.getvalue())
    for op in byte_ops:
        if op[0] == "cut":
            data = data[: int(op[1] * len(data))]
        elif data:
            i = min(len(data) - 1, int(op[1] * len(data)))
            data[i] ^= op[2]
    return bytes(data)


def check_demo_bytes(data: bytes) -> str:
    """``Demonstration.load_bytes``: a valid record or a DemonstrationError naming the file."""
    try:
        demo = Demonstration.load_bytes(data, name="fuzz.npz")
    except DemonstrationError as exc:
        assert "fuzz.npz" in str(exc), f"error does not name the file: {exc}"
        return "error"
    demo.validate()
    for name in ("object_mesh", "source_kind", "source_id", "licence", "object_name", "task"):
        assert isinstance(getattr(demo, name), str), (
            f"loaded a demonstration whose {name} is not text"
        )
    assert isinstance(demo.extra, dict), "loaded a demonstration whose extra is not a mapping"
    return "ok"


# ----------------------------------------------------------------------------- hand YAMLs
def hand_doc(name: str) -> dict:
    from pkda_datagen.hand_config import resolve_hand_path

    return yaml.safe_load(resolve_hand_path(name).read_text())


HAND_MUTATIONS = st.tuples(
    st.sampled_from(["adroit", "allegro", "leap"]),
    st.lists(
        st.tuples(
            st.sampled_from(["delete", "replace", "duplicate_name"]),
            st.integers(0, 10_000),
            JSON_LIKE,
        ),
        min_size=1,
        max_size=3,
    ),
)


def hand_yaml(mutation: tuple) -> str:
    """A shipped hand YAML with ``mutation`` (from :data:`HAND_MUTATIONS`) applied."""
    name, ops = mutation
    doc = copy.deepcopy(hand_doc(name))
    for op, pick, value in ops:
        paths = leaf_paths(doc)
        if not paths:
            break
        path = paths[pick % len(paths)]
        parent = doc
        for p in path[:-1]:
            parent = parent[p]
        if op == "delete":
            del parent[path[-1]]
        elif op == "replace":
            parent[path[-1]] = value
        elif isinstance(parent, list) and parent:
            parent.append(parent[0])  # a repeated name (joints, fingers)
    return yaml.safe_dump(doc, allow_unicode=True)


def check_hand_yaml(text: str) -> str:
    """``load_hand`` on a YAML file: a hand that compiles, or a HandError naming the file."""
    from pkda_datagen.hands import load_hand

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz_hand.yaml"
        path.write_text(text, encoding="utf-8")
        try:
            load_hand(str(path))
        except HandError as exc:
            assert "fuzz_hand.yaml" in str(exc), f"error does not name the hand file: {exc}"
            return "error"
    return "ok"


# ----------------------------------------------------------------------------- GRAB sequences
GRAB_LEAVES = (
    "framerate",
    "n_frames",
    "obj_name",
    "sbj_id",
    "gender",
    "rhand",
    "rhand.params",
    "rhand.params.global_orient",
    "rhand.params.transl",
    "rhand.params.fullpose",
    "rhand.vtemp",
    "object",
    "object.params.global_orient",
    "object.params.transl",
    "object.object_mesh",
    "table",
    "table.params.transl",
    "table.table_mesh",
)
GRAB_MUTATIONS = st.lists(
    st.tuples(
        st.sampled_from(["replace", *ARRAY_OPS]),
        st.sampled_from(GRAB_LEAVES),
        st.integers(0, 30),
        JSON_LIKE,
    ),
    min_size=1,
    max_size=3,
)
_GRAB: dict = {}


def _grab_fixture() -> dict:
    """One synthetic GRAB tree (tests/sources/test_grab.py's layout), written once per process."""
    if not _GRAB:
        from tests.sources.test_grab import write_grab

        root = Path(tempfile.mkdtemp(prefix="pkda_fuzz_grab_"))
        fx = write_grab(root)
        with np.load(fx["path"], allow_pickle=True) as z:
            fx["data"] = {
                k: (z[k].item() if z[k].dtype == object and z[k].ndim == 0 else z[k])
                for k in z.files
            }
        _GRAB.update(fx)
    return _GRAB


def grab_sequence(mutations: list) -> dict:
    """The fixture's GRAB sequence dict with ``mutations`` (from :data:`GRAB_MUTATIONS`) applied."""
    data = copy.deepcopy(_grab_fixture()["data"])
    for op, leaf, n, value in mutations:
        *parents, key = leaf.split(".")
        node: Any = data
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict) or key not in node:
            continue
        if op == "replace":
            node[key] = value
        elif op == "drop":  # any member, arrays or not
            del node[key]
        elif isinstance(node[key], np.ndarray) and node[key].dtype.kind == "f":
            out = mutate_array(node[key], op, n, math.nan if op == "nonfinite" else float(n - 15))
            if out is None:
                del node[key]
            else:
                node[key] = out
    return data


def _boxed(value: Any) -> np.ndarray:
    """A 0-d object array holding ``value``, as GRAB stores its dicts and strings."""
    box = np.empty((), dtype=object)
    box[()] = value
    return box


def check_grab(data: dict) -> str:
    """The ``grab`` source on a mutated sequence: a valid Demonstration or a project error naming the entry."""
    from pkda_datagen.sources import grab, load_demonstration

    fx = _grab_fixture()
    with tempfile.NamedTemporaryFile(dir=fx["path"].parent, suffix=".npz", delete=False) as f:
        np.savez(f, **{k: v if isinstance(v, np.ndarray) else _boxed(v) for k, v in data.items()})
        path = Path(f.name)
    try:
        demo = load_demonstration(
            grab.GrabInput(kind="grab", path=path, mano_model=fx["mano"], fps=None), "fuzz_e"
        )
    except PkdaError as exc:
        assert "fuzz_e" in str(exc) or path.name in str(exc), (
            f"error names neither entry nor file: {exc}"
        )
        return "error"
    finally:
        path.unlink()
    demo.validate()
    return "ok"


# ----------------------------------------------------------------------------- DexYCB sequences
_DEX: dict = {}
DEX_MUTATIONS = st.lists(
    st.one_of(
        st.tuples(
            st.just("meta"),
            st.sampled_from(
                ["serials", "num_frames", "ycb_ids", "ycb_grasp_ind", "mano_sides", "extrinsics"]
            ),
            st.sampled_from(["delete", "replace"]),
            JSON_LIKE,
        ),
        st.tuples(
            st.just("extrinsics"),
            st.sampled_from(["master", "extrinsics"]),
            st.sampled_from(["delete", "replace"]),
            JSON_LIKE,
        ),
        st.tuples(
            st.just("labels"),
            st.sampled_from(["pose_y", "joint_3d"]),
            st.sampled_from(ARRAY_OPS),
            st.integers(0, 7),
        ),
        st.tuples(st.just("cut_label"), st.floats(0.0, 1.0), st.just(""), st.integers(0, 7)),
    ),
    min_size=1,
    max_size=3,
)


def _dex_fixture() -> dict:
    """One synthetic DexYCB tree (tests/sources/test_dexycb.py's layout), snapshotted for restoring."""
    if not _DEX:
        from tests.sources.test_dexycb import write_dexycb

        root = Path(tempfile.mkdtemp(prefix="pkda_fuzz_dexycb_"))
        fx = write_dexycb(root)
        _DEX.update(fx, root=root, tree=FixtureTree.snapshot(root))
    return _DEX


def check_dexycb(mutations: list) -> str:
    """The ``dexycb`` source on a mutated sequence folder: a valid Demonstration or a project error naming the entry."""
    from pkda_datagen.sources import dexycb, load_demonstration

    fx = _dex_fixture()
    seq = fx["seq"]
    ext_file = next(p for p in fx["tree"].files if p.name == "extrinsics.yml")
    labels = sorted(p for p in fx["tree"].files if p.name.startswith("labels_"))
    try:
        for kind, key, op, value in mutations:
            if kind in ("meta", "extrinsics"):
                path = seq / "meta.yml" if kind == "meta" else ext_file
                doc = yaml.safe_load(path.read_text())
                if isinstance(doc, dict) and key in doc:
                    if op == "delete":
                        del doc[key]
                    else:
                        doc[key] = value
                path.write_text(yaml.safe_dump(doc, allow_unicode=True))
            elif kind == "labels":
                path = labels[value % len(labels)]
                try:
                    with np.load(path) as z:
                        arrays = {k: z[k] for k in z.files}
                except (OSError, ValueError, EOFError, zipfile.BadZipFile):
                    continue  # cut by an earlier mutation: already broken
                if key not in arrays:
                    continue
                out = mutate_array(arrays[key], op, value, math.nan)
                if out is None:
                    del arrays[key]
                else:
                    arrays[key] = out
                np.savez(path, **arrays)
            else:
                path = labels[value % len(labels)]
                data = path.read_bytes()
                path.write_bytes(data[: int(key * len(data))])
        try:
            demo = load_demonstration(dexycb.DexYCBInput(kind="dexycb", path=seq), "fuzz_dex")
        except PkdaError as exc:
            assert "fuzz_dex" in str(exc), f"error does not name the entry: {exc}"
            return "error"
        demo.validate()
        return "ok"
    finally:
        fx["tree"].restore()


TARGETS = {
    "manifest": (MANIFEST_FILES, check_manifest),
    "demo-npz": (DEMO_MUTATIONS.map(demo_bytes), check_demo_bytes),
    "hand-yaml": (HAND_MUTATIONS.map(hand_yaml), check_hand_yaml),
    "grab-npz": (GRAB_MUTATIONS.map(grab_sequence), check_grab),
    "dexycb": (DEX_MUTATIONS, check_dexycb),
    **TREE_TARGETS,
}
_ = PkdaError  # the base every accepted error derives from
