"""Obtain the MyoDM data (GRAB motions, MyoHand model, object meshes) offline-cached.

The files ship inside the PyPI wheel ``myosuite==2.12.2`` (Apache-2.0; the GRAB
motions inside are under the MPI non-commercial research licence). MyoSuite is
*not* installed or imported: it pins ``mujoco<3.7`` and would fight this project's
MuJoCo. Instead the wheel (a zip) is fetched once with ``pip download --no-deps``,
its sha256 is checked, and only the data folders are unpacked:

- ``myosuite/envs/myo/myodm/data/``    MyoDM ``MyoHand_<obj>_<task>.npz`` files
- ``myosuite/envs/myo/assets/hand/``   MyoHand scene wrappers
- ``myosuite/simhive/myo_sim/``        MyoHand MJCF and bone meshes
- ``myosuite/simhive/object_sim/``     GRAB/ContactDB object meshes (metres)

Cache: ``$PKDA_CACHE_DIR`` (default ``~/.cache/pkda-datagen``) / ``myosuite-2.12.2``.
Extraction goes to a temporary sibling folder that is renamed into place at the
end, so an interrupted run never leaves a folder that looks complete.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from pkda_datagen.cache import cache_dir
from pkda_datagen.digest import sha256_file
from pkda_datagen.errors import SourceError

MYOSUITE_VERSION = "2.12.2"
WHEEL_NAME = f"myosuite-{MYOSUITE_VERSION}-py3-none-any.whl"
WHEEL_SHA256 = "bec0133d9d4ba0249aeccdd7de632eead4749436ffb4e5a3c44a8f9cedafd9ea"
DATA_PREFIXES: tuple[str, ...] = (
    "myosuite/envs/myo/myodm/data/",
    "myosuite/envs/myo/assets/hand/",
    "myosuite/simhive/myo_sim/",
    "myosuite/simhive/object_sim/",
)
CACHE_FOLDER = f"myosuite-{MYOSUITE_VERSION}"
_COMPLETE_MARKER = ".pkda_complete"


def myodm_root() -> Path:
    """Where the unpacked data live (may not exist yet; see :func:`ensure_myodm_data`)."""
    return cache_dir() / CACHE_FOLDER


def myodm_data_dir(root: Path) -> Path:
    return root / "myosuite" / "envs" / "myo" / "myodm" / "data"


def hand_assets_dir(root: Path) -> Path:
    return root / "myosuite" / "envs" / "myo" / "assets" / "hand"


def myo_sim_dir(root: Path) -> Path:
    return root / "myosuite" / "simhive" / "myo_sim"


def object_sim_dir(root: Path) -> Path:
    return root / "myosuite" / "simhive" / "object_sim"


def _download_wheel(wheel_dir: Path) -> Path:
    """``pip download`` the wheel into ``wheel_dir`` unless a good copy is there."""
    wheel = wheel_dir / WHEEL_NAME
    if wheel.is_file() and sha256_file(wheel) == WHEEL_SHA256:
        return wheel
    wheel_dir.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "download",
        "--no-deps",
        "--only-binary=:all:",
        f"myosuite=={MYOSUITE_VERSION}",
        "-d",
        str(wheel_dir),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 or not wheel.is_file():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise SourceError(
            f"could not download {WHEEL_NAME} with `{' '.join(cmd)}` (exit {proc.returncode}): "
            + " | ".join(tail)
            + f". The PyPI registry (network) is needed once to fetch the MyoDM data; "
            f"alternatively download {WHEEL_NAME} by hand (sha256 {WHEEL_SHA256}) and place it at {wheel}."
        )
    return wheel


def _check_wheel(wheel: Path) -> None:
    digest = sha256_file(wheel)
    if digest != WHEEL_SHA256:
        raise SourceError(
            f"file {wheel} has sha256 {digest}, expected {WHEEL_SHA256} for myosuite=={MYOSUITE_VERSION}; "
            "delete it and retry (it will be downloaded again)."
        )


def _extract(wheel: Path, root: Path) -> None:
    """Unpack the data folders of ``wheel`` into ``root`` atomically (temp dir + rename)."""
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{CACHE_FOLDER}-", dir=root.parent))
    try:
        try:
            with zipfile.ZipFile(wheel) as zf:
                members = [
                    n for n in zf.namelist() if n.startswith(DATA_PREFIXES) and not n.endswith("/")
                ]
                if not members:
                    raise SourceError(
                        f"file {wheel} holds none of {DATA_PREFIXES}; is it the right wheel?"
                    )
                for name in members:
                    target = tmp / name
                    if ".." in Path(name).parts:
                        raise SourceError(f"file {wheel} holds an unsafe member path {name!r}")
                    target.parent.mkdir(parents=True, exist_ok=True)
                    with zf.open(name) as src, open(target, "wb") as dst:
                        shutil.copyfileobj(src, dst)
        except zipfile.BadZipFile as exc:
            raise SourceError(f"file {wheel} is not a valid wheel (zip): {exc}") from exc
        (tmp / _COMPLETE_MARKER).write_text(f"{WHEEL_NAME} {WHEEL_SHA256}\n")
        if root.exists():  # an incomplete earlier copy (no marker): replace it
            shutil.rmtree(root)
        os.replace(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def ensure_myodm_data() -> Path:
    """Return the root of the unpacked MyoDM data, fetching and unpacking it once.

    Fast (one ``stat``) when the data are already in the cache. Raises
    :class:`SourceError` if the wheel cannot be downloaded, has the wrong hash or
    cannot be unpacked.
    """
    root = myodm_root()
    if (root / _COMPLETE_MARKER).is_file():
        return root
    wheel = _download_wheel(cache_dir() / "wheels")
    _check_wheel(wheel)
    if not (root / _COMPLETE_MARKER).is_file():  # another process may have finished meanwhile
        _extract(wheel, root)
    return root
