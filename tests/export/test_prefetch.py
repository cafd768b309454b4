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


def test_a_stopped_run_does_not_wait_for_a_stuck_import(monkeypatch, caplog):
    import threading
    import time

    from pkda_datagen.export import prefetch

    monkeypatch.setattr(prefetch, "WAIT_WHEN_STOPPED_S", 0.2)
    release = threading.Event()
    stuck = threading.Thread(target=release.wait, daemon=True)  # as on a module lock left held
    stuck.start()
    start = time.perf_counter()
    with caplog.at_level("WARNING", logger="pkda_datagen"):
        prefetch.wait_for_import(stuck, stopped=True)
    assert time.perf_counter() - start < 5
    assert "still being imported" in caplog.text
    release.set()
    prefetch.wait_for_import(stuck, stopped=False)  # a finished run waits for it
    assert not stuck.is_alive()
