"""Static and moving point obstacles. Owned by issue 5."""

import msgspec


class ObstacleParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    position: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
