"""The stochastic pieces of on-policy training (mtorch/algos/ppo.py): a shared actor whose head
draws the structured action a_i = (c_i, α_i, β_i) (SPEC §2), and the state-value critic.

The references c ∈ [0, 1]^K are Beta-distributed (bounded, like the action, with no squashing
Jacobian). The send/listen gates are either Bernoulli draws of 0 or 1 (``gates="bernoulli"``) or
Beta-distributed values that the env thresholds at 0.5 (``gates="continuous"``, SPEC §2 read
literally). The deterministic action (``ExplorationType.DETERMINISTIC``, what evaluation uses by
default) is the Beta mean and the more likely gate.
"""

from __future__ import annotations

import contextlib
from typing import ClassVar

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import distributions as D
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MultiAgentMLP, ProbabilisticActor

from mtorch.envs import TransportConfig
from mtorch.modules.actor import GLOBAL_STATE, OBS, PARAM, CriticInput, ObservationScale

GATES = ("bernoulli", "continuous")
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
VALUE = ("agents", "state_value")
LOG_PROB = ("agents", "action_log_prob")
_EDGE = 1e-6  # Beta log-densities are evaluated this far inside [0, 1]


class _SpecialValues:
    """lgamma and digamma of one tensor, each computed at most once: a Beta's log-density, its
    entropy and their derivatives all use them (torch recomputes digamma in every backward)."""

    def __init__(self, x: torch.Tensor) -> None:
        self.x = x.detach()
        self._lgamma = self._digamma = None

    def lgamma(self) -> torch.Tensor:
        if self._lgamma is None:
            self._lgamma = torch.lgamma(self.x)
        return self._lgamma

    def digamma(self) -> torch.Tensor:
        if self._digamma is None:
            self._digamma = torch.digamma(self.x)
        return self._digamma


class _Lgamma(torch.autograd.Function):
    """lgamma(x) given its value; backward ``grad * digamma(x)``, torch's own formula."""

    @staticmethod
    def forward(ctx, x, value, special):
        ctx.special = special
        return value

    @staticmethod
    def backward(ctx, grad):
        return grad * ctx.special.digamma(), None, None


class _Digamma(torch.autograd.Function):
    """digamma(x) given its value; backward ``grad * polygamma(1, x)``, torch's own formula."""

    @staticmethod
    def forward(ctx, x, value):
        ctx.save_for_backward(x)
        return value

    @staticmethod
    def backward(ctx, grad):
        (x,) = ctx.saved_tensors
        return grad * torch.polygamma(1, x), None


class _Beta:
    """Independent Betas with concentrations ``a`` (of x) and ``b`` (of 1 − x): torch's
    ``Beta`` term for term, so values and gradients are the same bit for bit (tested), without
    its stacking of (a, b) and with each lgamma and digamma computed once."""

    def __init__(self, a: torch.Tensor, b: torch.Tensor) -> None:
        self.a, self.b = a.contiguous(), b.contiguous()  # the special functions' fast path
        with torch.no_grad():
            self._special = [_SpecialValues(t) for t in (self.a, self.b, self.a + self.b)]

    def _lgamma(self, index: int, x: torch.Tensor) -> torch.Tensor:
        special = self._special[index]
        return _Lgamma.apply(x, special.lgamma(), special)

    def _digamma(self, index: int, x: torch.Tensor) -> torch.Tensor:
        return _Digamma.apply(x, self._special[index].digamma())

    # The ops below are created in the order of torch's Dirichlet.log_prob and .entropy: the
    # autograd engine then sums the gradient contributions to a and b in the same order.
    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        a, b = self.a, self.b
        heads = torch.xlogy(a - 1.0, x) + torch.xlogy(b - 1.0, 1.0 - x)
        return (heads + self._lgamma(2, a + b)) - (self._lgamma(0, a) + self._lgamma(1, b))

    def entropy(self) -> torch.Tensor:
        a, b = self.a, self.b
        total = a + b
        return (
            (self._lgamma(0, a) + self._lgamma(1, b))
            - self._lgamma(2, total)
            - (2 - total) * self._digamma(2, total)
            - ((a - 1.0) * self._digamma(0, a) + (b - 1.0) * self._digamma(1, b))
        )

    @property
    def mean(self) -> torch.Tensor:
        return self.a / (self.a + self.b)

    def sample(self, sample_shape: tuple[int, ...] = ()) -> torch.Tensor:
        # torch's sampler, the same draws
        return D.Beta(self.a, self.b, validate_args=False).sample(sample_shape)


class StructuredAction(D.Distribution):
    """Independent Beta references (and Beta or Bernoulli gates) over the last axis of the action.

    ``param`` [*B, N, P] is the network output: two concentration logits per Beta dimension, then
    one logit per Bernoulli gate. ``n_beta`` dimensions are Beta, the remaining ``n_bernoulli``
    (0 or 2) are Bernoulli. ``log_prob`` and ``entropy`` sum over the action's dimensions, so they
    are per robot, [*B, N]. ``concentration_scale`` multiplies both concentrations of every Beta:
    the same mean, a variance about that many times smaller (a sampling temperature).
    """

    arg_constraints: ClassVar[dict] = {}
    has_rsample = False

    def __init__(
        self,
        param: torch.Tensor,
        n_beta: int,
        n_bernoulli: int,
        concentration_scale: float | torch.Tensor = 1.0,
    ) -> None:
        concentration = concentration_scale * (
            1.0 + nn.functional.softplus(param[..., : 2 * n_beta])
        )
        self.beta = _Beta(concentration[..., :n_beta], concentration[..., n_beta:])
        self.gate = D.Bernoulli(logits=param[..., 2 * n_beta :]) if n_bernoulli else None
        self.n_beta = n_beta
        super().__init__(param.shape[:-1], validate_args=False)

    def sample(self, sample_shape: tuple[int, ...] = ()) -> torch.Tensor:
        parts = [self.beta.sample(sample_shape)]
        if self.gate is not None:
            parts.append(self.gate.sample(sample_shape))
        return torch.cat(parts, -1)

    def log_prob(self, action: torch.Tensor) -> torch.Tensor:
        x = action[..., : self.n_beta].clamp(_EDGE, 1 - _EDGE)
        log_prob = self.beta.log_prob(x).sum(-1)
        if self.gate is not None:
            log_prob = log_prob + self.gate.log_prob(action[..., self.n_beta :]).sum(-1)
        return log_prob

    def entropy(self) -> torch.Tensor:
        entropy = self.beta.entropy().sum(-1)
        if self.gate is not None:
            entropy = entropy + self.gate.entropy().sum(-1)
        return entropy

    @property
    def deterministic_sample(self) -> torch.Tensor:
        parts = [self.beta.mean]
        if self.gate is not None:
            parts.append((self.gate.logits > 0).to(self.beta.mean.dtype))
        return torch.cat(parts, -1)

    @property
    def mean(self) -> torch.Tensor:
        return self.deterministic_sample


def head_sizes(action_dim: int, gates: str) -> tuple[int, int]:
    """(Beta dimensions, Bernoulli dimensions) of an action of width K + 2."""
    if gates not in GATES:
        raise ValueError(f"algo.gates={gates!r} must be one of {GATES}")
    return (action_dim - 2, 2) if gates == "bernoulli" else (action_dim, 0)


STUCK_TIME = ("agents", "stuck_time")
STUCK_SCALE = 10.0  # s: the stuck clock enters the network as min(t / 10 s, 3)
STUCK_CAP = 3.0


class ClockedNetwork(nn.Module):
    """``mlp`` fed the scaled o_i followed by the robot's stuck clock (s at a selected object
    that does not move, the env's ``stuck_time``), scaled and capped: memory that o_i itself
    does not carry."""

    def __init__(self, cfg: TransportConfig, mlp: nn.Module) -> None:
        super().__init__()
        self.scale = ObservationScale(cfg)
        self.mlp = mlp

    def forward(self, obs: torch.Tensor, stuck_time: torch.Tensor) -> torch.Tensor:
        clock = (stuck_time / STUCK_SCALE).clamp(max=STUCK_CAP)
        return self.mlp(torch.cat([self.scale(obs), clock], -1))


def make_stochastic_actor(
    env: EnvBase,
    depth: int = 4,
    num_cells: int = 64,
    gates: str = "bernoulli",
    activation: str = "tanh",
    stuck_clock: bool = False,
    concentration_scale: float | torch.Tensor = 1.0,
) -> ProbabilisticActor:
    """π(a_i | o_i): one MultiAgentMLP shared by every robot, with the :class:`StructuredAction`
    head. Writes the action and its log-probability (``LOG_PROB``, [*B, N]). With
    ``stuck_clock`` the network also reads the robot's stuck clock [ours]
    (:class:`ClockedNetwork`). ``concentration_scale`` sharpens the Betas (not their means); a
    0-d tensor is held, not copied, so that training can change it in place."""
    cfg: TransportConfig = env.cfg
    obs_dim = env.full_observation_spec_unbatched[OBS].shape[-1]
    action_spec = env.full_action_spec_unbatched[env.action_key]
    n_beta, n_bernoulli = head_sizes(action_spec.shape[-1], gates)
    mlp = MultiAgentMLP(
        n_agent_inputs=obs_dim + stuck_clock,
        n_agent_outputs=2 * n_beta + n_bernoulli,
        n_agents=cfg.n_robots,
        centralized=False,
        share_params=True,
        depth=depth,
        num_cells=num_cells,
        activation_class=ACTIVATIONS[activation],
    )
    if stuck_clock:
        net, in_keys = ClockedNetwork(cfg, mlp), [OBS, STUCK_TIME]
    else:
        net, in_keys = nn.Sequential(ObservationScale(cfg), mlp), [OBS]
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=in_keys, out_keys=[PARAM]),
        in_keys={"param": PARAM},
        out_keys=[env.action_key],
        spec=action_spec,
        distribution_class=StructuredAction,
        distribution_kwargs={
            "n_beta": n_beta,
            "n_bernoulli": n_bernoulli,
            "concentration_scale": torch.as_tensor(concentration_scale, dtype=torch.float32),
        },
        return_log_prob=True,
        log_prob_key=LOG_PROB,
    )


@contextlib.contextmanager
def concentration_scaled(actor: nn.Module, scale: float | None):
    """Within: the Betas of ``actor``'s head have their concentrations multiplied by ``scale``
    instead of the actor's own factor (None: left as they are). The factor is the 0-d tensor the
    head holds, so every actor that shares it (each cell's, in training) sees the change."""
    held = [
        module.distribution_kwargs["concentration_scale"]
        for module in actor.modules()
        if "concentration_scale" in getattr(module, "distribution_kwargs", {})
    ]
    own = [factor.clone() for factor in held]
    if scale is not None:
        for factor in held:
            factor.fill_(scale)
    try:
        yield actor
    finally:
        for factor, value in zip(held, own, strict=True):
            factor.copy_(value)


def tie_actor(actor: ProbabilisticActor, wrapper: ProbabilisticActor) -> ProbabilisticActor:
    """``wrapper`` (the same architecture, built for another team size N) made to use
    ``actor``'s parameters themselves, not a copy: training either trains both."""
    nets = [m for m in actor.modules() if isinstance(m, MultiAgentMLP)]
    wrappers = [m for m in wrapper.modules() if isinstance(m, MultiAgentMLP)]
    for net, other in zip(nets, wrappers, strict=True):
        other.params = net.params
    return wrapper


class ValueInput(CriticInput):
    """Per robot: its scaled observation; with global state, followed by the env state of
    ``GLOBAL_STATE`` (every priority, object position, velocity, delivery flag and mass). The
    critic's input of MADDPG without the action."""

    def forward(self, obs: torch.Tensor, *state: torch.Tensor) -> torch.Tensor:
        return super().forward(obs, obs[..., :0], *state)  # an empty action


def make_value(
    env: EnvBase,
    depth: int = 4,
    num_cells: int = 64,
    centralised: bool = True,
    global_state: bool = False,
    activation: str = "tanh",
) -> TensorDictSequential:
    """V(s) per robot, written to ``VALUE`` [*B, N, 1]: a centralised MultiAgentMLP over every
    robot's observation (MAPPO) or each robot's own (IPPO); with ``global_state`` also the env
    state, which training may see even though the actor never does [ours]."""
    cfg: TransportConfig = env.cfg
    obs_dim = env.full_observation_spec_unbatched[OBS].shape[-1]
    inputs = obs_dim + (CriticInput.global_size(cfg) if global_state else 0)
    state_keys = GLOBAL_STATE if global_state else []
    value_in = ("agents", "value_input")
    return TensorDictSequential(
        TensorDictModule(
            ValueInput(cfg, global_state), in_keys=[OBS, *state_keys], out_keys=[value_in]
        ),
        TensorDictModule(
            MultiAgentMLP(
                n_agent_inputs=inputs,
                n_agent_outputs=1,
                n_agents=cfg.n_robots,
                centralized=centralised,
                share_params=True,
                depth=depth,
                num_cells=num_cells,
                activation_class=ACTIVATIONS[activation],
            ),
            in_keys=[value_in],
            out_keys=[VALUE],
        ),
    )
