"""LeRobot's import on a background thread: it finishes, and it loads the dataset writer."""

import sys

from pkda_datagen.export.prefetch import import_lerobot_in_background


def test_the_background_import_loads_the_dataset_writer():
    thread = import_lerobot_in_background()
    thread.join(timeout=120)
    assert not thread.is_alive() and thread.daemon
    assert "lerobot.datasets.lerobot_dataset" in sys.modules


def test_a_failing_import_is_logged_not_raised(monkeypatch, caplog):
    monkeypatch.setitem(sys.modules, "lerobot.datasets.lerobot_dataset", None)  # import -> error
    with caplog.at_level("WARNING", logger="pkda_datagen"):
        import_lerobot_in_background().join(timeout=60)
    assert "importing LeRobot in the background failed" in caplog.text
