"""Distributed evaluation (more_framework/eval/distributed.py): the shipped Push-T base rolled out on a local Ray
cluster of 2 workers on loopback gives the local batched evaluation's episodes: the same resets, the same sampling
noise at every step, actions within float effects of the batch split, the same outcome and mode per seed."""

import copy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from more_framework.eval.distributed import Cluster, as_cluster, cluster_from_env, rollout_distributed
from more_framework.eval.rollout import rollout_policy
from more_framework.plugin_api.manager import default_registry
from more_framework.spec.loader import load_spec
from more_framework.spec.schema import EvalSection
from more_framework.zoo.store import ZooStore

ROOT = Path(__file__).resolve().parent.parent
SEEDS = list(range(100_000, 100_008))


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the test's policy class reaches the workers
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def push_t():
    reg = default_registry()
    task, backbone = reg.create("task", "push_t"), reg.create("backbone", "diffusion_policy")
    return task, backbone.load(ZooStore(ROOT / "zoo").resolve("push_t/dp-base@2").path)


def _local_with_noise(task, policy, seeds):
    """The local evaluation, recording the noise of every draw."""
    policy = copy.deepcopy(policy)
    drawn, draw = [], policy.draw_noise

    def recording(*a, **k):
        drawn.append(draw(*a, **k).cpu().clone())
        return drawn[-1]

    policy.draw_noise = recording
    return rollout_policy(task, policy, seeds, sample_seed=3, workers=0), drawn


def test_two_actors_give_the_local_episodes(ray_cluster, push_t):
    task, policy = push_t
    local, local_noise = _local_with_noise(task, policy, SEEDS)
    trace, stats = [], {}
    dist = rollout_distributed(task, policy, SEEDS, Cluster(actors=2), sample_seed=3, trace=trace, stats=stats)
    assert stats["actors"] == 2 and stats["policy_steps"] == len(trace) == len(local_noise)
    for a, b in zip(local_noise, trace):  # one draw per call, for the whole active batch, bit for bit
        assert len(b) == 1 and torch.equal(a, b[0])
    assert [e.meta["seed"] for e in dist] == SEEDS
    for a, b in zip(local, dist):
        assert np.array_equal(a.states[0], b.states[0])
        assert np.array_equal(a.observations["state"][0], b.observations["state"][0])
        assert len(a) == len(b) and a.success == b.success
        assert np.allclose(a.actions, b.actions, atol=1e-2, rtol=0)  # pixels; batch-split float effects ~1e-4
        assert task.geometry_mode(a) == task.geometry_mode(b)


def _foreign(policy):
    """``policy`` drawing its noise with torch.randn itself (its own batch's, not through draw_noise)."""

    class Foreign(type(policy)):
        def draw_noise(self, shape, generator=None, device=None):
            return torch.randn(tuple(shape), generator=generator).to(device or self.device)

    p = copy.deepcopy(policy)
    p.__class__ = Foreign
    return p


def test_a_policy_drawing_its_own_noise_runs_with_a_warning(ray_cluster):
    reg = default_registry()
    task = reg.create("task", "push_t", {"max_episode_steps": 16})
    policy = reg.create("backbone", "diffusion_policy").load(ZooStore(ROOT / "zoo").resolve("push_t/dp-base@2").path)
    with pytest.warns(RuntimeWarning, match="draw_noise"):
        # actors of another shape than the kept ones: those are stopped, so that these get the CPUs
        eps = rollout_distributed(task, _foreign(policy), SEEDS[:2], Cluster(actors=2, cpus_per_actor=0.5))
    assert len(eps) == 2 and all(len(e) == 16 for e in eps)
    with pytest.raises(ValueError, match="do not fit"):
        rollout_distributed(task, policy, SEEDS[:3], Cluster(actors=3))


@pytest.mark.timeout(120)
def test_actors_that_other_work_leaves_no_cpus_for_are_refused_not_awaited(ray_cluster, push_t):
    """Other work on the cluster (here an actor holding one of its 2 CPUs, as a sweep's cell does) leaves room for
    one actor: asking for two is refused at once, naming the CPUs held, instead of Ray waiting for them forever.
    One actor still runs."""
    ray, (task, policy) = ray_cluster, push_t

    @ray.remote(num_cpus=1)
    class Holder:
        def ping(self):
            return True

    from more_framework.eval import distributed

    distributed._drop_actors(ray, [a for _, kept in distributed._pool["actors"].values() for a in kept])
    holder = Holder.remote()
    ray.get(holder.ping.remote(), timeout=60)
    try:
        with pytest.raises(ValueError, match="1 of its 2 are held by other work"):
            rollout_distributed(task, policy, SEEDS[:2], Cluster(actors=2))
        eps = rollout_distributed(task, policy, SEEDS[:2], Cluster(actors=1))
        assert len(eps) == 2
    finally:
        ray.kill(holder)


def test_noise_rows_give_a_share_of_the_whole_batch_draw(push_t):
    _, policy = push_t
    whole = policy.draw_noise((5, 3), torch.Generator().manual_seed(1))
    g = torch.Generator().manual_seed(1)
    with policy.noise_rows(5, 2, g) as rows:
        part = policy.draw_noise((2, 3), g)
    assert torch.equal(part, whole[2:4]) and not rows.foreign
    with policy.noise_rows(5, 4, g) as rows, pytest.raises(ValueError, match="does not fit"):
        policy.draw_noise((2, 3), g)
    with policy.noise_rows(5, 0, g) as rows:
        torch.randn(1, generator=g)
    assert rows.foreign


def test_the_cluster_comes_from_the_spec_or_the_environment(monkeypatch):
    for k in ("MORE_EVAL_ACTORS", "MORE_RAY_ADDRESS", "MORE_EVAL_ACTOR_CPUS"):
        monkeypatch.delenv(k, raising=False)
    assert as_cluster(None) is None  # the local evaluation is the default
    monkeypatch.setenv("MORE_EVAL_ACTORS", "3")
    monkeypatch.setenv("MORE_EVAL_ACTOR_CPUS", "0.5")
    assert cluster_from_env() == Cluster(actors=3, cpus_per_actor=0.5)
    monkeypatch.setenv("MORE_EVAL_ACTORS", "0")
    assert cluster_from_env() is None
    spec = load_spec(ROOT / "specs/push_t.yaml", ["eval.ray={address: auto, actors: 4}"])
    assert as_cluster(spec.eval.ray) == Cluster(actors=4, address="auto")
    assert load_spec(ROOT / "specs/push_t.yaml").eval.ray is None
    with pytest.raises(ValidationError, match="actors"):
        EvalSection(ray={"actors": 0})
    with pytest.raises(ValidationError, match="extra"):
        EvalSection(ray={"workers": 2})
