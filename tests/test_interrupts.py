"""Ctrl-C at safe points: noted inside the block, raised after it, the handler put back."""

import signal
import threading

import pytest

from pkda_datagen.interrupts import ctrl_c_deferred


def test_a_ctrl_c_inside_the_block_is_raised_after_it():
    before = signal.getsignal(signal.SIGINT)
    finished = []
    with pytest.raises(KeyboardInterrupt):
        with ctrl_c_deferred():
            signal.raise_signal(signal.SIGINT)
            finished.append(True)  # the block runs to its end
    assert finished == [True]
    assert signal.getsignal(signal.SIGINT) is before


def test_without_a_ctrl_c_nothing_is_raised_and_a_dropped_one_is_not_either():
    with ctrl_c_deferred():
        pass
    with ctrl_c_deferred(raise_after=False):
        signal.raise_signal(signal.SIGINT)


def test_outside_the_main_thread_it_changes_no_handler():
    errors = []

    def work():
        try:
            with ctrl_c_deferred():
                pass
        except Exception as exc:  # signal.signal raises ValueError outside the main thread
            errors.append(exc)

    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    assert errors == []
