"""aobake.signals: SIGINT and SIGTERM that a library swallows are raised again at the next
chunk of the thread-pool loop and the next stage report (real signals, in this process)."""

import signal

import pytest

from aobake import signals
from aobake.parallel import run_chunks


def swallowed(signum):
    """Send ``signum`` to this process inside an ``except BaseException`` that drops it, as
    trimesh does around its optional imports; True if the handler raised."""
    try:
        signal.raise_signal(signum)
    except BaseException:  # noqa: BLE001 - the point of the test
        return True
    return False


@pytest.fixture
def installed():
    restore = signals.install()
    try:
        yield
    finally:
        restore()


@pytest.mark.parametrize("signum, raised", [(signal.SIGINT, signals.Interrupted),
                                            (signal.SIGTERM, signals.Terminated)])
def test_a_swallowed_signal_stops_the_next_chunk(installed, signum, raised):
    assert signals.caught() is None
    assert swallowed(signum) and signals.caught() == signum
    done = []
    with pytest.raises(raised):
        for x in run_chunks(lambda i: i, [(i,) for i in range(8)], threads=2):
            done.append(x)
    assert done == []


def test_a_swallowed_signal_stops_the_next_stage_of_a_bake(installed, spot_path):
    import aobake

    seen = []

    def progress(stage, done, total):
        seen.append(stage)
        if stage == "raster":
            assert swallowed(signal.SIGINT)

    with pytest.raises(signals.Interrupted):
        aobake.bake(spot_path, res=16, samples=2, progress=progress)
    assert "raster" in seen and "trace" not in seen


def test_nothing_changes_until_installed():
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
    signals.check()  # no handler of ours ran: nothing to raise again
    assert list(run_chunks(lambda i: i * 2, [(3,)], threads=1)) == [6]


def test_restore_puts_back_the_previous_handlers():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    restore = signals.install()
    assert signal.getsignal(signal.SIGTERM) is not before[signal.SIGTERM]
    assert swallowed(signal.SIGTERM)
    restore()
    assert {s: signal.getsignal(s) for s in before} == before and signals.caught() is None
    assert sorted(run_chunks(lambda i: i, [(1,), (2,)], threads=2)) == [1, 2]


def test_a_signal_inside_importlib_is_remembered_not_raised(installed):
    """In importlib's own frames (a module lock's weakref callback) a raised signal would be
    printed as "Exception ignored ... Traceback" and lost (seen once in the CLI's interrupt
    test during the load's imports): there the handler only remembers it, for ``check()``."""
    from types import SimpleNamespace

    handler = signal.getsignal(signal.SIGINT)
    inside = SimpleNamespace(f_code=SimpleNamespace(co_filename="<frozen importlib._bootstrap>"))
    handler(signal.SIGINT, inside)
    assert signals.caught() == signal.SIGINT
    with pytest.raises(signals.Interrupted):
        signals.check()
    outside = SimpleNamespace(f_code=SimpleNamespace(co_filename=__file__))
    with pytest.raises(signals.Terminated):
        handler(signal.SIGTERM, outside)
