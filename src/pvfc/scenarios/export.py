"""A scenario's MuJoCo model as a file: ``pvfc export-mjcf`` as a library function.

The MJCF of :func:`pvfc.plants.mjcf.generate_mjcf` for the scenario's robots and
payload, placed at its initial state, with the settings of ``plant.mujoco`` whatever
``plant.type`` is, for MuJoCo's viewer (``python -m mujoco.viewer --mjcf FILE.xml``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from pvfc.plants.mjcf import generate_mjcf
from pvfc.runtime import configure
from pvfc.safeio.atomic import write_text
from pvfc.safeio.places import OutputError, check_file
from pvfc.scenarios.build import mjcf_options
from pvfc.scenarios.load import ScenarioError
from pvfc.scenarios.run import build_checked
from pvfc.scenarios.schema import Scenario

__all__ = ["export_mjcf", "scenario_mjcf"]


def scenario_mjcf(s: Scenario) -> str:
    """The scenario's MJCF text, checked by loading it into MuJoCo.

    Parameters
    ----------
    s : Scenario
        A validated scenario (any ``plant.type``).

    Returns
    -------
    str
        The model, as MuJoCo's ``MjModel.from_xml_string`` loads it.

    Raises
    ------
    ScenarioError
        The scenario cannot be built, or MuJoCo refuses the model.
    """
    import mujoco

    configure()  # float64: the initial state is computed by the built loop
    built = build_checked(s)
    try:
        xml = generate_mjcf(
            built.robots, built.payload, options=mjcf_options(s),
            plant_options=built.loop.plant.model.options, initial=built.loop.initial.plant,
            shape=s.payload.type, name=s.name,
        )  # fmt: skip
        mujoco.MjModel.from_xml_string(xml)  # refuse to write a model MuJoCo cannot load
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    return xml


def export_mjcf(s: Scenario, out, *, inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Write the scenario's MJCF (:func:`scenario_mjcf`) to ``out``, atomically.

    Parameters
    ----------
    s : Scenario
        A validated scenario.
    out : str or path-like
        The ``.xml`` file (its folder created).
    inputs : iterable of str or path-like
        The files the scenario was read from: ``out`` may not replace one.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ScenarioError
        As :func:`scenario_mjcf`.
    OutputError
        ``out`` cannot be a new file (:func:`pvfc.safeio.places.check_file`).
    """
    out = check_file(out, inputs=inputs)  # before the model is built
    xml = scenario_mjcf(s)
    try:
        write_text(out, xml)
    except OSError as e:  # a full disk, a folder made read-only meanwhile
        raise OutputError(f"--out {out}: cannot write it ({e.strerror or e})") from None
    return out
