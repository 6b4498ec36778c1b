"""Gains tuned by gradients through the sampled simulation.

A run is one compiled, differentiable function of the loop's parameters
(:class:`~pvfc.sim.loop.LoopParams`). :func:`tune` differentiates an objective computed
from a whole run with respect to chosen scenario values (:mod:`.tunable`) and descends
with Adam (``optax``) on box-transformed coordinates: each value ``x ∈ [lo, hi]`` is
``lo + (hi − lo) σ(u)``, or ``exp`` of that on a log scale when both bounds have the
same sign, so every step stays inside the bounds and the scale of ``u`` is the same
for a gain of 2 and a pole at −50.

The objective (:class:`Objective`), over the metrics window of the run::

    J = w_c · rms(d) + w_φ · rms(φ_d − φ) + w_E · rms_i(ΔE_i/E_i(0))
        + w_ρ · max(0, ρ − ρ_max) / (1 − ρ_max)

with ``d`` the contour error, ``ΔE_i`` robot ``i``'s energy drift over the run, and ``ρ``
the largest non-symmetry multiplier of the period map linearised at the run's final
state (:mod:`.floquet`, the symmetry multipliers removed by their count and
location), a barrier that keeps the tuning away from the stability boundary. Sensor
noise, when the scenario has it, is a fixed sample per seed (common random numbers), so
``J`` is a smooth function of the parameters; a held-out seed checks the result.

Gradients are forward-mode (``jax.jacfwd``: one pass with one tangent per parameter,
no memory growth with the run's length) or reverse-mode (``jax.grad`` through the scan,
each period rematerialised, ``jax.checkpoint``).
"""

from __future__ import annotations

import json
import math
import time as _time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, fields

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pvfc.analysis import carry as cy
from pvfc.analysis import tunable as tn
from pvfc.analysis.analyze import check_analysable
from pvfc.analysis.floquet import symmetry_counts
from pvfc.analysis.steady import neutral_on_slice
from pvfc.fields.reference import desired_orientation
from pvfc.runtime import configure
from pvfc.safeio.atomic import write_text
from pvfc.safeio.places import check_file, written
from pvfc.scenarios import schema as sc
from pvfc.scenarios.limits import MAX_TUNE_STEPS
from pvfc.scenarios.load import load_scenario
from pvfc.scenarios.run import build_checked
from pvfc.sim.metrics import window_mask


@dataclass(frozen=True)
class Objective:
    """Weights of the tuning objective (module notes).

    Attributes
    ----------
    contour : weight per metre of rms contour error (default 10⁴: 1 per 0.1 mm)
    orientation : weight per radian of rms orientation error (default 10³: 1 per mrad)
    energy : weight of the rms over robots of the relative energy drift over the run
        (default 1: 1 for a drift of 100 %)
    multiplier : weight of the barrier on the largest non-symmetry multiplier (0: off)
    rho_max : where the barrier starts
    window : ``(t0, t1)`` (s) of the error terms; default the scenario's metrics window
    """

    contour: float = 1.0e4
    orientation: float = 1.0e3
    energy: float = 1.0
    multiplier: float = 0.0
    rho_max: float = 0.9999
    window: tuple[float, float] | None = None

    @classmethod
    def parse(cls, weights: Iterable[str] = (), window: str | None = None) -> Objective:
        """The objective of ``pvfc tune``'s ``--weight name=value`` and ``--window t0:t1``.

        Parameters
        ----------
        weights : iterable of str
            ``name=value`` for the weights (``contour``, ``orientation``, ``energy``,
            ``multiplier``, ``rho_max``); the others keep their defaults.
        window : str, optional
            ``t0:t1`` (s), the error terms' window.

        Returns
        -------
        Objective

        Raises
        ------
        ValueError
            A malformed weight or window, or an unknown weight.
        """
        kw: dict = {}
        names = [f.name for f in fields(cls) if f.name != "window"]
        for w in weights:
            k, _, v = w.partition("=")
            try:
                if k.strip() not in names:
                    raise ValueError(k)
                kw[k.strip()] = float(v)
            except ValueError:
                raise ValueError(
                    f"--weight expects one of {', '.join(names)}=value; got {w!r}"
                ) from None
        if window is not None:
            try:
                t0, t1 = (float(x) for x in window.split(":"))
            except ValueError:
                raise ValueError(f"--window expects t0:t1, got {window!r}") from None
            kw["window"] = (t0, t1)
        return cls(**kw)


@dataclass
class TuneResult:
    """The history and outcome of :func:`tune`.

    Attributes
    ----------
    scenario : the tuned scenario's name
    vary : the tuned keys
    bounds : ``key → (lo, hi)``
    objective : the :class:`Objective`
    initial, best, final : ``{"values", "objective", "terms"}`` at the start, at the
        lowest objective seen and after the last step
    history : one dict per step: ``step``, ``values``, ``objective``, ``terms``,
        ``grad_norm`` (in the box coordinates), ``wall_s``
    holdout : the objective with another noise seed at the start and at the best values
    wall_s, compile_s : seconds in all and compiling
    settings : steps, learning rate, gradient mode, duration, window
    _tunables : the :class:`~pvfc.analysis.tunable.Tunable` s of ``vary`` (for
        :meth:`overrides`; not serialised)
    """

    scenario: str
    vary: list
    bounds: dict
    objective: Objective
    initial: dict
    best: dict
    final: dict
    history: list
    holdout: dict | None = None
    wall_s: float = 0.0
    compile_s: float = 0.0
    settings: dict = field(default_factory=dict)
    _tunables: list = field(default_factory=list, repr=False)

    def overrides(self, which: str = "best") -> list[str]:
        """The ``key=value`` overrides that put the ``which`` values in the scenario.

        Parameters
        ----------
        which : {"best", "initial", "final"}, default "best"
            Which of the results' values.

        Returns
        -------
        list of str
            One override per tuned key.
        """
        vals = getattr(self, which)["values"]
        return [t.assignment(vals[t.key]) for t in self._tunables]

    @property
    def improvement(self) -> float:
        """``1 − J_best / J_initial``."""
        return 1.0 - self.best["objective"] / self.initial["objective"]

    def to_dict(self) -> dict:
        """Everything as plain JSON types, with :attr:`improvement` and the best
        :meth:`overrides`."""
        return {
            "scenario": self.scenario,
            "vary": self.vary,
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "objective": asdict(self.objective),
            "initial": self.initial,
            "best": self.best,
            "final": self.final,
            "improvement": self.improvement,
            "overrides": self.overrides(),
            "holdout": self.holdout,
            "history": self.history,
            "wall_s": self.wall_s,
            "compile_s": self.compile_s,
            "settings": self.settings,
        }

    def write_json(self, path) -> None:
        """Write :meth:`to_dict` as JSON, atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The file to (over)write; its parent folders are created.
        """
        with written(path, "--out"):  # a full disk: an OutputError, nothing written
            write_text(path, json.dumps(self.to_dict(), indent=2, default=float) + "\n")


def parse_bounds(specs: Iterable[str]) -> dict[str, tuple[float, float]]:
    """The bounds of ``pvfc tune``'s ``--bound key=lo:hi`` (repeatable).

    Parameters
    ----------
    specs : iterable of str
        ``key=lo:hi`` each.

    Returns
    -------
    dict
        ``key → (lo, hi)`` (checked against the tuned values by :func:`tune`).

    Raises
    ------
    ValueError
        A malformed bound, or one whose ``lo`` is not below its ``hi``.
    """
    bounds = {}
    for b in specs:
        try:
            k, rng = b.split("=", 1)
            lo, hi = (float(x) for x in rng.split(":"))
        except ValueError:
            raise ValueError(f"--bound expects key=lo:hi, got {b!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(
                f"--bound {b!r}: expects finite lo < hi (key=lo:hi), got lo = {lo:g}, hi = {hi:g}"
            )
        bounds[k.strip()] = (lo, hi)
    return bounds


def parse_keys(vary: str | Iterable[str]) -> list[str]:
    """The keys to tune: ``"controller.Kp,controller.Kd"`` or a sequence, blanks dropped.

    Parameters
    ----------
    vary : str or iterable of str
        Comma-separated keys, or the keys.

    Returns
    -------
    list of str
    """
    parts = vary.split(",") if isinstance(vary, str) else vary
    return [k.strip() for k in parts if k.strip()]


# -- the box transform ------------------------------------------------------------------
def _box(lo: float, hi: float):
    """``(to_x, to_u)`` for one bounded value (log scale when the bounds share a sign)."""
    if lo >= hi:
        raise ValueError(f"bounds must have lo < hi, got ({lo}, {hi})")
    if lo * hi > 0:
        s = 1.0 if lo > 0 else -1.0
        a, b = sorted((np.log(abs(lo)), np.log(abs(hi))))
        if s < 0:  # more negative is larger |x|: u increases towards lo

            def to_x(u):
                return -jnp.exp(a + (b - a) * jax.nn.sigmoid(u))

            def to_u(x):
                f = (np.log(-x) - a) / (b - a)
                return float(np.log(f / (1 - f)))
        else:

            def to_x(u):
                return jnp.exp(a + (b - a) * jax.nn.sigmoid(u))

            def to_u(x):
                f = (np.log(x) - a) / (b - a)
                return float(np.log(f / (1 - f)))

        return to_x, to_u

    def to_x(u):
        return lo + (hi - lo) * jax.nn.sigmoid(u)

    def to_u(x):
        f = (x - lo) / (hi - lo)
        return float(np.log(f / (1 - f)))

    return to_x, to_u


def default_bounds(key: str, value: float) -> tuple[float, float]:
    """A factor of 4 either side on a log scale (``phi_off``: ±0.5 rad; ``feedforward``:
    [0, 1]; a zero gain: [0, 10]).

    Parameters
    ----------
    key
        The scenario key.
    value
        Its value in the scenario.
    """
    if key.endswith("phi_off"):
        return (value - 0.5, value + 0.5)
    if key.endswith("feedforward"):
        return (0.0, 1.0)
    if value == 0:
        return (0.0, 10.0)
    lo, hi = sorted((value / 4.0, value * 4.0))
    return (lo, hi)


# -- the objective ----------------------------------------------------------------------
def _rho(J, dpsi, k1: int, pairs: int):
    """The largest modulus among the eigenvalues of ``J`` once the ``k1`` nearest 1 and
    the ``pairs`` nearest each of ``e^{±iΔψ}`` are set aside (floquet's identification,
    traced). The set-aside ones get no tangent (``where``, not a product, so a tangent
    that is not finite there cannot leak)."""
    w = jnp.linalg.eigvals(J)
    n = w.shape[0]
    free = jnp.ones(n, dtype=bool)
    big = 1e6

    def take(free, z, k):
        d = jnp.where(free, jnp.abs(jax.lax.stop_gradient(w) - z), big)
        idx = jnp.argsort(d)[:k]
        return free.at[idx].set(False)

    free = take(free, 1.0 + 0j, k1)
    if pairs:
        z = jnp.exp(1j * jax.lax.stop_gradient(dpsi))
        free = take(free, z, pairs)
        free = take(free, jnp.conj(z), pairs)
    mod = jnp.where(free, jnp.abs(jnp.where(free, w, 0.0)), 0.0)
    return jnp.max(mod)


def _reduced_rho(loop, p, c, k, center, gains, kone: int, pairs: int):
    """ρ of the reduced period map (:mod:`.steady`: on the slice) linearised at the carry
    ``c``. On the slice the rotation and the cyclic coordinates are gone, so the
    Jordan block of the rotation with the energy is too (its eigenvalues' tangents
    would not be finite)."""
    lay = cy.layout_of(c)
    keep = cy.reduced_indices(lay)
    cs = cy.to_slice(c, center, gains)
    fill = cy.flatten(cs)

    def g(r):
        c1 = loop.step(p, cy.unflatten(fill.at[keep].set(r), cs), k, False)[0]
        return cy.flatten(cy.to_slice(c1, center, gains))[keep]

    r0 = fill[keep]
    dpsi = cy.polar_angle(loop.step(p, cs, k, False)[0], center)
    return _rho(jax.jacfwd(g)(r0), dpsi, kone, pairs)


def make_objective(
    loop, tuning, objective: Objective, window_k: tuple[int, int], n: int, remat: bool = False
):
    """``f(values, seed) -> (J, terms)``: the objective of a run of ``n`` periods.

    Parameters
    ----------
    loop
        The scenario's loop.
    tuning
        Its :class:`~pvfc.analysis.tunable.Tuning`: the parameters of the tuned values.
    objective
        The weights.
    window_k
        ``(k0, k1)``: the periods of the error window.
    n
        Periods in the run.
    remat
        Rematerialise each period in the backward pass (``jax.checkpoint``: reverse mode
        then stores one carry per period instead of every intermediate).
    """
    center = jnp.asarray(loop.controller.reference.center)
    field_ = loop.controller.reference.field
    k0, k1 = window_k
    nw = max(k1 - k0, 1)
    _, pairs = symmetry_counts(loop)
    # on the slice only the energy and the heading offsets remain at 1 (steady.py)
    kone = neutral_on_slice(loop)

    def f(values, seed):
        p = tuning.params(values)._replace(seed=seed)
        off = loop.controller.phi_offset(p.controller)
        c0 = loop._initial_carry(p, loop.initial)
        N = loop.n

        def body(state, k):
            c, (sd, se, E0, _) = state
            c2, log = loop.step(p, c, k, True)
            d = field_.contour_distance(log["xo"])
            phi_d, _ = desired_orientation(log["xo"], log["nu"][:2], log["phi"], center, off)
            e = phi_d - log["phi"]
            w = ((k >= k0) & (k < k1)).astype(float)
            E = log["energy"]
            E0 = jnp.where(k == 0, E, E0)
            return (c2, (sd + w * d**2, se + w * e**2, E0, E)), None

        body = jax.checkpoint(body) if remat else body
        acc = (jnp.zeros(()), jnp.zeros(()), jnp.zeros(N), jnp.zeros(N))
        (cK, (sd, se, E0, E1)), _ = jax.lax.scan(body, (c0, acc), jnp.arange(n))
        rms_c = jnp.sqrt(sd / nw)
        rms_o = jnp.sqrt(se / nw)
        drift = (E1 - E0) / E0
        # the reduced period map linearised at the final state (only when weighted: its
        # Jacobian inside the gradient multiplies the compile time)
        rho = jnp.asarray(jnp.nan)
        if objective.multiplier:
            gains = tn.observer_gains(loop, p)
            rho = _reduced_rho(loop, p, cK, jnp.asarray(n), center, gains, kone, pairs)
        terms = {
            "contour_error_rms": rms_c,
            "orientation_error_rms": rms_o,
            "energy_drift_rms": jnp.sqrt(jnp.mean(drift**2)),
            "spectral_radius": rho,
        }
        J = (
            objective.contour * rms_c
            + objective.orientation * rms_o
            + objective.energy * terms["energy_drift_rms"]
        )
        if objective.multiplier:
            barrier = jnp.maximum(rho - objective.rho_max, 0.0) / (1.0 - objective.rho_max)
            J = J + objective.multiplier * barrier
        return J, terms

    return f


def tune(
    scenario,
    vary,
    *sets: str,
    objective: Objective | None = None,
    bounds: dict | None = None,
    steps: int = 30,
    learning_rate: float = 0.1,
    duration: float | None = None,
    mode: str = "forward",
    holdout_seed: int | None = None,
    out=None,
    progress=None,
    inputs=(),
) -> TuneResult:
    """Tune scenario values by gradient descent through the sampled simulation.

    Parameters
    ----------
    scenario
        A :class:`~pvfc.scenarios.schema.Scenario`, a preset name or a file.
    vary
        Scenario keys to tune (:mod:`pvfc.analysis.tunable`), e.g.
        ``["controller.Kp", "controller.Kd", "sensors.observer.poles"]``, or one
        comma-separated string of them (:func:`parse_keys`).
    *sets
        ``key.path=value`` overrides of the scenario.
    objective
        The :class:`Objective` (default weights).
    bounds
        ``key → (lo, hi)``; default :func:`default_bounds`. ``--bound key=lo:hi``
        strings are read by :func:`parse_bounds`, ``--weight``/``--window`` by
        :meth:`Objective.parse`.
    steps
        Adam steps.
    learning_rate
        Adam's step size in the box coordinates.
    duration
        Simulated time of each run (s); default the scenario's.
    mode
        ``"forward"`` (``jax.jacfwd``) or ``"reverse"`` (``jax.grad``, rematerialised).
    holdout_seed
        A noise seed not used in the tuning, to check the result on (``None``: skip).
    out
        A JSON file for the :class:`TuneResult` (written after every step).
    progress
        Optional ``(step, steps, objective)`` callback.
    inputs
        Files the scenario was read from (``pvfc tune FILE``): ``out`` may not be one.

    Returns
    -------
    TuneResult
    """
    configure()
    t_start = _time.perf_counter()
    s = (
        scenario
        if isinstance(scenario, sc.Scenario) and not sets
        else load_scenario(scenario, *sets)
    )
    if duration is not None:
        s = load_scenario(s, duration=duration)
    check_analysable(s)
    if mode not in ("forward", "reverse"):
        raise ValueError(f"mode must be 'forward' or 'reverse', got {mode!r}")
    vary = parse_keys(vary)
    if not vary:
        raise ValueError("vary: give at least one key to tune")
    check_tune_options(steps, learning_rate, holdout_seed, bounds, vary)
    if out is not None:
        check_file(out, "--out", suffixes=(".json",), inputs=inputs,
                   need_bytes=2**16)  # before the gradients are compiled; fmt: skip
    built = build_checked(s)
    loop = built.loop
    tuning = tn.Tuning(built, vary)
    tuns = tuning.tunables
    bounds = {t.key: tuple(float(b) for b in (bounds or {}).get(t.key, default_bounds(t.key, t.value)))
              for t in tuns}  # fmt: skip
    for t in tuns:
        lo, hi = bounds[t.key]
        if not lo < t.value < hi:
            raise ValueError(f"{t.key} = {t.value:g} lies outside its bounds ({lo:g}, {hi:g})")
    boxes = [_box(*bounds[t.key]) for t in tuns]
    objective = objective or Objective()
    T = loop.timing.period
    n = loop.timing.n_periods
    times = np.arange(n) * T
    m = s.metrics
    win = objective.window or m.window
    mask = window_mask(times, n * T, win, None if win is not None else m.last)
    if not mask.any():
        raise ValueError("the objective's window holds no sample of the run")
    k0, k1 = int(np.argmax(mask)), int(len(mask) - np.argmax(mask[::-1]))
    f = make_objective(loop, tuning, objective, (k0, k1), n, remat=mode == "reverse")

    def to_x(u):
        return jnp.stack([bx[0](u[i]) for i, bx in enumerate(boxes)])

    def fu(u, seed):
        J, terms = f(to_x(u), seed)
        return J, (J, terms)

    if mode == "forward":
        grad_fn = jax.jit(jax.jacfwd(fu, has_aux=True))
    else:
        grad_fn = jax.jit(jax.grad(fu, has_aux=True))
    value_fn = jax.jit(lambda u, seed: fu(u, seed)[1])
    seed = jnp.asarray(s.seed)
    u = jnp.asarray([bx[1](t.value) for bx, t in zip(boxes, tuns, strict=True)])
    t0 = _time.perf_counter()
    compiled = grad_fn.lower(u, seed).compile()
    compile_s = _time.perf_counter() - t0
    opt = optax.adam(learning_rate)
    state = opt.init(u)

    def record(u, J, terms):
        x = np.asarray(to_x(u))
        return {
            "values": {t.key: float(v) for t, v in zip(tuns, x, strict=True)},
            "objective": float(J),
            "terms": {k: float(v) for k, v in terms.items()},
        }

    history: list = []
    best = None
    initial = None
    u_prev = None
    for i in range(steps):
        g, (J, terms) = compiled(u, seed)
        rec = record(u, J, terms)
        if not (np.isfinite(rec["objective"]) and np.all(np.isfinite(np.asarray(g)))):
            if u_prev is None:
                raise FloatingPointError(
                    f"the run at the start values gives a non-finite objective ({rec})"
                )
            # the step went too far (a diverging run): back half-way and go on
            rec["note"] = "non-finite objective or gradient: step halved"
            history.append({"step": i, **rec, "grad_norm": None,
                            "wall_s": _time.perf_counter() - t_start})  # fmt: skip
            u = (u + u_prev) / 2.0
            continue
        if initial is None:
            initial = rec
        if best is None or rec["objective"] < best["objective"]:
            best = {**rec, "step": i}
        history.append({"step": i, **rec, "grad_norm": float(jnp.linalg.norm(g)),
                        "wall_s": _time.perf_counter() - t_start})  # fmt: skip
        if progress:
            progress(i + 1, steps, rec["objective"])
        u_prev = u
        upd, state = opt.update(g, state, u)
        u = optax.apply_updates(u, upd)
        result = _result(s, vary, bounds, objective, initial, best, best, history, tuns,
                         t_start, compile_s, steps, learning_rate, mode, n * T, (k0 * T, k1 * T))  # fmt: skip
        if out is not None:
            result.write_json(out)
    J, terms = value_fn(u, seed)
    final = {**record(u, J, terms), "step": steps}
    if best is None or (np.isfinite(final["objective"]) and final["objective"] < best["objective"]):
        best = final
    holdout = None
    if holdout_seed is not None:
        hs = jnp.asarray(holdout_seed)
        u_best = jnp.asarray(
            [bx[1](best["values"][t.key]) for bx, t in zip(boxes, tuns, strict=True)]
        )
        u_init = jnp.asarray([bx[1](t.value) for bx, t in zip(boxes, tuns, strict=True)])
        holdout = {
            "seed": int(holdout_seed),
            "initial": record(u_init, *value_fn(u_init, hs)),
            "best": record(u_best, *value_fn(u_best, hs)),
        }
    result = _result(s, vary, bounds, objective, initial, best, final, history, tuns, t_start,
                     compile_s, steps, learning_rate, mode, n * T, (k0 * T, k1 * T))  # fmt: skip
    result.holdout = holdout
    result.wall_s = _time.perf_counter() - t_start
    if out is not None:
        result.write_json(out)
    return result


def check_tune_options(steps: int, learning_rate: float, holdout_seed: int | None,
                       bounds: dict | None, vary: list[str]) -> None:  # fmt: skip
    """Refuse :func:`tune`'s options that cannot mean a tuning, before any work.

    Parameters
    ----------
    steps : int
        Adam steps: 1 to :data:`pvfc.scenarios.limits.MAX_TUNE_STEPS`.
    learning_rate : float
        Adam's step: finite and > 0.
    holdout_seed : int, optional
        A noise seed: 0 to 2**32 - 1 (``jax.random``'s seeds).
    bounds : dict, optional
        Bounds by key: each key one of ``vary``.
    vary : list of str
        The keys tuned.

    Raises
    ------
    ValueError
        Naming the option, the value and what is allowed.
    """
    if isinstance(steps, bool) or not 1 <= steps <= MAX_TUNE_STEPS:
        raise ValueError(f"--steps must be an integer from 1 to {MAX_TUNE_STEPS}, got {steps}")
    if not (math.isfinite(learning_rate) and learning_rate > 0):
        raise ValueError(f"--lr must be a finite number > 0, got {learning_rate}")
    if holdout_seed is not None and not 0 <= holdout_seed < 2**32:
        raise ValueError(f"--holdout-seed must be from 0 to 2**32 - 1, got {holdout_seed}")
    extra = sorted(set(bounds or {}) - set(vary))
    if extra:
        raise ValueError(f"--bound on {', '.join(extra)}, which --vary does not vary "
                         f"({', '.join(vary)})")  # fmt: skip


def _result(s, vary, bounds, objective, initial, best, final, history, tuns, t_start,
            compile_s, steps, lr, mode, duration, window) -> TuneResult:  # fmt: skip
    return TuneResult(
        scenario=s.name,
        vary=vary,
        bounds=bounds,
        objective=objective,
        initial=initial,
        best=best,
        final=final,
        history=history,
        wall_s=_time.perf_counter() - t_start,
        compile_s=compile_s,
        settings=dict(
            steps=steps,
            learning_rate=lr,
            mode=mode,
            duration_s=duration,
            window_s=list(window),
            seed=s.seed,
        ),
        _tunables=tuns,
    )
