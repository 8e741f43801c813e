"""A reference profile file (runtime.profile): columns, units, and every mistake in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.profile import ProfileError, load_profile, read_profile


def write(tmp_path: Path, text: str, name: str = "p.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(("header", "t_factor", "r_factor"), [
    ("t, r", 1.0, 1.0),  # SI without units
    ("t [s], r [m]", 1.0, 1.0),
    ("t [ms], r [mm]", 1e-3, 1e-3),
    ("t [min], r [um]", 60.0, 1e-6),
    ("t [second],r [millimeter]", 1.0, 1e-3),  # pint's long names
    ("  t  [ s ] ,  r [ cm ] ", 1.0, 1e-2),  # spaces anywhere
    ("t [s], r [in]", 1.0, 0.0254),
])
def test_units_in_the_header_are_converted_to_si(tmp_path: Path, header: str, t_factor: float,
                                                 r_factor: float) -> None:
    p = load_profile(write(tmp_path, f"{header}\n0, 10\n2.5, 40\n4, 30\n"))
    np.testing.assert_allclose(p.t_s, np.array([0.0, 2.5, 4.0]) * t_factor, rtol=1e-12)
    np.testing.assert_allclose(p.r1_m, np.array([10.0, 40.0, 30.0]) * r_factor, rtol=1e-12)
    assert p.r2_m is None and not p.per_axis
    assert p.duration_s == pytest.approx(4.0 * t_factor)


def test_per_axis_columns_in_any_order_with_comments_and_blank_lines(tmp_path: Path) -> None:
    text = ("# a per-axis profile\n\nr2 [mm], t [s], r1 [mm]\n30, 0, 20\n"
            "# the move\n40, 1.5, 60\n\n40, 3, 60\n")
    p = load_profile(write(tmp_path, text))
    assert p.per_axis and p.r2_m is not None
    np.testing.assert_allclose(p.t_s, [0.0, 1.5, 3.0])
    np.testing.assert_allclose(p.r1_m, [0.020, 0.060, 0.060])
    np.testing.assert_allclose(p.r2_m, [0.030, 0.040, 0.040])


def test_a_window_bounds_r_inclusive(tmp_path: Path) -> None:
    p = load_profile(write(tmp_path, "t, r [mm]\n0, 0\n1, 200\n"), window_m=(0.0, 0.2))
    assert p.r1_m[-1] == pytest.approx(0.2)


# (file text, window, the one line expected: its start after the file name, then words)
BAD = [
    ("", None, [": the profile file is empty"]),
    ("# only a comment\n\n", None, [": the profile file is empty"]),
    ("t, x\n0, 1\n1, 2\n", None, [":1: unknown column 'x'"]),
    ("t, r, r\n0, 1, 1\n1, 2, 2\n", None, [":1: column r appears twice"]),
    ("t [s, r\n0, 1\n1, 2\n", None, [":1: header 't [s' is not 'name' or 'name [unit]'"]),
    ("time, r\n0, 1\n1, 2\n", None, [":1: unknown column 'time'"]),
    ("r\n1\n2\n", None, [":1: no column t"]),
    ("t\n0\n1\n", None, [":1: no column r "]),
    ("t, r1\n0, 1\n1, 2\n", None, [":1: no column r2"]),
    ("t, r2\n0, 1\n1, 2\n", None, [":1: no column r1"]),
    ("t, r, r1, r2\n0, 1, 1, 1\n1, 2, 2, 2\n", None, [":1: give r (both axes) or r1 and r2"]),
    ("t [s], r [parsnip]\n0, 1\n1, 2\n", None, [":1: column r [parsnip]: unknown unit"]),
    ("t [s], r [bar]\n0, 1\n1, 2\n", None, [":1: column r [bar]: unit 'bar' is not a length"]),
    ("t [mm], r\n0, 1\n1, 2\n", None, [":1: column t [mm]: unit 'mm' is not a time"]),
    ("t, r\n0, 1\n1\n", None, [":3: 1 fields, the header has 2 (t, r)"]),
    ("t, r\n0, 1\n1, two\n", None, [":3: r = 'two' is not a number"]),
    ("t, r\n0, 1\n1, nan\n", None, [":3: r = nan (every sample needs a finite number)"]),
    ("t, r\n0, 1\ninf, 2\n", None, [":3: t = inf (every sample needs a finite number)"]),
    ("t, r\n0, 1\n", None, [": 1 sample; a profile needs at least two"]),
    ("t, r\n", None, [": 0 samples; a profile needs at least two"]),
    ("t, r\n-1, 1\n1, 2\n", None, [":2: t = -1 s; the profile's time starts at 0 or later"]),
    ("t, r\n0, 1\n2, 2\n2, 3\n", None, [":4: t = 2 s does not come after 2 s (line 3)"]),
    ("t, r\n0, 1\n2, 2\n1, 3\n", None, [":4: t = 1 s does not come after 2 s (line 3)"]),
    ("t, r [mm]\n0, 10\n1, 250\n", (0.0, 0.2), [":3: r = 250 mm is outside 0..200 mm"]),
    ("t, r1, r2\n0, 0.01, -0.001\n1, 0.01, 0.01\n", (0.0, 0.2),
     [":2: r2 = -1 mm is outside 0..200 mm"]),
    # every mistake of the samples, one line each, at the first line of each kind
    ("t, r\n0, 1\n1\n2, x\n3, nan\n4\n5, y\n", None,
     [":3: 1 fields", ":4: r = 'x' is not a number", ":5: r = nan"]),
    ("t, r [mm]\n1, 300\n0.5, 10\n", (0.0, 0.2),
     [":3: t = 0.5 s does not come after 1 s", ":2: r = 300 mm is outside"]),
]


@pytest.mark.parametrize(("text", "window", "expected"), BAD)
def test_every_mistake_is_one_line_naming_the_file_and_line(
        tmp_path: Path, text: str, window: tuple[float, float] | None,
        expected: list[str]) -> None:
    path = write(tmp_path, text)
    errors: list[str] = []
    assert read_profile(path, errors, window) is None
    assert len(errors) == len(expected), errors
    for line, want in zip(errors, expected, strict=True):
        assert line.startswith(f"{path}{want}"), (line, want)
        assert "\n" not in line
    with pytest.raises(ProfileError) as exc:
        load_profile(path, window)
    assert str(exc.value).splitlines() == errors


def test_a_missing_or_unreadable_file_is_one_line(tmp_path: Path) -> None:
    errors: list[str] = []
    assert read_profile(tmp_path / "nope.csv", errors) is None
    assert errors == [f"{tmp_path / 'nope.csv'}: profile file not found"]
    errors = []
    assert read_profile(tmp_path, errors) is None  # a folder
    assert len(errors) == 1 and errors[0].startswith(f"{tmp_path}: cannot read the profile file")
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00t,r")
    errors = []
    assert read_profile(tmp_path / "bin.csv", errors) is None
    assert errors == [f"{tmp_path / 'bin.csv'}: cannot read the profile file: not a text file"]


def test_the_window_says_where_it_comes_from(tmp_path: Path) -> None:
    errors: list[str] = []
    read_profile(write(tmp_path, "t, r\n0, 0.1\n1, 0.3\n"), errors, (0.0, 0.2), " (the stroke)")
    assert errors[0].endswith("is outside 0..200 mm (the stroke)")
