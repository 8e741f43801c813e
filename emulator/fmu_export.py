"""Build the FMU of twinrig's plant (`twinrig export-fmu`): the slave of
:mod:`emulator.fmu_slave` with the physics modules it runs, packed by
pythonfmu into an FMI 2 co-simulation FMU.

What the FMU carries (``resources/``): the slave (``twinrig_plant.py``),
the physics (``emulator/``: ``params``, ``hydraulics``, ``valve``,
``model``, ``rig``, ``fmu_vars``), pythonfmu's own Python side, and the rig
parameters it was exported with (``rig_params.json``, the parameters' start
values). What it needs of the importer: to be loaded into a Python 3 process
(pythonfmu's binary calls the Python of the process that loads it, e.g.
fmpy; a non-Python host preloads libpython) with numpy and numba installed;
not twinrig.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from pythonfmu import FmuBuilder

from emulator.fmu_vars import PARAMS_FILE, flat_params
from emulator.params import RigParams

HERE = Path(__file__).resolve().parent
#: The physics modules the slave imports (and what they import), shipped in the FMU.
SHIPPED = ("__init__.py", "params.py", "hydraulics.py", "valve.py", "model.py", "rig.py",
           "fmu_vars.py")
SCRIPT_NAME = "twinrig_plant.py"


class ExportError(ValueError):
    """The FMU cannot be written (a one-line message)."""


def export_fmu(out: str | Path, params: RigParams | None = None) -> Path:
    """Write the plant's FMU to ``out`` (a ``.fmu`` path) with ``params`` (default: the
    emulator's defaults) as the parameters' start values; returns the path."""
    dest = Path(out)
    if dest.suffix != ".fmu":
        raise ExportError(f"{dest}: an FMU file name ends in .fmu")
    if not dest.parent.exists():
        raise ExportError(f"{dest}: folder {str(dest.parent)!r} does not exist")
    params = params or RigParams()
    with tempfile.TemporaryDirectory(prefix="twinrig_fmu_") as tmp:
        src = Path(tmp) / "src"
        pkg = src / "emulator"
        pkg.mkdir(parents=True)
        for name in SHIPPED:
            shutil.copy2(HERE / name, pkg / name)
        shutil.copy2(HERE / "fmu_slave.py", src / SCRIPT_NAME)
        (src / PARAMS_FILE).write_text(json.dumps(flat_params(params), indent=1) + "\n")
        built = FmuBuilder.build_FMU(src / SCRIPT_NAME, dest=dest,
                                     project_files=[pkg, src / PARAMS_FILE])
    return Path(built)
