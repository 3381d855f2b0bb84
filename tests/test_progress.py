"""Progress reporting: a few log lines in a rule's log, a bar on a terminal."""

import logging

import pytest

from animepipe import progress as prog


class FakeClock:
    def __init__(self, step_s):
        self.t, self.step_s = 0.0, step_s

    def __call__(self):
        self.t += self.step_s
        return self.t


@pytest.fixture
def lines(caplog):
    prog.use_bars(False)
    caplog.set_level(logging.INFO, logger="animepipe.progress")
    return lambda: [r.getMessage() for r in caplog.records if r.name == "animepipe.progress"]


def test_logs_every_tenth_with_an_estimate_and_a_final_line(lines):
    out = list(prog.progress(range(100), desc="graph", unit="utterances", clock=FakeClock(1.0)))
    assert out == list(range(100))
    got = lines()
    assert got[0] == "graph: 0/100 utterances"
    assert len(got) == 11  # start, 10% ... 90%, done
    assert got[1].startswith("graph: 10/100 utterances (10%)") and "s left" in got[1]
    # one second per item: at 50 done, about 50 s are left
    assert any(g.startswith("graph: 50/100") and "~50 s left" in g for g in got)
    assert got[-1].startswith("graph: 100/100 utterances (100%), done in")


def test_without_a_total_it_logs_by_time(lines):
    items = (i for i in range(10))  # no len()
    assert list(prog.progress(items, desc="x", unit="frames", interval_s=30, clock=FakeClock(10.0))) \
        == list(range(10))
    got = lines()
    assert got[0] == "x: started (frames)"
    assert [g.split(",")[0] for g in got[1:-1]] == ["x: 3 frames", "x: 6 frames", "x: 9 frames"]
    assert got[-1].startswith("x: 10 frames, done in")


def test_a_wrong_total_never_drops_items(lines):
    assert list(prog.progress(range(7), desc="x", total=5)) == list(range(7))


def test_on_a_terminal_it_draws_a_bar_instead(lines, capsys):
    prog.use_bars(True)
    try:
        assert list(prog.progress(range(5), desc="render", unit="frames")) == list(range(5))
    finally:
        prog.use_bars(False)
    assert lines() == []
    assert "render" in capsys.readouterr().err


def test_a_fast_loop_logs_its_start_and_end_only(lines):
    list(prog.progress(range(1000), desc="load audio", unit="clips", clock=FakeClock(0.001)))
    got = lines()
    assert len(got) == 2 and got[-1].startswith("load audio: 1000/1000 clips (100%), done in")
