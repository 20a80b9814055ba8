"""Wind schedule, gusts and Dryden turbulence. Owned by issue 5."""

import msgspec


class WindParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    segments: list[dict] = []


class TurbulenceParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    enabled: bool = False
