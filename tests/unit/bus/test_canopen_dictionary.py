"""The CANopen object dictionaries and their EDS files: shipped == generated, and each
file read back by canopen's own EDS parser (``canopen.import_od``) is the dictionary the
emulator serves, consistent as CiA 306 / CiA 301 ask."""

from __future__ import annotations

import tomllib
from pathlib import Path

import canopen
import pytest
from canopen.objectdictionary import ODRecord, ODVariable

from bus.canopen import dictionary as d


def _variables(od: canopen.ObjectDictionary) -> dict[tuple[int, int], ODVariable]:
    out: dict[tuple[int, int], ODVariable] = {}
    for obj in od.values():
        for v in (obj.values() if isinstance(obj, ODRecord) else (obj,)):
            out[(v.index, v.subindex)] = v
    return out


@pytest.mark.parametrize("kind", d.KINDS)
def test_shipped_eds_is_generated_from_the_dictionary(kind: str) -> None:
    assert d.eds_path(kind).read_text() == d.render_eds(kind), \
        "run python -m bus.canopen.dictionary --write"


def test_the_check_mode_says_which_file_is_stale(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(d, "EDS_DIR", tmp_path)
    assert d.main(["--write"]) == 0
    assert d.main(["--check"]) == 0
    (tmp_path / "twinrig-io.eds").write_text("[FileInfo]\n")
    assert d.main(["--check"]) == 1
    assert "twinrig-io.eds: differs" in capsys.readouterr().err


@pytest.mark.parametrize("kind,node_id", [("valve", 0x11), ("encoder", 0x22), ("io", 0x30)])
def test_canopen_reads_the_eds_back_as_the_dictionary(kind: str, node_id: int) -> None:
    eds = canopen.import_od(str(d.eds_path(kind)), node_id)
    ours = d.build(kind, node_id)
    got, want = _variables(eds), _variables(ours)
    assert got.keys() == want.keys()
    for key, w in want.items():
        g = got[key]
        assert (g.data_type, g.access_type, g.pdo_mappable, g.default) == \
               (w.data_type, w.access_type, w.pdo_mappable, w.default), f"{key[0]:#x}.{key[1]}"
    # node-relative values resolved by canopen for this node
    assert eds[0x1018][4].default == node_id
    assert eds[0x1014].default == 0x80 + node_id
    assert eds[0x1800][1].default == 0x180 + node_id
    assert eds[0x1018][1].default == d.VENDOR_ID == eds.device_information.vendor_number
    assert eds[0x1018][2].default == d.PRODUCT_CODES[kind]
    assert eds[0x1000].default & 0xFFFF == int(kind == "valve") * 408 + \
        int(kind == "encoder") * 406 + int(kind == "io") * 401


@pytest.mark.parametrize("kind", d.KINDS)
def test_eds_is_consistent_as_cia_306_and_301_ask(kind: str) -> None:
    od = canopen.import_od(str(d.eds_path(kind)), 5)
    for index in (0x1000, 0x1001, 0x1018):  # CiA 301's mandatory objects
        assert index in od
    assert od[0x1018][0].default == 4
    counts = {0x1003, *range(0x1600, 0x1800), *range(0x1A00, 0x1C00)}  # sub 0: a count
    for obj in od.values():  # sub 0 of a record: its highest sub-index
        if isinstance(obj, ODRecord) and obj.index not in counts:
            assert obj[0].default == max(obj.subindices), f"{obj.index:#x}"
    rpdos = [i for i in od if 0x1400 <= i < 0x1600]
    tpdos = [i for i in od if 0x1800 <= i < 0x1A00]
    assert od.device_information.nr_of_RXPDO == len(rpdos)
    assert od.device_information.nr_of_TXPDO == len(tpdos)
    for com in (*rpdos, *tpdos):
        mapping = od[com + 0x200]
        bits = 0
        for n in range(1, mapping[0].default + 1):
            entry = mapping[n].default
            index, sub, length = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            target = od[index] if isinstance(od[index], ODVariable) else od[index][sub]
            assert target.pdo_mappable, f"{com:#x} maps {index:#x}.{sub}, not PDO-mappable"
            assert len(target) == length
            assert target.writable if com < 0x1800 else target.readable
            bits += length
        assert bits <= 64
        assert od[com][2].default == d.TRANSMISSION_SYNC
        enabled = not od[com][1].default & d.PDO_NOT_VALID
        assert enabled == bool(mapping[0].default)


def test_default_pdos_are_the_contract() -> None:
    valve = d.build("valve", 0x11)
    assert valve[0x1400][1].default == 0x211 and valve[0x1800][1].default == 0x191
    assert [valve[0x1600][n].default for n in (1, 2)] == [0x60400010, 0x63000110]
    assert [valve[0x1A00][n].default for n in (1, 2)] == [0x60410010, 0x63010110]
    enc = d.build("encoder", 0x21)
    assert [enc[0x1A00][n].default for n in (1, 2)] == [0x60040020, 0x60300110]
    assert enc[0x6005][1].default == 1000
    io = d.build("io", 0x30)
    assert io[0x1600][1].default == 0x62000108
    assert io[0x1801][1].default == 0x2B0


def test_build_refuses_a_bad_kind_or_node_id() -> None:
    with pytest.raises(ValueError, match="unknown CANopen node kind 'pump'"):
        d.build("pump", 1)
    with pytest.raises(ValueError, match=r"1\.\.127, got 128"):
        d.build("valve", 128)


def test_the_eds_files_are_package_data() -> None:
    """An installed wheel has them (pip wheel . lists bus/canopen/eds/*.eds)."""
    root = Path(__file__).resolve().parents[3]
    with open(root / "pyproject.toml", "rb") as fh:
        data = tomllib.load(fh)["tool"]["setuptools"]["package-data"]
    pkg = root / "bus" / "canopen"
    shipped = {p for pattern in data.get("bus.canopen", []) for p in pkg.glob(pattern)}
    assert {d.eds_path(k) for k in d.KINDS} <= shipped
