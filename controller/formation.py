"""Null-space formation controller parameters. Owned by issue 6."""

import msgspec


class ControllerParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    kind: str = "formation"


class LandingParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    h_r: float = 0.4
