"""Heavy-lift quadrotor. Owned by issue 4."""

import msgspec


class QuadParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    mass: float = 8.0
