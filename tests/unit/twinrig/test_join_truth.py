"""orchestrate.join_truth works on the CSV text; the file it writes is, byte for
byte, what parsing both traces, joining the columns and ``write_csv`` give."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.common import CsvStream
from runtime.output import read_csv, write_csv
from twinrig.orchestration.results import INPROCESS_COLUMNS, TRUTH_JOIN, join_truth

CONTROLLER = (*[c for c in INPROCESS_COLUMNS if c not in TRUTH_JOIN], "tick", "stale",
              "round_trip_s")
TRUTH = ("tick", "t_s", "y1_true_m", "y2_true_m", "p1_ax1_pa", "p2_ax1_pa", "p1_ax2_pa",
         "p2_ax2_pa", "valve1_v", "valve2_v")

values = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 0.1]))


def _reference(trace: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The array join that collect() did before (read_csv, join, write_csv)."""
    n = len(trace["t_s"])
    extra = {name: np.full(n, math.nan) for name in TRUTH_JOIN}
    if truth and len(truth.get("tick", ())):
        index = {int(k): i for i, k in enumerate(truth["tick"]) if k == k}
        for row, k in enumerate(trace["tick"]):
            j = index.get(int(k)) if k == k else None
            if j is not None:
                for name in TRUTH_JOIN:
                    extra[name][row] = truth[name][j]
    merged = {**trace, **extra}
    order = [*INPROCESS_COLUMNS, *[k for k in merged if k not in INPROCESS_COLUMNS]]
    return {k: merged[k] for k in order}


def _write(path: Path, columns: tuple[str, ...], rows: list[list[float]]) -> None:
    s = CsvStream(path, columns)
    for r in rows:
        s.write(r)
    s.close()


@st.composite
def traces(draw: st.DrawFn) -> tuple[list[list[float]], list[list[float]] | None]:
    n = draw(st.integers(0, 12))
    ticks = draw(st.lists(st.one_of(st.integers(0, 20).map(float), st.just(math.nan)),
                          min_size=n, max_size=n))
    ctl = []
    for k in ticks:
        row = draw(st.lists(values, min_size=len(CONTROLLER), max_size=len(CONTROLLER)))
        row[CONTROLLER.index("tick")] = k
        ctl.append(row)
    if draw(st.booleans()):
        return ctl, None  # no emulator trace
    m = draw(st.integers(0, 12))
    truth = []
    for _ in range(m):  # some ticks twice (the later row wins), some missing, some NaN
        row = draw(st.lists(values, min_size=len(TRUTH), max_size=len(TRUTH)))
        row[0] = draw(st.one_of(st.integers(0, 20).map(float), st.just(math.nan)))
        truth.append(row)
    return ctl, truth


@settings(max_examples=150, deadline=None)
@given(traces())
def test_text_join_is_the_array_join_byte_for_byte(tmp_path_factory, case) -> None:
    ctl, truth = case
    d = tmp_path_factory.mktemp("join")
    _write(d / "trace.csv", CONTROLLER, ctl)
    if truth is not None:
        _write(d / "emulator_trace.csv", TRUTH, truth)
    truth_cols = read_csv(d / "emulator_trace.csv") if truth is not None else {}
    write_csv(d / "reference.csv", _reference(read_csv(d / "trace.csv"), truth_cols))
    join_truth(d / "trace.csv", d / "emulator_trace.csv")
    assert (d / "trace.csv").read_bytes() == (d / "reference.csv").read_bytes()


def test_a_row_cut_short_by_a_crash_is_dropped(tmp_path: Path) -> None:
    rows = [[float(i)] * len(CONTROLLER) for i in range(3)]
    _write(tmp_path / "trace.csv", CONTROLLER, rows)
    with (tmp_path / "trace.csv").open("a") as fh:
        fh.write("0.015,0.02,0.")  # the controller was killed mid-line
    _write(tmp_path / "emulator_trace.csv", TRUTH, [[1.0] + [7.0] * (len(TRUTH) - 1)])
    join_truth(tmp_path / "trace.csv", tmp_path / "emulator_trace.csv")
    joined = read_csv(tmp_path / "trace.csv")
    assert list(joined["t_s"]) == [0.0, 1.0, 2.0]
    assert np.isnan(joined["y1_true_m"][0]) and joined["y1_true_m"][1] == 7.0
    assert list(joined)[: len(INPROCESS_COLUMNS)] == list(INPROCESS_COLUMNS)


def test_read_csv_can_take_some_columns(tmp_path: Path) -> None:
    _write(tmp_path / "t.csv", ("a", "b", "c"), [[1.0, math.nan, 3.0], [4.0, 5.0, 6.0]])
    some = read_csv(tmp_path / "t.csv", ("c", "b"))
    assert list(some) == ["b", "c"]  # the file's order
    assert np.isnan(some["b"][0]) and list(some["c"]) == [3.0, 6.0]
    try:
        read_csv(tmp_path / "t.csv", ("d",))
    except ValueError as exc:
        assert "'d'" in str(exc)
    else:
        raise AssertionError("a missing column is an error")
