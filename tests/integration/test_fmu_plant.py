"""FMU plants: `twinrig export-fmu` out, `--plant fmu:PATH.fmu` in.

The independent parties: fmpy loads, validates and simulates the exported
FMU on its own; a small FMI 2 co-simulation FMU of another plant (each rod
an integrator, x' = k v) is written here with pythonfmu from a few lines of
Python, with its own variable names, and checked against scipy's solve_ivp.
The FMUs are built once per module into a temporary folder.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import textwrap
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from emulator.daq import dac_code, dac_volts
from emulator.fmu_export import export_fmu
from emulator.fmu_vars import flat_params
from emulator.openloop import run_step
from emulator.params import RigParams
from emulator.rig import Rig
from emulator.station import Station, StationParams
from runtime.config import ConfigError, load_config
from runtime.plant_fmu import FmuMap, FmuPlantError

pytestmark = pytest.mark.timeout(300)
REPO = Path(__file__).resolve().parents[2]

#: A plant not written by twinrig: two rods, each an integrator x' = k u of its
#: valve voltage, started at parameters x0_a / x0_b.
INTEGRATOR_SLAVE = '''
import os
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Integrator(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if self.resources and os.path.exists(os.path.join(self.resources, "fail")):
            raise RuntimeError("refusing to start")
        self.k = 0.004
        self.x0_a = 0.05
        self.x0_b = 0.05
        self.u_left = 0.0
        self.u_right = 0.0
        self.pos_a = 0.05
        self.pos_b = 0.05
        for name in ("k", "x0_a", "x0_b"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        for name in ("u_left", "u_right"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("pos_a", "pos_b"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.pos_a, self.pos_b = self.x0_a, self.x0_b

    def do_step(self, current_time, step_size):
        self.pos_a += self.k * self.u_left * step_size
        self.pos_b += self.k * self.u_right * step_size
        return True
'''
#: The same plant as an FMI 3 co-simulation FMU (pythonfmu3).
INTEGRATOR3_SLAVE = '''
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64


class Integrator3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.k = 0.004
        self.x0_a = 0.05
        self.x0_b = 0.05
        self.u_left = 0.0
        self.u_right = 0.0
        self.pos_a = 0.05
        self.pos_b = 0.05
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        for name in ("k", "x0_a", "x0_b"):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.fixed))
        for name in ("u_left", "u_right"):
            self.register_variable(Float64(name, causality=Fmi3Causality.input))
        for name in ("pos_a", "pos_b"):
            self.register_variable(Float64(name, causality=Fmi3Causality.output))

    def exit_initialization_mode(self):
        self.pos_a, self.pos_b = self.x0_a, self.x0_b

    def do_step(self, current_time, step_size):
        self.pos_a += self.k * self.u_left * step_size
        self.pos_b += self.k * self.u_right * step_size
        self.time = current_time + step_size
        return True
'''
INTEGRATOR_MAP = {"v1": "u_left", "v2": "u_right", "x1": "pos_a", "x2": "pos_b",
                  "start1": "x0_a", "start2": "x0_b"}
K_M_S_V = 0.004


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """twinrig's plant and the integrator, built once; with the build times."""
    from pythonfmu import FmuBuilder

    folder = tmp_path_factory.mktemp("fmus")
    t0 = time.perf_counter()
    plant = export_fmu(folder / "twinrig_plant.fmu")
    t1 = time.perf_counter()
    src = folder / "src"
    src.mkdir()
    (src / "integrator.py").write_text(INTEGRATOR_SLAVE)
    integrator = Path(FmuBuilder.build_FMU(src / "integrator.py", dest=folder / "integrator.fmu"))
    t2 = time.perf_counter()
    from pythonfmu3 import FmuBuilder as Fmu3Builder

    src3 = folder / "src3"
    src3.mkdir()
    (src3 / "integrator3.py").write_text(INTEGRATOR3_SLAVE)
    integrator3 = Path(Fmu3Builder.build_FMU(src3 / "integrator3.py",
                                             dest=folder / "integrator3.fmu"))
    # a model-exchange-only description of the same integrator
    me = folder / "integrator_me.fmu"
    with zipfile.ZipFile(integrator) as zin, zipfile.ZipFile(me, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"<CoSimulation", b"<ModelExchange")
            zout.writestr(item, data)
    # one whose slave refuses to start (its __init__ raises: fmi2Instantiate fails)
    failing = folder / "integrator_fails.fmu"
    failing.write_bytes(integrator.read_bytes())
    with zipfile.ZipFile(failing, "a") as z:
        z.writestr("resources/fail", "")
    sys.stderr.write(f"[fmu] build: twinrig plant {t1 - t0:.2f} s, integrator {t2 - t1:.2f} s\n")
    return {"plant": plant, "integrator": integrator, "integrator3": integrator3, "me": me,
            "failing": failing}


# ---- export-fmu: fmpy validates and simulates it -------------------------------------


def test_fmpy_validates_the_export(fmus: dict[str, Path]) -> None:
    assert validate_fmu(str(fmus["plant"])) == []
    md = read_model_description(str(fmus["plant"]))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    assert md.modelExchange is None
    by_name = {v.name: v for v in md.modelVariables}
    params = flat_params(RigParams())
    # every rig parameter is an FMU parameter, its start the emulator's default
    for name, value in params.items():
        v = by_name[name]
        assert v.causality == "parameter", name
        assert float(v.start) == pytest.approx(value, rel=1e-15), name
    assert float(by_name["ax2.mass_kg"].start) == 55.0
    assert by_name["substeps_per_ms"].type == "Integer"
    ins = {v.name for v in md.modelVariables if v.causality == "input"}
    outs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert ins == {f"ax{i}.{n}" for i in (1, 2) for n in ("valve_v", "supply_on", "load_force_n")}
    assert outs == {f"ax{i}.{n}" for i in (1, 2)
                    for n in ("pos_m", "vel_m_s", "p1_pa", "p2_pa", "ps_pa", "spool")}


def _step_input(volts: float, stop_s: float) -> np.ndarray:
    return np.array([(0.0, volts), (stop_s, volts)],
                    dtype=[("time", np.float64), ("ax1.valve_v", np.float64)])


def test_fmpy_simulates_the_7v_step(fmus: dict[str, Path]) -> None:
    """fmpy's own simulation loop: the 7 V step moves axis 1 at Table 1's steady
    velocity (0.102 m/s, the emulator's calibration target), axis 2 stays."""
    r = simulate_fmu(str(fmus["plant"]), stop_time=1.0, step_size=1e-3, output_interval=5e-3,
                     input=_step_input(7.0, 1.0),
                     output=["ax1.pos_m", "ax1.vel_m_s", "ax2.pos_m", "ax1.ps_pa"])
    late = r["time"] > 0.5
    v = np.polyfit(r["time"][late], r["ax1.pos_m"][late], 1)[0]
    assert v == pytest.approx(0.1020, rel=0.01)
    assert r["ax1.vel_m_s"][-1] == pytest.approx(0.1020, rel=0.01)
    # axis 2, its spool closed, creeps as the emulator's own Rig does (seal leakage)
    rig = Rig(start_pos_m=(0.01, 0.01))
    rig.set_valve_input(1, 7.0)
    rig.advance(1.0)
    assert r["ax2.pos_m"][-1] == pytest.approx(rig.position_m(2), abs=1e-9)
    assert r["ax1.pos_m"][-1] == pytest.approx(rig.position_m(1), abs=1e-9)
    # a parameter set through fmpy reaches the physics: half the valve gain, half the speed
    k = flat_params(RigParams())["ax1.k_valve_m3_s_sqrtpa"]
    r2 = simulate_fmu(str(fmus["plant"]), stop_time=1.0, step_size=1e-3, output_interval=5e-3,
                      input=_step_input(7.0, 1.0), output=["ax1.pos_m"],
                      start_values={"ax1.k_valve_m3_s_sqrtpa": k / 2})
    v2 = np.polyfit(r2["time"][late], r2["ax1.pos_m"][late], 1)[0]
    assert v2 == pytest.approx(v / 2, rel=0.05)
    # without supply nothing moves (started unpressurised, the power unit off)
    r3 = simulate_fmu(str(fmus["plant"]), stop_time=0.5, step_size=1e-3, output_interval=5e-3,
                      input=_step_input(7.0, 0.5), output=["ax1.pos_m"],
                      start_values={"pressurised": False, "ax1.supply_on": False})
    assert abs(r3["ax1.pos_m"][-1] - 0.01) < 1e-4


def test_the_fmu_carries_the_physics(fmus: dict[str, Path], tmp_path: Path) -> None:
    """A Python without twinrig (numpy, numba and fmpy only) simulates the FMU: what
    it runs is in its resources/."""
    site = sysconfig.get_paths()["purelib"]
    code = textwrap.dedent(f"""
        import sys
        sys.path.append({site!r})
        try:
            import emulator
        except ImportError:
            pass
        else:
            raise SystemExit("twinrig is importable: the test proves nothing")
        from fmpy import simulate_fmu
        import numpy as np
        inp = np.array([(0.0, 7.0), (0.3, 7.0)], dtype=[("time", float), ("ax1.valve_v", float)])
        r = simulate_fmu({str(fmus["plant"])!r}, stop_time=0.3, step_size=1e-3, input=inp,
                         output=["ax1.pos_m"])
        print(r["ax1.pos_m"][-1])
    """)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-S", "-c", code], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert float(out.stdout.split()[-1]) > 0.02  # moved from 10 mm


# ---- --plant fmu: the round trip ----------------------------------------------------------


def test_round_trip_7v_step(fmus: dict[str, Path]) -> None:
    """The exported FMU as the station's plant, on the calibration's 7 V step of each
    axis: its position trace against the physics plant's (emulator.openloop.run_step,
    the Rig without the station), max |dx| over the stroke travelled, within 1 %."""
    plant = f"fmu:{fmus['plant']}"
    for axis in (1, 2):
        ref = run_step(7.0, 1.5, axis=axis, start_pos_m=0.01)
        st = Station(plant=plant, start_pos_m=(0.01, 0.01), pressurised=True)
        pos = [st.truth(axis).pos_m]
        for _ in range(len(ref.t_s) - 1):
            st.write_dac(axis, dac_code(7.0))
            st.write_dac(3 - axis, dac_code(0.0))
            st.advance_ticks(5)
            pos.append(st.truth(axis).pos_m)
        x = np.asarray(pos)
        travelled = float(ref.pos_m.max() - ref.pos_m.min())
        err = float(np.max(np.abs(x - ref.pos_m))) / travelled
        sys.stderr.write(f"[fmu] axis {axis} 7 V step ({dac_volts(dac_code(7.0)):.5f} V after "
                         f"the DAC): max |dx| = {err * 100:.4f} % of {travelled * 1e3:.1f} mm\n")
        assert travelled > 0.1
        assert err < 0.01


def test_a_loaded_fmu_leaves_sys_path_as_it_was(fmus: dict[str, Path]) -> None:
    """pythonfmu puts the FMU's resources (with its own copy of `emulator`) first on
    sys.path to import its slave; processes forked from this one later must import the
    installed package, so the plant takes the entry out again."""
    before = list(sys.path)
    st = Station(plant=f"fmu:{fmus['plant']}", start_pos_m=(0.01, 0.01), pressurised=True)
    st.advance_ticks(5)
    assert sys.path == before
    assert st.truth(1).pos_m == pytest.approx(0.01, abs=1e-3)


@pytest.fixture(scope="module")
def physics_step(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The paper's step with LADRC-SC on the physics plant, in one process (lockstep)."""
    from twinrig.closedloop import RunSpec
    from twinrig.experiments import simulate

    res = simulate(RunSpec("step", sync="ladrc"), tmp_path_factory.mktemp("physics_step"))
    return res.metrics


def _assert_metrics_close(got: dict[str, Any], want: dict[str, Any]) -> None:
    keys = ("max_abs_m", "mean_abs_m", "std_abs_m")
    pairs = [(got["sync_error"], want["sync_error"], "sync")]
    pairs += [(got["tracking_error"][a], want["tracking_error"][a], a) for a in ("axis1", "axis2")]
    for g, w, what in pairs:
        for key in keys:
            assert g[key] == pytest.approx(w[key], rel=0.01), (what, key, g[key], w[key])


def test_round_trip_closed_loop(fmus: dict[str, Path], physics_step: dict[str, Any],
                                tmp_path: Path) -> None:
    """The same step on the FMU plant, in one process: identification (through the FMU)
    and metrics within 1 % of the physics plant's."""
    from twinrig.closedloop import RunSpec
    from twinrig.experiments import simulate

    res = simulate(RunSpec("step", sync="ladrc", plant=f"fmu:{fmus['plant']}"), tmp_path)
    assert res.metrics["plant"] == f"fmu:{fmus['plant']}"
    _assert_metrics_close(res.metrics, physics_step)


def test_round_trip_over_the_bus(fmus: dict[str, Path], physics_step: dict[str, Any],
                                 tmp_path: Path) -> None:
    """`twinrig experiment --plant fmu:` (emulator and controller processes over Zenoh,
    lockstep; the FMU inside the emulator process, a relative path on the command
    line): metrics within 1 % of the physics plant's in-process run."""
    (tmp_path / "rig.fmu").write_bytes(fmus["plant"].read_bytes())
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-m", "twinrig.cli", "experiment", "step",
                          "--plant", "fmu:rig.fmu", "--transport", "zenoh", "--clock",
                          "lockstep", "--out", "run"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["plant"] == f"fmu:{tmp_path / 'rig.fmu'}"
    _assert_metrics_close(m, physics_step)


# ---- an FMU not written by twinrig ------------------------------------------------------------


def _config(tmp_path: Path, fmu: Path, table: dict[str, str], name: str = "rig.toml") -> Path:
    lines = ["[emulator]", f'plant = "fmu:{fmu.name}"', "", "[plant.fmu]"]
    lines += [f'{k} = "{v}"' for k, v in table.items()]
    cfg = tmp_path / name
    if fmu.parent != tmp_path:
        (tmp_path / fmu.name).write_bytes(fmu.read_bytes())
    cfg.write_text("\n".join(lines) + "\n")
    return cfg


@pytest.mark.parametrize("which", ["integrator", "integrator3"])
def test_foreign_fmu_follows_the_analytic_solution(fmus: dict[str, Path], tmp_path: Path,
                                                   which: str) -> None:
    """The integrator (FMI 2, and FMI 3) mapped by [plant.fmu] (a relative path in the
    file): the station's rods follow x(t) = x0 + k v t as scipy integrates it, through
    the DAC's volts."""
    cfg = load_config(_config(tmp_path, fmus[which], INTEGRATOR_MAP))
    assert cfg.emulator.plant == f"fmu:{tmp_path / fmus[which].name}"
    assert read_model_description(str(fmus[which])).fmiVersion == \
        ("3.0" if which == "integrator3" else "2.0")
    st = Station(StationParams(fmu=cfg.fmu), plant=cfg.emulator.plant,
                 start_pos_m=(0.02, 0.15), pressurised=True)
    volts = {1: 3.0, 2: -2.5}
    t = [0.0]
    pos: dict[int, list[float]] = {1: [st.truth(1).pos_m], 2: [st.truth(2).pos_m]}
    for _ in range(200):  # 1 s of 5 ms periods
        for a in (1, 2):
            st.write_dac(a, dac_code(volts[a]))
        st.advance_ticks(5)
        t.append(st.t_s)
        for a in (1, 2):
            pos[a].append(st.truth(a).pos_m)
    applied = [dac_volts(dac_code(volts[a])) for a in (1, 2)]
    ref = solve_ivp(lambda _t, x: [K_M_S_V * applied[0], K_M_S_V * applied[1]], (0.0, 1.0),
                    [0.02, 0.15], t_eval=np.asarray(t), rtol=1e-10, atol=1e-12)
    # the commands act from the tick they are written in: no lag, rounding only
    for i, a in enumerate((1, 2)):
        err = np.max(np.abs(np.asarray(pos[a]) - ref.y[i]))
        assert err < 1e-12, (a, err)
        assert abs(pos[a][-1] - pos[a][0]) > 0.009
    s = st.truth(1)
    assert s.vel_m_s == pytest.approx(K_M_S_V * applied[0], rel=1e-9)  # from positions
    assert np.isnan(s.p1_pa) and np.isnan(s.p2_pa)  # not mapped
    assert s.ps_pa > 0.9 * RigParams().supply1.p_max_pa  # the supply model, supply on
    assert st.read_adc(1).pos_counts > 0


# ---- one-line errors ---------------------------------------------------------------------------


def _errors(exc: pytest.ExceptionInfo[BaseException]) -> list[str]:
    return str(exc.value).splitlines()


def test_missing_variable_named_with_what_the_fmu_has(fmus: dict[str, Path],
                                                      tmp_path: Path) -> None:
    bad = dict(INTEGRATOR_MAP, x2="pos_c", v2="", vel1="k")
    with pytest.raises(ConfigError) as exc:
        load_config(_config(tmp_path, fmus["integrator"], bad))
    lines = _errors(exc)
    assert any("[plant.fmu] v2 is required" in line for line in lines), lines
    miss = [line for line in lines if "x2" in line and "'pos_c'" in line]
    assert len(miss) == 1, lines
    assert "pos_a, pos_b" in miss[0]  # what it has
    assert any("vel1" in line and "has 'k' as parameter, not output/local" in line
               for line in lines), lines
    # the default map (twinrig's export's names) on a foreign FMU: every name, one line each
    with pytest.raises(FmuPlantError) as exc2:
        Station(plant=f"fmu:{fmus['integrator']}")
    assert any("'ax1.valve_v'" in line and "u_left, u_right" in line
               for line in _errors(exc2)), _errors(exc2)


def test_model_exchange_only(fmus: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(_config(tmp_path, fmus["me"], INTEGRATOR_MAP))
    (line,) = _errors(exc)
    assert "model-exchange FMU" in line and "co-simulation" in line


def test_fails_to_instantiate(fmus: dict[str, Path]) -> None:
    with pytest.raises(FmuPlantError) as exc:
        Station(StationParams(fmu=FmuMap(**{k: INTEGRATOR_MAP.get(k, "") for k in
                                            FmuMap.__dataclass_fields__})),
                plant=f"fmu:{fmus['failing']}")
    (line,) = _errors(exc)
    assert "fails to instantiate" in line


def test_cli_one_line_errors(fmus: dict[str, Path], tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    """`twinrig emulator` / `simulate` / `experiment` / `export-fmu`: a missing FMU, a bad
    map, a bad plant name, a bad folder: exit 2, one line each, no traceback (the first
    as its own process)."""
    from twinrig.cli import main

    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-m", "twinrig.cli", "emulator", "--plant",
                          "fmu:nowhere.fmu"], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"twinrig: error: defaults: [emulator] plant: FMU '{tmp_path / 'nowhere.fmu'}' not "
        f"found"], out.stderr
    cases = [
        (["simulate", "step", "--plant", f"fmu:{tmp_path / 'nowhere.fmu'}"], "not found"),
        (["experiment", "step", "--plant", f"fmu:{fmus['integrator']}"], "'ax1.valve_v'"),
        (["simulate", "step", "--plant", "fmu:"], "fmu:PATH.fmu"),
        (["export-fmu", "--out", str(tmp_path / "no" / "x.fmu")], "does not exist"),
    ]
    for argv, what in cases:
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own exit for a bad --plant
            code = exc.code  # type: ignore[assignment]
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        assert "Traceback" not in err and what in err, (argv, err)
        assert all(line.startswith("twinrig") for line in err.strip().splitlines()), err


def test_export_cli(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-m", "twinrig.cli", "export-fmu", "--out",
                          "rig.fmu"], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert validate_fmu(str(tmp_path / "rig.fmu")) == []
    with zipfile.ZipFile(tmp_path / "rig.fmu") as z:
        baked = json.loads(z.read("resources/rig_params.json"))
    assert baked == flat_params(RigParams())


def test_load_and_supply_reach_the_fmu(fmus: dict[str, Path]) -> None:
    """The station's load force and its PLC's power-unit outputs drive the FMU's inputs
    as they drive the physics plant: a 3 kN load on axis 1 slows its 7 V step alike; an
    unpressurised station (PLC outputs off) does not extend either (the load pushes both
    back alike)."""
    runs = {}
    for plant in ("physics", f"fmu:{fmus['plant']}"):
        for pressurised in (True, False):
            st = Station(StationParams(load_force_n=(3000.0, 0.0)), plant=plant,
                         start_pos_m=(0.01, 0.01), pressurised=pressurised)
            for _ in range(100):
                st.write_dac(1, dac_code(7.0))
                st.write_dac(2, dac_code(0.0))
                st.advance_ticks(5)
            runs[plant.partition(":")[0], pressurised] = (st.truth(1).pos_m, st.truth(1).ps_pa)
    free = run_step(7.0, 0.5, axis=1, start_pos_m=0.01).pos_m[-1]
    (x_p, ps_p), (x_f, ps_f) = runs["physics", True], runs["fmu", True]
    assert x_f == pytest.approx(x_p, abs=1e-4 * (x_p - 0.01))
    assert ps_f == pytest.approx(ps_p, rel=1e-4)
    assert x_p - 0.01 < 0.97 * (free - 0.01)  # the load did slow it
    (x_p, ps_p), (x_f, ps_f) = runs["physics", False], runs["fmu", False]
    assert x_f == pytest.approx(x_p, abs=1e-6)
    assert x_f < 0.01 and ps_f < 1e5
