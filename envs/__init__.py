"""Domains, samplers, Gymnasium environments and the PettingZoo swarm environment.

``envs.domain(name, **params)`` builds one of the paper's §6 domains (``"pendulum"``,
``"double_integrator"``, ``"bicycle"``) and the issue-15 chain (``"chain"``, N masses, 8N
action bits) as batched numpy dynamics; ``random_episodes`` and
``evaluate`` sample and test controllers in lock-step; importing :mod:`envs` registers the
Gymnasium ids ``hswarm/Pendulum-v0`` ... (see :mod:`envs.gym_envs`); :mod:`envs.swarm` holds the
PettingZoo swarm env and the :class:`~envs.swarm.Aggregator`.
"""

# the domains register themselves; swarm: envs.swarm.parallel_env after `import envs`
from . import bicycle, chain, double_integrator, pendulum, swarm  # noqa: F401
from .base import DOMAINS, BaseDomain, Domain, domain, register_domain
from .bicycle import Bicycle
from .chain import Chain
from .double_integrator import DoubleIntegrator
from .gym_envs import ENV_IDS
from .pendulum import Pendulum
from .sampling import EvalResult, evaluate, policy_episodes, random_episodes

__all__ = [
    "DOMAINS",
    "ENV_IDS",
    "BaseDomain",
    "Bicycle",
    "Chain",
    "Domain",
    "DoubleIntegrator",
    "EvalResult",
    "Pendulum",
    "domain",
    "evaluate",
    "random_episodes",
    "policy_episodes",
    "register_domain",
]
