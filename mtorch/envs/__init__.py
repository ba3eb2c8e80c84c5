"""The transport environment (SPEC §1–2)."""

from mtorch.envs.transport import TransportConfig, TransportEnv, advance

__all__ = ["TransportConfig", "TransportEnv", "advance"]
