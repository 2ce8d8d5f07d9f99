"""Deferred rollouts: a runner's step may leave its forward simulations to run later (in a worker's idle
time, while the main process plans); the returns are those of the immediate rollouts."""

from __future__ import annotations

import numpy as np
import pytest

from rift_agents.collection.runners import Plan, RunnerConfig, RunnerPool, ScenarioRunner


def _plans(obs: dict[str, dict]) -> dict[str, Plan]:
    """Each acting CBV's candidates: 12 vehicle-frame trajectories (6 constant speeds, straight or
    drifting left), a different one executed per agent."""
    t = 0.1 * np.arange(1, 81)
    candidates = np.array([np.column_stack([v * t, drift * t ** 2]) for v in (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)
                           for drift in (0.0, 0.3)])
    return {agent: Plan(candidates=candidates, executed=(3 * k + 5) % len(candidates),
                        line_of=np.zeros(len(candidates), dtype=np.int64))
            for k, agent in enumerate(sorted(obs))}


def _config() -> RunnerConfig:
    return RunnerConfig(env={"max_cbvs": 2}, horizon=20, record_teacher=False)


def test_deferred_rollouts_give_the_returns_of_the_immediate_ones():
    now, later = ScenarioRunner(_config(), [11, 12]), ScenarioRunner(_config(), [11, 12])
    obs_now, obs_later = now.next_scenario(), later.next_scenario()
    steps = 0
    while obs_now is not None and steps < 40:
        plans = _plans(obs_now)
        a, obs_now = now.step(plans)
        b, obs_later = later.step(plans, defer_rollouts=True)
        assert all(s.returns is None for s in b)
        deferred = later.rollouts()
        assert later.rollouts() == {}  # fetched once
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(deferred[y.agent], x.returns)
            assert (x.agent, x.reward, x.executed, x.terminated) == (y.agent, y.reward, y.executed, y.terminated)
        assert (obs_now is None) == (obs_later is None)
        steps += 1
    assert steps > 10


def test_a_step_refuses_to_run_before_the_deferred_rollouts_are_fetched():
    runner = ScenarioRunner(_config(), [11])
    obs = runner.next_scenario()
    _, obs = runner.step(_plans(obs), defer_rollouts=True)
    with pytest.raises(RuntimeError, match="rollouts"):
        runner.step(_plans(obs))


def test_a_pool_reads_the_replies_of_commands_sent_without_waiting_in_order():
    """submit() returns at once; a later call made before its result() still gets its own results, and
    the two-process pool gives the results of the in-process one."""
    seeds = [[11], [12], [13]]
    with RunnerPool(_config(), seeds, workers=2) as pool, RunnerPool(_config(), seeds) as here:
        first = pool.submit("next_scenario", {r: () for r in range(3)})
        records = pool.call("episode_records", {r: () for r in range(3)})
        assert records == {0: [], 1: [], 2: []}
        obs = first.result()
        expected = here.call("next_scenario", {r: () for r in range(3)})
        assert sorted(obs) == [0, 1, 2] and all(sorted(obs[r]) == sorted(expected[r]) for r in obs)
        plans = {r: (_plans(o), True) for r, o in obs.items() if o}
        stepped, rollouts = pool.submit("step", plans), pool.submit("rollouts", {r: () for r in plans})
        stepped_here = here.call("step", plans)
        rollouts_here = here.call("rollouts", {r: () for r in plans})
        assert sorted(rollouts.result()) == sorted(plans)
        for r in plans:
            assert [s.reward for s in stepped.result()[r][0]] == [s.reward for s in stepped_here[r][0]]
            for agent, returns in rollouts_here[r].items():
                np.testing.assert_array_equal(rollouts.result()[r][agent], returns)


def test_a_pool_never_blocks_on_a_full_pipe():
    """A worker busy with one command writes its large reply before it reads the next command; the pool
    writes its commands from a thread of its own, so that sending a large command meanwhile cannot leave
    both sides waiting for the other to read (a deadlock with a plain blocking write)."""
    import multiprocessing as mp
    import pickle
    import threading

    from rift_agents.collection.runners import _Sender

    ours, theirs = mp.Pipe()
    big = np.arange(1 << 20, dtype=np.float64)  # 8 MB, far more than a pipe's buffer
    received = []

    def worker():
        theirs.send(big)  # a large reply first, as a worker finishing a step
        received.append(theirs.recv())

    thread = threading.Thread(target=worker, daemon=True)
    thread.start()
    sender = _Sender(ours)
    sender.send(("step", big))  # returns at once: the thread writes while we read
    assert ours.poll(30), "no reply: the two sides block each other"
    np.testing.assert_array_equal(ours.recv(), big)
    thread.join(30)
    assert not thread.is_alive() and received[0][0] == "step"
    np.testing.assert_array_equal(received[0][1], big)
    sender.stop()
    with pytest.raises((pickle.PicklingError, AttributeError)):  # fails in the caller, not in the thread
        sender.send(lambda: None)
