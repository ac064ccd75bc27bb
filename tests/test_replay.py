"""Sequence replay: bounded ring, windows that respect episode ends and the write head,
truncation vs termination, and an exact state round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safeacc.agents.replay import SequenceReplay
from safeacc.errors import CheckpointError, ConfigError

E, D, T = 2, 8, 5


def _fill(replay: SequenceReplay, steps: int, start: int = 0, end_every: int = 0,
          terminate: bool = False) -> None:
    """Row k of env e holds obs = 10000 e + k, next_obs = obs + 1 (so windows are checkable)."""
    for k in range(start, start + steps):
        base = np.array([10000.0 * e + k for e in range(E)], np.float32)
        obs = np.repeat(base[:, None], D, 1)
        end = np.full(E, end_every > 0 and (k + 1) % end_every == 0)
        replay.add(obs, base / 1000, np.full(E, k % 3), -base, base, end & terminate,
                   end & ~terminate, obs + 1)


def test_capacity_is_bounded_and_preallocated() -> None:
    r = SequenceReplay(E, 40, D, T)
    nbytes = r.nbytes
    _fill(r, 500)
    assert len(r) == 40 and r.size == 20 and r.nbytes == nbytes
    b = r.sample(64)
    assert b["obs"].shape == (64, T + 1, D) and b["torque"].shape == (64, T)
    oldest = 500 - 20
    assert (b["obs"][:, 0, 0] % 10000).min() >= oldest  # only the newest 20 rows of each env


def test_windows_are_contiguous_and_stop_at_the_write_head() -> None:
    r = SequenceReplay(E, 40, D, T, seed=1)
    _fill(r, 33)  # wrapped once
    b = r.sample(256)
    first = b["obs"][:, 0, 0]
    for i in range(256):
        n_valid = int(b["valid"][i].sum())
        assert b["valid"][i, :n_valid].all() and not b["valid"][i, n_valid:].any()
        k0 = first[i] % 10000
        assert n_valid == min(T, 33 - k0)  # never runs past the newest row (32)
        assert np.array_equal(b["obs"][i, : n_valid + 1, 0] - first[i], np.arange(n_valid + 1))
        assert np.array_equal(b["gear"][i, :n_valid], (k0 + np.arange(n_valid)) % 3)
        assert np.allclose(b["logmu"][i, :n_valid], -b["reward"][i, :n_valid])


@pytest.mark.parametrize("terminate", [True, False])
def test_episode_end_cuts_the_window(terminate: bool) -> None:
    r = SequenceReplay(E, 200, D, T, seed=2)
    _fill(r, 60, end_every=7, terminate=terminate)
    b = r.sample(300)
    for i in range(300):
        k0 = int(b["obs"][i, 0, 0]) % 10000
        steps = np.arange(k0, k0 + T)
        ends = (steps + 1) % 7 == 0
        first_end = int(np.argmax(ends)) if ends.any() else T
        n_valid = min(first_end + 1, T, 60 - k0)
        assert int(b["valid"][i].sum()) == n_valid and b["valid"][i, :n_valid].all()
        # a termination stops the bootstrap, a truncation does not
        assert b["terminated"][i].sum() == (int(terminate and first_end < n_valid))
        if first_end < n_valid:  # bootstrap state after the end is the stored next_obs
            assert b["obs"][i, first_end + 1, 0] == k0 + first_end + 1 + 10000 * (
                b["obs"][i, 0, 0] // 10000)


def test_mark_end_cuts_only_that_env() -> None:
    r = SequenceReplay(E, 100, D, T, seed=3)
    _fill(r, 10)
    r.mark_end(1)
    _fill(r, 10, start=10)
    b = r.sample(400)
    for i in range(400):
        e, k0 = divmod(int(b["obs"][i, 0, 0]), 10000)
        if k0 <= 9 < k0 + T - 1:
            assert int(b["valid"][i].sum()) == (10 - k0 if e == 1 else min(T, 20 - k0))


def test_state_dict_round_trip_continues_identically() -> None:
    a = SequenceReplay(E, 40, D, T, seed=4)
    _fill(a, 57, end_every=9)
    a.sample(8)
    state = a.state_dict()
    assert all(isinstance(v, torch.Tensor) for v in state["data"].values())
    torch.save(state, buf := __import__("io").BytesIO())
    buf.seek(0)
    b = SequenceReplay(E, 40, D, T, seed=99)
    b.load_state_dict(torch.load(buf, weights_only=True))
    for _ in range(3):
        sa, sb = a.sample(16), b.sample(16)
        for k in sa:
            assert np.array_equal(sa[k], sb[k]), k
        _fill(a, 5, start=57)
        _fill(b, 5, start=57)
    with pytest.raises(CheckpointError, match="per_env"):
        SequenceReplay(E, 80, D, T).load_state_dict(state)


def test_bad_sizes_and_empty_sampling() -> None:
    with pytest.raises(ConfigError):
        SequenceReplay(4, 10, D, 15)
    with pytest.raises(ConfigError, match="empty"):
        SequenceReplay(E, 40, D, T).sample(1)


def test_discounted_returns_respect_episode_ends() -> None:
    """Return-to-go restarts after every episode end; rows close to a truncation are flagged
    untrustworthy, rows of a terminated episode are exact."""
    from safeacc.agents.replay import SequenceReplay

    rb = SequenceReplay(1, 100, 2, 3, seed=0)
    z = np.zeros((1, 2), np.float32)
    for t in range(6):  # episode A: 3 steps, terminated; episode B: 3 steps, truncated
        rb.add(z, np.zeros(1, np.float32), np.zeros(1, np.int8), np.zeros(1, np.float32),
               np.ones(1, np.float32), np.array([t == 2]), np.array([t == 5]), z)
    g, ok = rb.discounted_returns(0.5, horizon=2)
    np.testing.assert_allclose(g[0], [1.75, 1.5, 1.0, 1.75, 1.5, 1.0])
    assert ok[0].tolist() == [True, True, True, True, False, False]
