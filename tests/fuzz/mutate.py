"""Ways to break an input: one array mutator, and a mutator of whole fixture folders.

Every fuzz target breaks its input with the same few operations, written once here:

- :func:`mutate_array` turns one array into a broken variant of itself (truncated,
  transposed, NaN, text, a scalar, ...), for ``.npz`` members, pickled tensors and
  YAML matrices alike;
- :class:`FixtureTree` holds a reader's real-layout fixture folder and applies a list of
  :data:`TREE_MUTATIONS` to it (a leaf of a pickle, ``.npy``, ``.npz``, torch checkpoint
  or YAML file mutated or replaced, a file cut short, corrupted or removed), then puts
  every byte back.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml
from hypothesis import strategies as st

#: What :func:`mutate_array` can do to an array.
ARRAY_OPS = (
    "drop",
    "truncate",
    "truncate_last",
    "transpose",
    "nonfinite",
    "scale",
    "as_text",
    "extra_dim",
    "scalar",
    "swap_axes_xyz",
    "empty",
)
#: ``(op, n, value)`` for :func:`mutate_array`; ``n`` picks a length or an element, ``value`` a number.
ARRAY_MUTATION = st.tuples(
    st.sampled_from(ARRAY_OPS),
    st.integers(0, 40),
    st.one_of(
        st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e30]), st.floats(-10, 10)
    ),
)


def mutate_array(a: np.ndarray, op: str, n: int = 0, value: float = math.nan) -> np.ndarray | None:
    """A broken variant of ``a`` made by ``op`` (one of :data:`ARRAY_OPS`); ``None`` means "remove it".

    ``truncate`` keeps the first ``n`` rows, ``nonfinite`` writes ``value`` at element
    ``n`` (modulo the size), ``scale`` multiplies by ``value`` and ``scalar`` replaces
    the array by the 0-d ``value``.  An op that does not apply (NaN into an integer
    array) returns ``a`` unchanged.
    """
    a = np.asarray(a)
    if op == "drop":
        return None
    if op == "truncate":
        return a[:n] if a.ndim else a
    if op == "truncate_last":
        return a[..., :-1] if a.ndim else a
    if op == "transpose":
        return a.T
    if op == "nonfinite" and a.dtype.kind == "f" and a.size:
        b = a.copy()
        b.flat[n % b.size] = value
        return b
    if op == "scale" and a.dtype.kind in "fi":
        return a * value
    if op == "as_text":
        return a.astype(str)
    if op == "extra_dim":
        return a[None]
    if op == "scalar":
        return np.array(value)
    if op == "swap_axes_xyz" and a.ndim >= 1 and a.shape[-1] >= 3:
        return a[..., ::-1].copy()
    if op == "empty":
        return np.zeros((0,) + a.shape[1:], dtype=a.dtype) if a.ndim else a
    return a


# ----------------------------------------------------------------------------- structured files
def _read_torch(path: Path) -> Any:
    import torch

    return torch.load(str(path), map_location="cpu", weights_only=False)


def _write_torch(path: Path, obj: Any) -> None:
    import torch

    torch.save(obj, str(path))


def _read_npy(path: Path) -> Any:
    a = np.load(path, allow_pickle=True)
    return a.item() if a.dtype == object and a.ndim == 0 else a


def _write_npy(path: Path, obj: Any) -> None:
    np.save(
        path, obj if isinstance(obj, np.ndarray) else np.array(obj, dtype=object), allow_pickle=True
    )


def _read_npz(path: Path) -> Any:
    with np.load(path, allow_pickle=True) as z:
        return {k: z[k] for k in z.files}


def _write_npz(path: Path, obj: Any) -> None:
    with open(path, "wb") as f:  # np.savez would append ".npz" to a name without it
        np.savez(f, **obj)


def _read_pickle(path: Path) -> Any:
    with open(path, "rb") as f:
        return pickle.load(f)


def _write_pickle(path: Path, obj: Any) -> None:
    with open(path, "wb") as f:
        pickle.dump(obj, f)


def _read_yaml(path: Path) -> Any:
    return yaml.safe_load(path.read_text())


def _write_yaml(path: Path, obj: Any) -> None:
    path.write_text(yaml.safe_dump(_plain(obj), allow_unicode=True))


def _plain(obj: Any) -> Any:
    """YAML-safe copy: arrays become nested lists."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


#: Structured file kinds by suffix: how to read one into Python objects and write it back.
CODECS: dict[str, tuple[Callable[[Path], Any], Callable[[Path, Any], None]]] = {
    ".pkl": (_read_pickle, _write_pickle),
    ".ckpt": (_read_torch, _write_torch),
    ".npy": (_read_npy, _write_npy),
    ".npz": (_read_npz, _write_npz),
    ".yml": (_read_yaml, _write_yaml),
    ".yaml": (_read_yaml, _write_yaml),
}


def _is_tensor(x: Any) -> bool:
    return type(x).__module__.startswith("torch") and hasattr(x, "numpy")


def leaf_paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path into nested dicts and lists, a container's path before its children's."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += leaf_paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += leaf_paths(v, prefix + (i,))
    return out


def mutate_value(value: Any, mutation: tuple) -> tuple[bool, Any]:
    """``(keep, new_value)``: ``value`` (an array, tensor or plain value) broken by ``mutation``.

    ``mutation`` is ``("replace", anything)``, ``("delete",)`` or ``("array", op, n, x)``
    with the arguments of :func:`mutate_array`; tensors stay tensors where the result is numeric.
    """
    kind = mutation[0]
    if kind == "delete":
        return False, None
    if kind == "replace":
        return True, mutation[1]
    tensor = _is_tensor(value)
    arr = value.detach().numpy() if tensor else value
    if not isinstance(arr, np.ndarray):
        if isinstance(arr, (int, float)) and not isinstance(arr, bool):
            arr = np.array(arr)
        else:
            return True, value
    out = mutate_array(arr, *mutation[1:])
    if out is None:
        return False, None
    if tensor and out.dtype.kind in "fiub":
        import torch

        return True, torch.from_numpy(np.ascontiguousarray(out))
    return True, out


def leaf_mutations(values: st.SearchStrategy) -> st.SearchStrategy:
    """A leaf mutation: an array op, a deletion, or a replacement drawn from ``values``."""
    return st.one_of(
        ARRAY_MUTATION.map(lambda m: ("array", *m)),
        st.tuples(st.just("delete")),
        st.tuples(st.just("replace"), values),
    )


def tree_mutations(values: st.SearchStrategy, max_size: int = 3) -> st.SearchStrategy:
    """Lists of :class:`FixtureTree` mutations; ``values`` are the replacement values to try."""
    pick = st.integers(0, 10_000)
    return st.lists(
        st.one_of(
            st.tuples(st.just("leaf"), pick, pick, leaf_mutations(values)),
            st.tuples(st.just("cut"), pick, st.floats(0.0, 1.0)),
            st.tuples(st.just("flip"), pick, st.floats(0.0, 1.0), st.integers(1, 255)),
            st.tuples(st.just("remove"), pick),
        ),
        min_size=1,
        max_size=max_size,
    )


@dataclass
class FixtureTree:
    """A fixture folder whose files a fuzz case breaks and :meth:`restore` puts back, byte for byte.

    Files the reader wrote inside the folder during a case are removed by :meth:`restore`,
    so every case starts from the same tree.
    """

    root: Path
    originals: dict[Path, bytes] = field(default_factory=dict)

    @classmethod
    def snapshot(cls, root: Path) -> "FixtureTree":
        return cls(root, {p: p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()})

    @property
    def files(self) -> list[Path]:
        return list(self.originals)

    @property
    def structured(self) -> list[Path]:
        return [p for p in self.originals if p.suffix in CODECS]

    def apply(self, mutations: list[tuple]) -> None:
        """Apply ``mutations`` (from :func:`tree_mutations`) in order; one that finds nothing to act on is skipped."""
        for m in mutations:
            op = m[0]
            if op == "leaf":
                self._mutate_leaf(m[1], m[2], m[3])
                continue
            path = self.files[m[1] % len(self.files)]
            if not path.exists():
                continue
            if op == "remove":
                path.unlink()
                continue
            data = bytearray(path.read_bytes())
            if op == "cut":
                data = data[: int(m[2] * len(data))]
            elif data:
                data[min(len(data) - 1, int(m[2] * len(data)))] ^= m[3]
            path.write_bytes(bytes(data))

    def _mutate_leaf(self, file_pick: int, leaf_pick: int, mutation: tuple) -> None:
        if not self.structured:
            return
        path = self.structured[file_pick % len(self.structured)]
        read, write = CODECS[path.suffix]
        try:
            doc = read(path)
        except Exception:  # noqa: BLE001 - broken by an earlier mutation of this case: leave it to the reader
            return
        paths = leaf_paths(doc)
        if not paths:  # the file is one array (a plain .npy): mutate it whole
            keep, new = mutate_value(doc, mutation)
            if keep:
                write(path, new)
            else:
                path.unlink()
            return
        where = paths[leaf_pick % len(paths)]
        parent = doc
        for p in where[:-1]:
            parent = parent[p]
        keep, new = mutate_value(parent[where[-1]], mutation)
        if keep:
            parent[where[-1]] = new
        else:
            del parent[where[-1]]
        write(path, doc)

    def restore(self) -> None:
        for p in sorted(self.root.rglob("*"), reverse=True):
            if p.is_file() and p not in self.originals:
                p.unlink()
        for path, data in self.originals.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
