"""The transport environment (SPEC §1–2)."""

from mtorch.envs.transport import TransportConfig, TransportEnv, advance, observation_scaling

__all__ = ["TransportConfig", "TransportEnv", "advance", "observation_scaling"]
