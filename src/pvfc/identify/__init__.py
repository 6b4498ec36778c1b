"""Identification of the robots' parameters and odometry calibration from their own logs
(issue 32; docs/identification.md).

:func:`simulate_log` runs the ``identify`` protocol (``identify.yaml`` here: each robot
of the ``experiment`` preset alone, on the floor and on blocks, under seeded multisine
torques, then the odometry's straight run and UMBmark squares) and returns its log;
:func:`identify` turns a log (that dict or a netCDF file, :mod:`pvfc.identify.log`) into
:class:`Identified`: per robot the calibrated ``r_w``, ``b`` (:mod:`.odometry`) and the
dynamic parameters with standard errors and identifiability (:mod:`.estimate`), as a
``controller.model`` YAML snippet (:meth:`Identified.snippet`) and a report.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from pvfc.identify.attached import attached_record, identify_payload
from pvfc.identify.estimate import PHYSICAL, Estimate, identify_robot
from pvfc.identify.excitation import Multisine
from pvfc.identify.log import read_log, write_log
from pvfc.identify.odometry import Calibration, umbmark
from pvfc.identify.runs import Friction, Protocol, excitation_record, odometry_records
from pvfc.io.netcdf import _check_declared_size
from pvfc.models.payload import Payload, rod
from pvfc.models.robot import RobotParams, nomad_scout
from pvfc.runtime import ensure_x64
from pvfc.safeio.atomic import write_text
from pvfc.safeio.places import check_file, written
from pvfc.safeio.render import clip
from pvfc.scenarios.load import ScenarioError, load_scenario

__all__ = [
    "NOT_IDENTIFIED",
    "Identified",
    "identify",
    "identify_to_file",
    "load_protocol",
    "read_log",
    "simulate_log",
    "write_log",
]

#: what these runs cannot identify, and why (the report names them)
NOT_IDENTIFIED = {
    "d": "castor offset: the castor is massless in the model, so its geometry enters the "
         "wheels' dynamics only through its mass terms; no castor-angle sensor",
    "L": "castor steering-axis distance: as d",
    "castor_mass": "no castor-angle sensor (β) among the experiment's sensors: its terms "
                   "(β-dependent) cannot be formed from the logs",
    "castor_inertia": "as castor_mass",
    "h": "joint offset: a length of the mechanism, not in the robot-alone dynamics (measure it)",
    "coulomb_smoothing": "ω_s of tanh(ϕ̇/ω_s): a structural constant of the friction model",
}


def load_protocol(source: str | Path | None = None) -> tuple[dict, Protocol]:
    """The protocol of an ``identify`` preset (default: the packaged ``identify.yaml``).

    Parameters
    ----------
    source : str or Path, optional
        A YAML file in the packaged preset's form.

    Returns
    -------
    spec : dict
        The file's mapping (``robots_from``, ``believed``, …).
    protocol : Protocol
    """
    text = (Path(source).read_text() if source is not None
            else resources.files("pvfc.identify").joinpath("identify.yaml").read_text())
    spec = yaml.safe_load(text)
    ms = {k: Multisine(**{**spec[k], "band": tuple(spec[k]["band"])})
          for k in ("excitation", "lifted")}
    keys = ("duration", "period", "substeps", "counts_per_rev", "side", "runs", "straight",
            "tape_std", "seed")
    return spec, Protocol(**ms, **{k: spec[k] for k in keys if k in spec})


def _truth(scenario: str) -> tuple[list[RobotParams], Friction, Payload | None]:
    """The true robots, wheel friction and payload of a scenario (``robots.each``,
    ``plant``, a ``rod`` payload; another payload type: ``None``, no attached run)."""
    s = load_scenario(scenario)
    each = s.robots.each or [None]
    robots = [nomad_scout(**({k: v for k, v in e.model_dump().items() if v is not None}
                             if e else {})) for e in each]
    p = s.plant
    pl = s.payload
    payload = (rod(pl.half_length, pl.mass, getattr(pl, "inertia", None))
               if getattr(pl, "type", None) == "rod" else None)
    return robots, Friction(p.viscous, p.coulomb, p.coulomb_smoothing), payload


def simulate_log(source: str | Path | None = None, robots: int | None = None) -> dict:
    """Run the ``identify`` protocol in simulation and return its log.

    Parameters
    ----------
    source : str or Path, optional
        The protocol (default: the packaged ``identify.yaml``).
    robots : int, optional
        Only the first ``robots`` robots (and no attached run).

    Returns
    -------
    dict
        The log (:func:`write_log`'s form).
    """
    ensure_x64()
    spec, pr = load_protocol(source)
    truth, friction, payload = _truth(spec["robots_from"])
    believed = nomad_scout()
    out = []
    for i, p in enumerate(truth[:robots]):
        o = odometry_records(p, believed, dataclasses.replace(pr, seed=pr.seed + i))
        o.update(side=pr.side, straight_nominal=pr.straight)
        out.append({"floor": excitation_record(p, friction, pr),
                    "lifted": excitation_record(p, friction, pr, lifted=True), "odometry": o})
    attrs = {"robots": len(out), "counts_per_rev": pr.counts_per_rev, "period": pr.period,
             "substeps": pr.substeps, "coulomb_smoothing": friction.coulomb_smoothing,
             "believed": spec.get("believed", "nomad_scout")}
    log = {"attrs": attrs, "robots": out}
    if robots is None and payload is not None:
        att = spec.get("attached", {})
        rec = attached_record(truth, friction, payload, pr, att.get("bandwidth", 10.0),
                              att.get("noise_std", 0.2), pr.seed)
        rec.update(attachments=np.asarray(payload.attachments), h=[float(p.h) for p in truth])
        log["attached"] = rec
    return log


@dataclass
class Identified:
    """The identification's result for every robot.

    Attributes
    ----------
    estimates : list of Estimate
        Dynamic parameters per robot (:class:`pvfc.identify.estimate.Estimate`).
    calibrations : list of Calibration
        Odometry per robot.
    coulomb_smoothing : float
        ``ω_s`` the friction model used (rad/s).
    payload : dict or None
        ``mass``, ``inertia`` and standard errors from the attached run
        (:func:`pvfc.identify.attached.identify_payload`); ``None`` without one.
    """

    estimates: list[Estimate]
    calibrations: list[Calibration]
    coulomb_smoothing: float
    payload: dict | None = None

    def robots(self) -> list[dict]:
        """Each robot's identified fields of ``controller.model.robots.each``.

        Returns
        -------
        list of dict
        """
        out = []
        for e, c in zip(self.estimates, self.calibrations, strict=True):
            v = e.values
            out.append({"m_b": v["m_b"], "I_b": v["I_b"], "a": v["a"], "I_w": v["I_w"],
                        "r_w": c.r_w, "b": c.b})
        return out

    def model(self) -> dict:
        """The ``controller.model`` section (nominal preset for what is not identified).

        Returns
        -------
        dict
        """
        fr = [(e.values["viscous"], e.values["coulomb"]) for e in self.estimates]
        # one friction for all robots in the schema: the mean of the robots' estimates
        v, c = (float(x) for x in np.mean(fr, axis=0))
        out = {"robots": {"preset": "nomad_scout", "each": self.robots()},
               "friction": {"viscous": v, "coulomb": c,
                            "coulomb_smoothing": self.coulomb_smoothing}}
        if self.payload is not None:
            out["payload"] = {"mass": self.payload["mass"], "inertia": self.payload["inertia"]}
        return out

    def snippet(self) -> str:
        """The ``controller.model`` YAML snippet.

        Returns
        -------
        str
        """
        return yaml.safe_dump({"controller": {"model": self.model()}}, sort_keys=False)

    def report(self) -> str:
        """Each parameter's estimate, standard error and identifiability, per robot.

        Returns
        -------
        str
        """
        lines = []
        for i, (e, c) in enumerate(zip(self.estimates, self.calibrations, strict=True)):
            lines.append(f"robot {i}: floor regressor rank {e.floor_rank}/6, with the run on "
                         f"blocks {e.stacked_rank}/6, condition {e.condition:.3g}, "
                         f"output-error rms {e.rms_angle:.3g} rad")
            for null in e.floor_null:
                combo = " + ".join(f"{w:+.4g} {k}" for k, w in null.items() if abs(w) > 1e-6)
                lines.append(f"  floor alone cannot see: {combo}")
            lines.append(f"  r_w = {c.r_w:.6g} ± {c.r_w_stderr:.2g} m (straight run), "
                         f"b = {c.b:.6g} ± {c.b_stderr:.2g} m (UMBmark, E_b {c.E_b:.5f}, "
                         f"E_d {c.E_d:.5f}, return error {c.return_error:.3f} m)")
            for k in PHYSICAL:
                lines.append(f"  {k:9s} = {e.values[k]: .6g} ± {e.stderr[k]:.2g}  identifiable")
        if self.payload is not None:
            pl = self.payload
            lines.append(f"payload (attached run): mass = {pl['mass']:.5g} ± "
                         f"{pl['mass_stderr']:.2g} kg, inertia = {pl['inertia']:.5g} ± "
                         f"{pl['inertia_stderr']:.2g} kg m²  identifiable")
        for k, why in NOT_IDENTIFIED.items():
            lines.append(f"not identified: {k}: {why}")
        return "\n".join(lines)


def identify(log: dict | str | Path) -> Identified:
    """Identify every robot of a log: odometry first, then the dynamics.

    Parameters
    ----------
    log : dict or str or Path
        :func:`simulate_log`'s dict or a netCDF file (:func:`write_log`'s layout).

    Returns
    -------
    Identified
    """
    ensure_x64()
    if not isinstance(log, dict):
        log = read_log(log)
    a = log["attrs"]
    cpr, T, ws = int(a["counts_per_rev"]), float(a["period"]), float(a["coulomb_smoothing"])
    nominal = nomad_scout()
    ests, cals = [], []
    for r in log["robots"]:
        o = r["odometry"]
        c = umbmark(o, float(o["side"]), float(o["straight_nominal"]))
        ests.append(identify_robot(r["floor"], r["lifted"], c.r_w, c.b, ws, cpr, T, nominal,
                                   int(a.get("substeps", 2)), (c.r_w_stderr, c.b_stderr)))
        cals.append(c)
    payload = None
    if "attached" in log:
        att = log["attached"]
        payload = identify_payload(att, [(c.r_w, c.b) for c in cals], att["attachments"],
                                   list(att["h"]), cpr, T)
    return Identified(ests, cals, ws, payload)


def identify_to_file(log: str | Path, out: str | Path | None = None) -> str:
    """``pvfc identify LOG.nc [--out model.yaml]``: identify, write the snippet, report.

    Parameters
    ----------
    log : str or Path
        The netCDF log (:mod:`pvfc.identify.log`).
    out : str or Path, optional
        Where the ``controller.model`` YAML snippet goes (none: only printed).

    Returns
    -------
    str
        The report followed by the snippet.

    Raises
    ------
    ValueError
        The log is missing, not in the layout of :mod:`pvfc.identify.log`, declares
        arrays beyond the memory limit, or its data identify nothing; ``out`` cannot be
        written or is the log (:class:`~pvfc.safeio.places.OutputError`).
    """
    path = Path(log)
    if not path.is_file():
        raise ValueError(f"LOG {path}: no such file (an identification log, .nc)")
    if out is not None:  # before the work: a place the snippet can go, not the log
        check_file(out, "--out", inputs=[path], need_bytes=2**16)  # the log named first
        check_file(out, "--out", suffixes=(".yaml", ".yml"))
    try:
        _check_declared_size(path, f"LOG {path}")  # a small file may declare huge arrays
        log_data = read_log(path)
    except ScenarioError:
        raise
    except (OSError, KeyError) as e:
        raise ValueError(f"LOG {path}: not an identification log ({e})") from e
    except ValueError as e:
        raise ValueError(f"LOG {path}: not an identification log: {e}") from None
    try:
        result = identify(log_data)
    except (ArithmeticError, IndexError, KeyError, TypeError, np.linalg.LinAlgError) as e:
        raise ValueError(
            f"LOG {path}: cannot identify from it ({type(e).__name__}: {clip(str(e), 200)})"
        ) from None
    snippet = result.snippet()
    if out is not None:
        with written(out):
            write_text(out, snippet)  # atomically
    return result.report() + "\n\n" + snippet
