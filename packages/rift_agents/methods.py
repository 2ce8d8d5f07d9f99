"""The fine-tuning methods of the paper's tables and the RIFT ablations, as configs (SPEC section 12).

Every method fine-tunes the same pre-trained planner from the same collected data
(:class:`~rift_agents.collection.transitions.Transitions`); a :class:`MethodConfig` says which objective it optimises,
with which constants, and which parameters train. :data:`METHODS` names them; :func:`get_method`
looks one up with a clear error.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from rift_agents.adversarial.config import AdversarialConfig

OBJECTIVES = ("rift", "grpo", "ppo", "reinforce", "sft", "rtr", "rs")
"""Objectives: group-relative over all candidates (rift, grpo) or on the executed candidate."""
EXPLORATIONS = ("greedy", "sample")
"""How the collection picks the executed candidate (:attr:`MethodConfig.exploration`)."""
SAMPLED_OBJECTIVES = ("ppo", "reinforce", "rtr", "rs")
"""Objectives whose gradient estimate is built from the executed candidate as a sample of the policy:
they need ``exploration="sample"``."""


@dataclass(frozen=True)
class MethodConfig:
    """One fine-tuning method.

    Attributes:
        objective: one of :data:`OBJECTIVES`.
        weighting: candidate weighting of the group objectives: "equal" (RIFT, and GRPO as its
            official formulation defines it: every sampled output of a group counts ``1/G``) or "old"
            (the enumerated old-policy expectation, paper eq. 4: ``sum_i pi_old(i) psi_i``).
        exploration: how the collection picks the executed candidate: "greedy" (the argmax of the
            scores; RIFT, GRPO and SFT, as in the paper, whose objectives do not read the executed
            candidate as a sample) or "sample" (drawn from the policy's softmax over the candidates,
            seeded from the run's seed; PPO, REINFORCE, RTR and RS, whose estimators need a sample
            of the policy and its behaviour log-probability).
        clip_eps: PPO clip range.
        dual_clip: dual-clip constant on negative advantages (None: PPO clipping only).
        kl_beta: weight of ``KL(pi_theta || pi_pretrained)`` over the candidate set (0: none).
        train_generator: train every head (the trajectory generator too), not only the scoring head.
        reward_style: driving style of the reward model ("normal" or "aggressive").
        gamma: discount of the executed-action returns (PPO, REINFORCE, RTR, RS).
        gae_lambda: GAE lambda (PPO, RTR).
        value_coef: weight of the value loss (PPO, RTR).
        entropy_coef: weight of the entropy bonus (PPO, RTR).
        value_hidden: hidden sizes of the value head on the planner's decoder states.
        collision_penalty: sparse reward of a collision step (RTR, RS).
        offroad_penalty: sparse reward of an off-road step (RTR, RS).
        rtr_ppo_weight: RTR's weight of the PPO loss against the SFT loss.
        rs_shaping_weight: RS's weight of ``-|teacher speed - candidate speed|``.
        teacher_speed: target speed of the rule-based teacher (SFT, RTR, RS) [m/s]; None: the
            collection's (:attr:`rift_agents.collection.collector.CollectConfig.teacher_speed`, by default the
            ``cruise_speed`` of each step's scenario: 10 m/s on the Intersection).
        adversarial: PPO on an adversarial reward instead of the env's (the adversarial CBV baselines
            ``ppo-adv``, ``fppo-rs`` and ``frea``, :mod:`rift_agents.adversarial`); None: not adversarial.
    """

    objective: str = "rift"
    weighting: str = "equal"
    exploration: str = "greedy"
    clip_eps: float = 0.2
    dual_clip: float | None = 3.0
    kl_beta: float = 0.0
    train_generator: bool = False
    reward_style: str = "normal"
    gamma: float = 0.98
    gae_lambda: float = 0.98
    value_coef: float = 0.5
    entropy_coef: float = 0.01
    value_hidden: tuple[int, ...] = (256, 256)
    collision_penalty: float = -15.0
    offroad_penalty: float = -15.0
    rtr_ppo_weight: float = 5.0
    rs_shaping_weight: float = 0.2
    teacher_speed: float | None = None
    adversarial: AdversarialConfig | None = None

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {list(OBJECTIVES)}, got {self.objective!r}")
        if self.weighting not in ("equal", "old"):
            raise ValueError(f"weighting must be 'equal' or 'old', got {self.weighting!r}")
        if self.exploration not in EXPLORATIONS:
            raise ValueError(f"exploration must be one of {list(EXPLORATIONS)}, got {self.exploration!r}")
        if self.objective in SAMPLED_OBJECTIVES and self.exploration != "sample":
            raise ValueError(f"objective {self.objective!r} estimates its gradient from the executed candidate as a "
                             "sample of the policy: it needs exploration='sample' (a greedy choice has no "
                             "behaviour probability to weigh it with)")
        if self.reward_style not in ("normal", "aggressive"):
            raise ValueError(f"reward_style must be 'normal' or 'aggressive', got {self.reward_style!r}")
        if self.clip_eps <= 0 or (self.dual_clip is not None and self.dual_clip <= 1.0) or self.kl_beta < 0:
            raise ValueError("need clip_eps > 0, dual_clip > 1 (or None) and kl_beta >= 0")
        if self.teacher_speed is not None and not self.teacher_speed > 0:
            raise ValueError(f"teacher_speed must be None or > 0 [m/s], got {self.teacher_speed!r}")
        if self.adversarial is not None:
            if not isinstance(self.adversarial, AdversarialConfig):
                raise ValueError(f"adversarial must be None or an AdversarialConfig, got {self.adversarial!r}")
            if self.objective != "ppo":
                raise ValueError(f"an adversarial reward needs objective 'ppo' (its GAE runs on the executed "
                                 f"candidate), got objective {self.objective!r}")

    @property
    def uses_value_head(self) -> bool:
        """Whether the method trains a value head (PPO, RTR)."""
        return self.objective in ("ppo", "rtr")

    @property
    def uses_feasibility(self) -> bool:
        """Whether the method reads the AV feasibility value (FPPO-RS, FREA)."""
        return self.adversarial is not None and self.adversarial.uses_feasibility

    @property
    def normalizes_advantages(self) -> bool:
        """Whether PPO standardises the advantages of a minibatch (FREA's advantage combines two
        advantages standardised over the round, and stays as it is)."""
        return self.adversarial is None or self.adversarial.mode != "frea"

    @property
    def uses_teacher(self) -> bool:
        """Whether the method reads the rule-based teacher's speeds (SFT and RTR labels, RS shaping)."""
        return self.objective in ("sft", "rtr", "rs")

    @property
    def uses_reference(self) -> bool:
        """Whether the method reads the pre-trained scoring head (GRPO, or a KL term with ``kl_beta > 0``)."""
        return self.objective == "grpo" or self.kl_beta > 0

    def to_dict(self) -> dict:
        """The config as a plain dict."""
        return asdict(self)


_RIFT = MethodConfig()
METHODS: dict[str, MethodConfig] = {
    "rift": _RIFT,
    "grpo": MethodConfig(objective="grpo", weighting="equal", dual_clip=None, kl_beta=0.2),
    "ppo": MethodConfig(objective="ppo", dual_clip=None, exploration="sample"),
    "reinforce": MethodConfig(objective="reinforce", exploration="sample"),
    "sft": MethodConfig(objective="sft"),
    "rtr": MethodConfig(objective="rtr", dual_clip=None, exploration="sample"),
    "rs": MethodConfig(objective="rs", exploration="sample"),
    # GRPO as it was before: old-policy weighting (paper eq. 4)
    "grpo-old-weighting": MethodConfig(objective="grpo", weighting="old", dual_clip=None, kl_beta=0.2),
    # ablations of RIFT
    "rift-old-weighting": replace(_RIFT, weighting="old"),
    "rift-all-heads": replace(_RIFT, train_generator=True),
    "rift-kl": replace(_RIFT, kl_beta=0.2),
    "rift-ppo-clip": replace(_RIFT, dual_clip=None),
    "rift-aggressive": replace(_RIFT, reward_style="aggressive"),
    # the adversarial CBV baselines (FREA's paper): PPO on the adversarial reward, shaped, and FREA
    "ppo-adv": MethodConfig(objective="ppo", dual_clip=None, exploration="sample",
                            adversarial=AdversarialConfig(mode="pure")),
    "fppo-rs": MethodConfig(objective="ppo", dual_clip=None, exploration="sample",
                            adversarial=AdversarialConfig(mode="shaped")),
    "frea": MethodConfig(objective="ppo", dual_clip=None, exploration="sample",
                         adversarial=AdversarialConfig(mode="frea")),
}
"""Methods of the paper's Table 1 (lower case), RIFT's ablations (``rift-...``), GRPO with old-policy
weighting (``grpo-old-weighting``, the GRPO of earlier results) and the adversarial CBV baselines
(:data:`ADVERSARIAL`)."""

BASELINES = ("ppo", "reinforce", "grpo", "sft", "rs", "rtr", "rift")
ADVERSARIAL = ("ppo-adv", "fppo-rs", "frea")
"""The adversarial CBV baselines: PPO with a pure adversarial reward, FPPO-RS and FREA
(:mod:`rift_agents.adversarial`, docs/adversarial.md)."""
ABLATIONS = ("rift", "rift-old-weighting", "rift-all-heads", "rift-kl", "rift-ppo-clip", "rift-aggressive")
VARIANTS = ("grpo-old-weighting",)
"""Former definitions kept for comparison: GRPO with old-policy weighting (the GRPO of earlier results)."""


def get_method(name: str) -> MethodConfig:
    """The config of a named method.

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; known: {sorted(METHODS)}") from None
