"""Quadrotor adaptation stage. Owned by issue 4."""

import msgspec


class QuadCascadeParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    period: float = 0.005
