"""Every new kind's Demonstration saves and reloads (extra is JSON) and passes the shared quality check."""

from __future__ import annotations

import numpy as np

from pkda_datagen.demo import Demonstration
from pkda_datagen.sources import dexycb, grab, hold, taco
from pkda_datagen.sources.grab_myodm import quality
from tests.sources import test_dexycb, test_grab, test_hold, test_taco


def _check(demo: Demonstration, tmp_path) -> None:
    back = Demonstration.load(demo.save(tmp_path / f"{demo.source_kind}.npz"))
    np.testing.assert_allclose(back.fingertips_world, demo.fingertips_world)
    assert back.extra == demo.extra and back.source_kind == demo.source_kind
    q = quality(back)
    assert q.num_frames == demo.num_frames and len(q.line()) > 0


def test_roundtrip_all(tmp_path):
    fx = test_grab.write_grab(tmp_path / "g")
    _check(grab.load(test_grab.inp(fx), "g"), tmp_path)
    fx = test_dexycb.write_dexycb(tmp_path / "d")
    _check(dexycb.load(dexycb.DexYCBInput(kind="dexycb", path=fx["seq"]), "d"), tmp_path)
    fx = test_taco.write_taco(tmp_path / "t")
    _check(
        taco.load(taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]), "t"), tmp_path
    )
    fx = test_hold.write_hold(tmp_path / "h")
    _check(
        hold.load(hold.HoldInput(kind="hold", path=fx["run"], mano_model=fx["mano"]), "h"), tmp_path
    )


def test_quality_reports_an_object_that_does_not_rest_on_the_table():
    from pkda_datagen.sources import grab_myodm

    demo = grab_myodm.load(grab_myodm.GrabMyoDMInput(kind="grab-myodm", task="mug_drink3"), "m")
    demo.object_pos_world = demo.object_pos_world + [0.0, 0.0, 0.10]  # e.g. a wrong table plane
    q = quality(demo)
    assert (
        not q.ok
        and "cm above the table, not resting on it" in q.reason
        and "quaternion order" in q.reason
    )
