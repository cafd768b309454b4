from pathlib import Path

import pytest

from pkda_datagen.check_hand import check_hand
from pkda_datagen.cli import main

HANDS = Path(__file__).resolve().parents[1] / "hands"


@pytest.mark.parametrize("hand", ["adroit", "allegro", "leap"])
def test_shipped_hands_pass(hand):
    checks = check_hand(str(HANDS / f"{hand}.yaml"))
    assert all(c.ok for c in checks), [c.line() for c in checks if not c.ok]
    assert {c.name for c in checks} >= {
        "model and names",
        "hold under gravity",
        "round-trip retargeting",
    }


def test_wrong_fingertip_body_fails_with_the_valid_names(tmp_path, capsys):
    text = (HANDS / "allegro.yaml").read_text().replace("{body: ff_tip,", "{body: ff_tipp,")
    path = tmp_path / "allegro_typo.yaml"
    path.write_text(text)
    assert main(["check-hand", str(path)]) == 1
    out = capsys.readouterr().out
    assert "[FAIL] model and names" in out and "fingertips.index.body 'ff_tipp'" in out
    assert "Did you mean ff_tip" in out


def test_fingertip_point_at_the_knuckle_fails_the_distal_check(tmp_path):
    original = (HANDS / "allegro.yaml").read_text()
    text = original.replace(
        "index: {body: ff_tip, pos: [0.012, 0.0, 0.029]}",
        "index: {body: ff_proximal, pos: [0.0, 0.0, 0.0]}",
    )
    assert text != original
    path = tmp_path / "allegro_knuckle.yaml"
    path.write_text(text)
    checks = {c.name: c for c in check_hand(str(path))}
    assert (
        not checks["fingertip index"].ok and "beyond the point" in checks["fingertip index"].detail
    )
    assert checks["fingertip middle"].ok
