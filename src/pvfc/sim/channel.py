"""The command channel between the robots' controllers and their wheels (issue 30,
deliver 4; the scenario's ``network:`` section; docs/network.md).

A seeded, discrete-time model of a network link carrying robot ``i``'s command of
sample ``j`` (computed at ``t = j T_c``) to the plant:

* **delay**: it arrives ``D_j = ⌈(d + J_j) / T_c⌉`` periods later (``d`` the fixed
  one-way delay, ``J_j ≥ 0`` the jitter: ``none``, ``uniform`` on ``[0, 2 s_J]`` or
  ``exponential`` with mean ``s_J``); ``D_j = 0`` (no delay, no jitter) is the
  simulation's own zero-order hold, so an ideal channel changes no bit;
* **loss**: ``bernoulli`` (each command lost with probability ``p``) or
  ``gilbert_elliott`` (a two-state Markov chain per robot, good → bad with ``p_gb``,
  bad → good with ``p_bg``, a command lost with ``loss_good`` / ``loss_bad`` in each);
* **reordering**: with ``reorder`` a command may arrive before an older one (the plant
  applies the newest sample arrived and refuses the older, as
  :class:`pvfc.deploy.message.Inbox` does); without, a command never overtakes the one
  before it (FIFO: ``a_j = max(a_j, a_{j−1})``);
* the plant holds the newest arrived command over each period, zero before the first;
  a command delayed beyond the buffer (``max_delay``) counts as lost.

The draws of sample ``j`` come from ``fold_in(PRNGKey(seed), j)``, so the schedule is a
function of the seed and the parameters only: the compiled loop
(:meth:`pvfc.sim.loop.ClosedLoop.step`, traced parameters: studies sweep them under one
compilation) and the plant process (:class:`pvfc.deploy.lockstep.PlantSide`, the same
:meth:`Channel.step` compiled on its own) apply the same schedule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pvfc.sensors.observer import expm_blocks

Array = jax.Array

__all__ = [
    "Channel", "ChannelParams", "ChannelState", "force_loop_ms_radius", "force_loop_poles",
    "orientation_loop_matrices", "orientation_loop_ms_radius", "orientation_loop_poles",
    "orientation_loop_polynomial",
]  # fmt: skip

#: never-arrives: the arrival period of a lost command
NEVER = 2**40


class ChannelParams(NamedTuple):
    """The channel's traced values.

    Attributes
    ----------
    delay : () array
        Fixed one-way delay ``d`` (s).
    jitter : () array
        Jitter scale ``s_J`` (s).
    p_loss : () array
        Bernoulli loss probability.
    p_gb, p_bg : () arrays
        Gilbert–Elliott transition probabilities (good → bad, bad → good) per period.
    loss_good, loss_bad : () arrays
        Gilbert–Elliott loss probabilities in each state.
    seed : () int array
        The channel's seed.
    """

    delay: Array
    jitter: Array
    p_loss: Array
    p_gb: Array
    p_bg: Array
    loss_good: Array
    loss_bad: Array
    seed: Array


class ChannelState(NamedTuple):
    """What the channel carries between periods (``M`` = the buffer's length).

    Attributes
    ----------
    u : (M, N, 2) array
        The last ``M`` commands sent (ring, sample ``j`` at ``j mod M``).
    arrive : (M, N) int array
        Their arrival periods (:data:`NEVER`: lost, or no command yet).
    seq : (M, N) int array
        Their samples (−1: none).
    applied : (N,) int array
        The newest sample applied so far (−1: none).
    held : (N, 2) array
        The torques held (N m).
    last_arrive : (N,) int array
        The previous command's arrival (FIFO).
    bad : (N,) bool array
        The Gilbert–Elliott state.
    """

    u: Array
    arrive: Array
    seq: Array
    applied: Array
    held: Array
    last_arrive: Array
    bad: Array


@dataclass(frozen=True)
class Channel:
    """The command channel's structure (compiled in) and its default values.

    Parameters
    ----------
    n : int
        Robots.
    period : float
        The control period ``T_c`` (s).
    jitter_kind : ``"none"``, ``"uniform"`` or ``"exponential"``
    loss_kind : ``"none"``, ``"bernoulli"`` or ``"gilbert_elliott"``
    reorder : bool
        Whether a command may overtake an older one.
    max_delay : float
        The buffer's reach (s): a command later than this counts as lost.
    values : ChannelParams
        The default traced values (:meth:`params`).
    """

    n: int
    period: float
    jitter_kind: str
    loss_kind: str
    reorder: bool
    max_delay: float
    values: ChannelParams

    @property
    def depth(self) -> int:
        """``M``: the commands buffered (``⌈max_delay / T_c⌉ + 1``)."""
        return math.ceil(self.max_delay / self.period - 1e-9) + 1

    @property
    def static(self) -> dict:
        """What is compiled in (a part of the loop's structure key)."""
        return {"jitter": self.jitter_kind, "loss": self.loss_kind, "reorder": self.reorder,
                "max_delay": self.max_delay}  # fmt: skip

    def params(self) -> ChannelParams:
        """The default traced values."""
        return self.values

    def init(self) -> ChannelState:
        """Nothing sent, nothing held, every link good."""
        M, N = self.depth, self.n
        return ChannelState(
            jnp.zeros((M, N, 2)), jnp.full((M, N), NEVER, jnp.int64),
            jnp.full((M, N), -1, jnp.int64), jnp.full(N, -1, jnp.int64), jnp.zeros((N, 2)),
            jnp.full(N, -1, jnp.int64), jnp.zeros(N, bool),
        )  # fmt: skip

    def draws(self, p: ChannelParams, bad, k):
        """Sample ``k``'s delays (periods), losses and Gilbert–Elliott states.

        Parameters
        ----------
        p : ChannelParams
        bad : (N,) bool array
            The Gilbert–Elliott states before sample ``k``.
        k : int array
            The sample.

        Returns
        -------
        lag : (N,) int array
        lost : (N,) bool array
        bad : (N,) bool array
        """
        N = self.n
        kj, kl, kg = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(p.seed), k), 3)
        if self.jitter_kind == "uniform":
            jit = 2.0 * p.jitter * jax.random.uniform(kj, (N,))
        elif self.jitter_kind == "exponential":
            jit = p.jitter * jax.random.exponential(kj, (N,))
        else:
            jit = jnp.zeros(N)
        lag = jnp.ceil((p.delay + jit) / self.period - 1e-9).astype(jnp.int64)
        lag = jnp.maximum(lag, 0)
        u = jax.random.uniform(kl, (N,))
        if self.loss_kind == "bernoulli":
            lost = u < p.p_loss
        elif self.loss_kind == "gilbert_elliott":
            g = jax.random.uniform(kg, (N,))
            bad = jnp.where(bad, g >= p.p_bg, g < p.p_gb)
            lost = u < jnp.where(bad, p.loss_bad, p.loss_good)
        else:
            lost = jnp.zeros(N, bool)
        return lag, lost | (lag > self.depth - 1), bad

    def step(self, p: ChannelParams, s: ChannelState, u, k):
        """Sample ``k``'s commands sent into the channel; the torques the plant holds
        over period ``k``.

        Parameters
        ----------
        p : ChannelParams
        s : ChannelState
            Before sample ``k``.
        u : (N, 2) array
            The commands of sample ``k`` (N m).
        k : int array
            The sample (period).

        Returns
        -------
        state : ChannelState
        applied : (N, 2) array
            The torques over period ``k`` (N m).
        age : (N,) array
            Periods since the applied command's sample (NaN: none yet).
        """
        lag, lost, bad = self.draws(p, s.bad, k)
        a = jnp.where(lost, NEVER, k + lag)
        if not self.reorder:  # FIFO: never before the previous command
            a = jnp.where(lost, NEVER, jnp.maximum(a, s.last_arrive))
        last = jnp.where(lost, s.last_arrive, a)
        slot = jnp.mod(k, self.depth)
        buf_u = s.u.at[slot].set(u)
        buf_a = s.arrive.at[slot].set(a)
        buf_q = s.seq.at[slot].set(jnp.broadcast_to(k, (self.n,)).astype(jnp.int64))
        here = (buf_a <= k) & (buf_q > s.applied[None, :])
        newest = jnp.max(jnp.where(here, buf_q, -1), axis=0)
        pick = jnp.argmax(jnp.where(here, buf_q, -1), axis=0)
        got = newest >= 0
        chosen = jnp.take_along_axis(buf_u, pick[None, :, None], axis=0)[0]
        held = jnp.where(got[:, None], chosen, s.held)
        applied = jnp.where(got, newest, s.applied)
        age = jnp.where(applied >= 0, (k - applied).astype(u.dtype), jnp.nan)
        return ChannelState(buf_u, buf_a, buf_q, applied, held, last, bad), held, age


def force_loop_poles(alpha: float, k: float, delay: int):
    """The poles of MODEL.md §7's force loop behind a ``delay``-period command delay.

    §7: the measured force ``y`` passes a first-order filter sampled at ``T_c``
    (``α = 1 − e^(−ω_f T_c)``) and feeds back through the rigid object with gain ``k``
    (``k = m_app / μ − 1``): ``y_{j+1} = (1 − α) y_j − α k y_j``, one pole at
    ``1 − α(1 + k)``. With the torque of sample ``j`` applied ``d`` periods later,
    ``y_{j+1} = (1 − α) y_j − α k y_{j−d}``: the roots of
    ``z^(d+1) − (1 − α) z^d + α k = 0``.

    Parameters
    ----------
    alpha : float
        ``α``.
    k : float
        The loop gain (forward or sideways).
    delay : int
        ``d`` (periods), ≥ 0.

    Returns
    -------
    ndarray
        The ``d + 1`` poles (complex).
    """
    import numpy as np  # start-up time: the analysis only

    c = np.zeros(delay + 2)
    c[0] = 1.0
    c[1] = -(1.0 - alpha)
    c[-1] += alpha * k  # for d = 0 the same coefficient as z⁰'s: 1 − α(1 + k)
    return np.roots(c)


def force_loop_ms_radius(alpha: float, k: float, delay: int, p_loss: float) -> float:
    """The mean-square spectral radius of §7's force loop behind a ``delay``-period
    delay whose commands are lost with probability ``p_loss`` (the last held): below
    1, the loop is mean-square stable.

    The state ``X_j = (y_j, y_{j−1}, …, y_{j−d}, a_{j−1})``, ``a`` the applied command,
    jumps by ``A_r`` (received: ``a_j = −k y_{j−d}``) or ``A_l`` (lost: ``a_j = a_{j−1}``),
    ``y_{j+1} = (1 − α) y_j + α a_j``; the second moment evolves by
    ``(1 − p) A_r ⊗ A_r + p A_l ⊗ A_l`` (a Markov jump linear system, Costa, Fragoso &
    Marques, *Discrete-Time Markov Jump Linear Systems*, 2005, §3.3).

    Parameters
    ----------
    alpha, k : float
        As :func:`force_loop_poles`.
    delay : int
        ``d`` (periods), ≥ 0.
    p_loss : float
        Bernoulli loss probability.

    Returns
    -------
    float
    """
    import numpy as np  # start-up time: the analysis only

    n = delay + 2

    def jump(received: bool):
        A = np.zeros((n, n))
        a_row = np.zeros(n)
        if received:
            a_row[delay] = -k
        else:
            a_row[n - 1] = 1.0
        A[0, 0] = 1.0 - alpha
        A[0] += alpha * a_row
        for r in range(1, delay + 1):
            A[r, r - 1] = 1.0
        A[n - 1] = a_row
        return A

    return _ms_radius(jump(True), jump(False), p_loss)


def _ms_radius(Ar, Al, p_loss: float) -> float:
    """The spectral radius of ``(1 − p) A_r ⊗ A_r + p A_l ⊗ A_l``: the second moment's
    growth of the Markov jump linear system whose period map is ``A_l`` with probability
    ``p`` (a lost command), else ``A_r``."""
    import numpy as np  # start-up time: the analysis only

    M = (1.0 - p_loss) * np.kron(Ar, Ar) + p_loss * np.kron(Al, Al)
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def orientation_loop_matrices(
    inertia: float, mu_s2: float, Kp: float, Kd: float, observer_poles, period: float,
    delay: int, compensation: float = 1.0,
):  # fmt: skip
    """The orientation loop of the decentralized law behind a ``delay``-period command
    delay, as a sampled linear system: its period maps ``(A_received, A_lost)``.

    The loop (MODEL.md §7's ``φ̈`` loop closed with the orientation PD,
    :mod:`pvfc.control.margins`; :func:`pvfc.control.decentralized.rotation_term`):
    the joints behave as point masses ``μ`` through the rigid object, so the object's
    angle error ``e = φ − φ_d`` obeys ``(I_o + M) ë = a`` with ``M = μΣ|a_i|²`` and
    ``a`` the torque held over the period, the command ``u_j = −K_p e_j − K_d ê̇_j +
    β M ê̈_j`` computed from the sample (``ê̇, ê̈``: the minimal-order observer's estimates,
    its first-order-hold discretisation ``z_j = Φ z_{j−1} + Γ0 e_{j−1} + Γ1 (e_j −
    e_{j−1})``, ``ŵ = z + L e``, :mod:`pvfc.sensors.observer`; with ``observer_poles``
    ``None`` the exact sampled ``ė`` and the acceleration of the period before,
    ``a_{j−1}/(I_o + M)``). The command of sample ``j`` is applied from period ``j + d``
    (received) or not at all, the previous held (lost), as :class:`Channel` does.

    The state is ``(e, ė, a_{j−1}, [z, e_{j−1}], u_{j−1}, …, u_{j−d})``.

    Parameters
    ----------
    inertia : float
        ``I_o`` (kg m²).
    mu_s2 : float
        ``M = μ Σ|a_i|²`` (kg m²).
    Kp, Kd : float
        The orientation PD's gains.
    observer_poles : (2,) sequence of float or None
        The φ observer's poles (1/s); ``None``: exact sampled signals.
    period : float
        ``T_c`` (s).
    delay : int
        ``d`` (periods), ≥ 0.
    compensation : float
        ``β`` (``controller.rotation_compensation``; 1: the paper's step 5).

    Returns
    -------
    A_received, A_lost : ndarray
        The period maps (square, ``5 + d`` with an observer, ``3 + d`` without).
    """
    T, J, d = float(period), inertia + mu_s2, int(delay)
    n0 = 6 if observer_poles is not None else 3
    n = n0 + d
    z_j, u = _orientation_command(mu_s2, J, Kp, Kd, observer_poles, T, n, compensation)
    received = u if d == 0 else _unit(n0 + d - 1, n)
    return (_orientation_period_map(received, T, J, z_j, u, n0, d),
            _orientation_period_map(_unit(2, n), T, J, z_j, u, n0, d))  # fmt: skip


def _unit(i: int, n: int):
    import numpy as np  # start-up time: the analysis only

    return np.eye(1, n, i)[0]


def _orientation_command(mu_s2, J, Kp, Kd, observer_poles, T, n, compensation):
    """:func:`orientation_loop_matrices`' observer rows ``z_j`` (``None`` without an
    observer) and the command ``u_j`` as rows over its state."""
    import numpy as np  # start-up time: the analysis only

    z_j = None
    if observer_poles is not None:
        L, Phi, G0, G1 = expm_blocks(observer_poles, T)
        z_j = np.zeros((2, n))
        z_j[:, 3:5] = Phi
        z_j[:, 5] += G0 - G1
        z_j[:, 0] += G1
        w = z_j.copy()
        w[:, 0] += L
    else:
        w = np.stack([_unit(1, n), _unit(2, n) / J])
    u = -Kp * _unit(0, n) - Kd * w[0] + compensation * mu_s2 * w[1]
    return z_j, u


def _orientation_period_map(a, T, J, z_j, u, n0, d):
    """:func:`orientation_loop_matrices`' period map with the held torque's row ``a``."""
    import numpy as np  # start-up time: the analysis only

    n = n0 + d
    A = np.zeros((n, n))
    A[0] = _unit(0, n) + T * _unit(1, n) + T * T / (2.0 * J) * a
    A[1] = _unit(1, n) + T / J * a
    A[2] = a
    if z_j is not None:
        A[3:5] = z_j
        A[5] = _unit(0, n)
    if d > 0:
        A[n0] = u
        for r in range(n0 + 1, n):
            A[r] = _unit(r - 1, n)
    return A


def orientation_loop_poles(
    inertia: float, mu_s2: float, Kp: float, Kd: float, observer_poles, period: float,
    delay: int, compensation: float = 1.0,
):  # fmt: skip
    """The poles of the orientation loop behind a ``delay``-period command delay: the
    eigenvalues of :func:`orientation_loop_matrices`' ``A_received`` (for ``d = 0`` and
    ``β = 1`` the discrete counterpart of
    :func:`pvfc.control.margins.orientation_loop_max_real_pole`; its closed-form
    characteristic polynomial: :func:`orientation_loop_polynomial`).

    Parameters
    ----------
    inertia, mu_s2, Kp, Kd, observer_poles, period, delay, compensation
        As :func:`orientation_loop_matrices`.

    Returns
    -------
    ndarray
        The poles (complex; ``|z| < 1``: stable).
    """
    import numpy as np  # start-up time: the analysis only

    A, _ = orientation_loop_matrices(
        inertia, mu_s2, Kp, Kd, observer_poles, period, delay, compensation
    )  # fmt: skip
    return np.linalg.eigvals(A)


def orientation_loop_polynomial(
    inertia: float, mu_s2: float, Kp: float, Kd: float, observer_poles, period: float,
    delay: int, compensation: float = 1.0,
):  # fmt: skip
    """The orientation loop's characteristic polynomial in ``z``, by transfer functions
    (an independent computation of :func:`orientation_loop_poles`' nonzero poles).

    The held torque reaches the error through ``P(z) = T² (z + 1) / (2 J (z − 1)²)``
    (``J = I_o + M``); the observer maps the samples to ``ŵ(z) = [adj(zI − Φ)(Γ0 − Γ1 +
    Γ1 z) + L D(z)] / D(z) · e(z)``, ``D = det(zI − Φ)``; the command is ``C(z) = −K_p −
    K_d ŵ_0 + β M ŵ_1`` and arrives ``z^{−d}`` later, so the loop closes at
    ``2 J (z − 1)² z^d D(z) − T² (z + 1) N_C(z) = 0`` (``C = N_C/D``). Without an
    observer (exact sampled signals: ``ė`` and ``a_{j−1}/J``):
    ``2 J z^{d+1} (z − 1)² + K_p T² z (z + 1) + 2 K_d T z (z − 1) − 2 β M (z − 1)² = 0``.

    Parameters
    ----------
    inertia, mu_s2, Kp, Kd, observer_poles, period, delay, compensation
        As :func:`orientation_loop_matrices`.

    Returns
    -------
    ndarray
        The coefficients, highest power first (``numpy.roots`` order).
    """
    import numpy as np  # start-up time: the analysis only

    P = np.polynomial.polynomial
    T, J, d, b = float(period), inertia + mu_s2, int(delay), compensation * mu_s2
    zd = np.zeros(d + 1)
    zd[-1] = 1.0  # z^d, lowest power first
    if observer_poles is None:
        lhs = P.polymul(P.polymul([0.0, 2.0 * J], zd), P.polypow([-1.0, 1.0], 2))
        rhs = P.polyadd(P.polyadd(Kp * T * T * np.array([0.0, 1.0, 1.0]),
                                  2.0 * Kd * T * np.array([0.0, -1.0, 1.0])),
                        -2.0 * b * P.polypow([-1.0, 1.0], 2))  # fmt: skip
        return P.polyadd(lhs, rhs)[::-1]
    L, Phi, G0, G1 = expm_blocks(observer_poles, T)
    D = np.array([Phi[0, 0] * Phi[1, 1] - Phi[0, 1] * Phi[1, 0], -(Phi[0, 0] + Phi[1, 1]), 1.0])
    adj = [[[-Phi[1, 1], 1.0], [Phi[0, 1]]], [[Phi[1, 0]], [-Phi[0, 0], 1.0]]]
    g = [[G0[r] - G1[r], G1[r]] for r in range(2)]  # Γ0 − Γ1 + Γ1 z, per row
    N = [P.polyadd(P.polyadd(P.polymul(adj[r][0], g[0]), P.polymul(adj[r][1], g[1])), L[r] * D)
         for r in range(2)]  # fmt: skip
    NC = P.polyadd(P.polyadd(-Kp * D, -Kd * N[0]), b * N[1])
    lhs = P.polymul(P.polymul(2.0 * J * P.polypow([-1.0, 1.0], 2), zd), D)
    return P.polysub(lhs, P.polymul(T * T * np.array([1.0, 1.0]), NC))[::-1]


def orientation_loop_ms_radius(
    inertia: float, mu_s2: float, Kp: float, Kd: float, observer_poles, period: float,
    delay: int, p_loss: float, compensation: float = 1.0,
) -> float:  # fmt: skip
    """The mean-square spectral radius of the orientation loop whose commands are lost
    with probability ``p_loss`` (the last held): the spectral radius of
    ``(1 − p) A_r ⊗ A_r + p A_l ⊗ A_l`` (:func:`orientation_loop_matrices`; the Markov
    jump linear system of :func:`force_loop_ms_radius`). Below 1: mean-square stable;
    at ``p_loss = 0`` the square of the largest pole's magnitude.

    Parameters
    ----------
    inertia, mu_s2, Kp, Kd, observer_poles, period, delay, compensation
        As :func:`orientation_loop_matrices`.
    p_loss : float
        Bernoulli loss probability.

    Returns
    -------
    float
    """

    Ar, Al = orientation_loop_matrices(
        inertia, mu_s2, Kp, Kd, observer_poles, period, delay, compensation
    )  # fmt: skip
    return _ms_radius(Ar, Al, p_loss)
