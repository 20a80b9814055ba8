"""Lumped-mass cables and bar (paper Table 1, models/cable_bar.md). Owned by issue 3."""

import msgspec


class PayloadParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    enabled: bool = True
    initial_alpha: float = 0.0
