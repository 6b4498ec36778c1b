"""The command channel (issue 30 deliver 4; pvfc.sim.channel, the ``network:`` section):
its schedule against its definition (delay, FIFO, Bernoulli and Gilbert–Elliott rates),
the ideal channel as the identity, the compiled loop against the period cut at the wire
(the same schedule), and the section validated like any other."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pvfc.scenarios.load import ScenarioError, load_scenario, validate
from pvfc.scenarios.run import simulate_scenario
from pvfc.scenarios.schema import Scenario
from pvfc.sim.channel import Channel, ChannelParams

T = 0.002
SHORT = 1.0


def _channel(n=2, jitter="none", loss="none", reorder=True, max_delay=0.05, jitter_value=0.0,
             **v):  # fmt: skip
    vals = dict(delay=0.0, jitter=jitter_value, p_loss=0.0, p_gb=0.0, p_bg=1.0, loss_good=0.0,
                loss_bad=1.0, seed=0) | v  # fmt: skip
    p = ChannelParams(*(jnp.asarray(vals[k]) for k in ChannelParams._fields))
    return Channel(n, T, jitter, loss, reorder, max_delay, p)


def _drive(ch, K, seed=1):
    """The channel over K periods of random commands: commands, applied torques, ages."""
    u = jax.random.normal(jax.random.PRNGKey(seed), (K, ch.n, 2))

    def body(s, x):
        k, uk = x
        s, held, age = ch.step(ch.params(), s, uk, k)
        return s, (held, age)

    _, (held, age) = jax.jit(lambda: jax.lax.scan(body, ch.init(), (jnp.arange(K), u)))()
    return np.asarray(u), np.asarray(held), np.asarray(age)


@pytest.mark.parametrize("delay", [0.0, 0.002, 0.005, 0.02])
def test_fixed_delay_is_a_shift_of_whole_periods(delay):
    """Without jitter and loss the wheels hold command k − D, D = ⌈d / T⌉, exactly (zero
    before the first arrives)."""
    D = int(np.ceil(delay / T - 1e-9))
    u, held, age = _drive(_channel(delay=delay), 200)
    assert np.array_equal(held[D:], u[: 200 - D])
    assert np.all(held[:D] == 0.0) and np.all(np.isnan(age[:D]))
    assert np.all(age[D:] == D)


def test_bernoulli_loss_rate_and_hold():
    """Bernoulli p = 0.2: the share of periods whose own command was lost is within 5σ
    of p, and a lost command leaves the previous one held (each applied command is one
    that was sent, never newer than the period)."""
    K, p = 4000, 0.2
    u, held, age = _drive(_channel(loss="bernoulli", p_loss=p), K)
    fresh = age == 0
    lost = 1.0 - fresh[1:].mean()
    assert abs(lost - p) < 5 * np.sqrt(p * (1 - p) / (2 * (K - 1)))
    k = np.arange(K)[:, None]
    a = age.astype(int)
    for i in range(2):
        ok = a[:, i] >= 0
        src = (k[:, 0] - a[:, i])[ok]
        assert np.array_equal(held[ok, i], u[src, i])


def test_gilbert_elliott_stationary_loss():
    """Gilbert–Elliott (p_gb 0.05, p_bg 0.25, loss 0 / 1): losses come in bursts and
    their long-run share is the chain's bad-state probability p_gb / (p_gb + p_bg)."""
    K = 20000
    _, _, age = _drive(_channel(loss="gilbert_elliott", p_gb=0.05, p_bg=0.25, loss_bad=1.0), K)
    lost = age[1:] != 0
    pi_bad = 0.05 / 0.30
    assert abs(lost.mean() - pi_bad) < 0.03
    # bursts: a loss follows a loss with probability 1 - p_bg, far above the share
    follow = (lost[1:] & lost[:-1]).sum() / lost[:-1].sum()
    assert abs(follow - 0.75) < 0.05


def test_fifo_never_reorders_and_reorder_can():
    """Exponential jitter (mean 4 ms) on a 2 ms delay: the applied sample never goes
    back either way (an older command arriving late is refused); with overtaking allowed
    newer commands are delivered sooner (a smaller mean age) than first in, first out."""
    K = 3000
    ages = [
        _drive(_channel(jitter="exponential", reorder=r, max_delay=0.1, delay=0.002,
                        jitter_value=0.004), K)[2]
        for r in (False, True)
    ]  # fmt: skip
    k = np.arange(K)[:, None]
    for age in ages:
        seq = np.where(np.isnan(age), -1, k - np.nan_to_num(age)).astype(int)
        assert np.all(np.diff(seq, axis=0) >= 0)
    assert np.nanmean(ages[1]) < np.nanmean(ages[0])


def _paper(duration=SHORT, **net):
    d = load_scenario("paper", duration=duration).model_dump(mode="json")
    if net:
        d["network"] = net
    return Scenario.model_validate(d)


NET = dict(delay=0.003, jitter=dict(distribution="uniform", scale=0.001),
           loss=dict(model="bernoulli", p=0.1), seed=7)  # fmt: skip


@pytest.fixture(scope="module")
def runs():
    return {
        "none": simulate_scenario(_paper()),
        "ideal": simulate_scenario(_paper(delay=0.0, reorder=False)),
        "compiled": simulate_scenario(_paper(**NET)),
        "split": simulate_scenario(_paper(**NET, split=True)),
    }


def test_ideal_channel_is_bit_identical(runs):
    """A network section without delay, jitter or loss is the loop's own period."""
    a, b = runs["none"], runs["ideal"]
    assert set(a.data) == set(b.data)
    for k in a.data:
        assert np.asarray(a.data[k]).tobytes() == np.asarray(b.data[k]).tobytes(), k


def test_compiled_channel_is_the_cut_periods(runs):
    """The channel in the compiled loop and in the period cut at the wire: the same
    schedule (the applied commands' ages equal, bit for bit) and the same run up to the
    rounding of the fused program (1e-9 of each variable's scale)."""
    c, s = runs["compiled"], runs["split"]
    assert np.asarray(c.data["net_command_age"]).tobytes() == np.asarray(
        s.data["net_command_age"]).tobytes()  # fmt: skip
    for k in c.data:
        a, b = np.asarray(c.data[k]), np.asarray(s.data[k])
        scale = max(1.0, float(np.nanmax(np.abs(a))))
        assert np.nanmax(np.abs(a - b)) <= 1e-9 * scale, k
    age = np.asarray(c.data["net_command_age"])
    assert np.nanmin(age) >= 2 and np.nanmax(age) <= 5  # ⌈3/2⌉ … ⌈5/2⌉, plus losses


@pytest.mark.parametrize(
    "net, key",
    [
        ({"delay": -0.001}, "delay"),
        ({"loss": {"model": "bernoulli", "p": 1.5}}, "loss.p"),
        ({"jitter": {"distribution": "gauss"}}, "jitter.distribution"),
        ({"delay": 0.2}, "max_delay"),
        ({"dealy": 0.01}, "dealy"),
        ({"seed": -1}, "seed"),
    ],
)
def test_network_section_validated(net, key):
    """Invalid network values are refused with the key named."""
    d = load_scenario("paper").model_dump(mode="json")
    d["network"] = net
    with pytest.raises((ScenarioError, ValueError)) as e:
        validate(d)
    assert key.split(".")[-1] in str(e.value)


def test_network_needs_sampled_timing_and_split_the_decentralized_law():
    d = load_scenario("goal").model_dump(mode="json")  # continuous timing, ideal sensing
    assert d["timing"]["mode"] == "continuous"
    d["network"] = {"delay": 0.004}
    with pytest.raises((ScenarioError, ValueError), match="sampled"):
        validate(d)
    d = load_scenario("paper").model_dump(mode="json")
    d["controller"] = {"type": "centralized"}
    d["network"] = {"split": True}
    with pytest.raises((ScenarioError, ValueError), match="decentralized"):
        validate(d)
