"""Parametric reference paths and trajectories. Owned by issue 6."""

import msgspec


class PlanarPathParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    kind: str = "circle"
